"""The one way a command writes a file: never over one of its inputs, never half, never beside the point.

:func:`atomic_output` is used by every command that writes (``replay --out``, ``calibrate --out``,
``simulate --log/--truth``, ``benchmark --plot``)::

    with atomic_output(out_path, inputs) as out:   # refused here if out_path is one of the inputs
        ...write to out...                         # any exception: the target is left as it was
    # only now, the command having succeeded, is the target replaced

The rules, by what the target is (after following symlinks):

* **the same file as an input** (same device and inode: the path itself, a symlink, a hard link, a
  relative path; inputs are the log, ``--config``, every DBC, ``--truth``, the preset): refused with an
  :class:`OutputError` before anything is opened for writing, naming both paths. Two outputs of one
  command that are the same file are refused alike.
* **a regular file, or nothing yet**: written to a unique temporary file in the target's directory
  (``.NAME.XXXXXXXX.tmp``, from :func:`tempfile.mkstemp`, never a fixed name) and renamed over the target
  (:func:`os.replace`) only when the block ends without an exception; on any exception (a log error, a
  refused calibration, a write error, Ctrl-C) the temporary file is removed and the target is untouched.
  Nothing else in the directory is touched. The new file gets the mode the old one had, or, when there
  was none, the mode an ordinary ``open()`` would give it (0666 less the umask). Another hard link to the
  old file keeps the old content. Only a process killed outright (SIGKILL, or a signal the command does
  not handle) can leave its temporary file behind.
* **a symlink**: followed, the file it points to is replaced as above (the link stays a link); a dangling
  link creates the file it names.
* **a FIFO or a character device** (``/dev/null``, ``/dev/tty``, ``/dev/stdout`` on a pipe or terminal):
  written through, opened and written directly, never replaced by a regular file. As with a shell
  redirection, opening a FIFO waits for its reader, and a failing command may have written part of its
  output there. Writing to ``/dev/full`` is an OutputError (no space left on device).
* **a directory, a block device, a socket, a symlink loop, a path through a non-directory**: refused
  (OutputError). ``-`` is an ordinary file name.

Every OSError from writing, flushing or renaming becomes an OutputError (exit 11) naming the target.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from typing import BinaryIO, Literal, TextIO, cast, overload

from slope_daemon.errors import OutputError

StrPath = str | os.PathLike[str]


def _stat(path: StrPath) -> os.stat_result | None:
    """``os.stat`` (symlinks followed), None when there is nothing there (or it cannot be looked at)."""
    try:
        return os.stat(path)
    except (OSError, ValueError):  # ValueError: an embedded NUL; the reader reports such a path itself
        return None


def _target_stat(path: StrPath) -> os.stat_result | None:
    """What the output path names now, None when nothing (yet); OutputError when it cannot be looked at."""
    try:
        return os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise OutputError(f"{os.fspath(path)}: cannot write: {exc.strerror}") from exc


def _refuse_kind(path: StrPath, st: os.stat_result | None) -> None:
    if st is None or stat.S_ISREG(st.st_mode) or stat.S_ISFIFO(st.st_mode) or stat.S_ISCHR(st.st_mode):
        return
    kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a block device" if stat.S_ISBLK(st.st_mode)
            else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
    raise OutputError(f"{os.fspath(path)}: cannot write: is {kind}")


def writes_through(path: StrPath) -> bool:
    """Whether :func:`atomic_output` writes ``path`` directly (a FIFO or character device) instead of
    replacing it: its content cannot be read back."""
    st = _stat(path)
    return st is not None and (stat.S_ISFIFO(st.st_mode) or stat.S_ISCHR(st.st_mode))


def check_outputs(outputs: Iterable[StrPath], inputs: Iterable[StrPath | None] = ()) -> None:
    """OutputError when an output is the same file as an input or as another output, or is of a kind
    that is never written (a directory, a block device, a socket). Opens nothing."""
    ins = [(p, st) for p in inputs if p is not None and (st := _stat(p)) is not None]
    seen: dict[object, StrPath] = {}
    for out in outputs:
        if os.fspath(out) == "":
            raise OutputError("'': an empty output path")
        st = _target_stat(out)
        _refuse_kind(out, st)
        key: object = os.path.realpath(out) if st is None else (st.st_dev, st.st_ino)
        if key in seen:
            raise OutputError(f"{os.fspath(out)}: is the same file as the output {os.fspath(seen[key])}; "
                              "give each output its own file")
        seen[key] = out
        if st is None:
            continue
        for inp, ist in ins:
            if (ist.st_dev, ist.st_ino) == (st.st_dev, st.st_ino):
                raise OutputError(f"{os.fspath(out)}: is the same file as the input {os.fspath(inp)}; "
                                  "write the output elsewhere")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@overload
def atomic_output(path: StrPath, inputs: Iterable[StrPath | None] = (), *, binary: Literal[False] = False,
                  encoding: str = "utf-8") -> contextlib.AbstractContextManager[TextIO]: ...
@overload
def atomic_output(path: StrPath, inputs: Iterable[StrPath | None] = (), *, binary: Literal[True],
                  encoding: str = "utf-8") -> contextlib.AbstractContextManager[BinaryIO]: ...
def atomic_output(path: StrPath, inputs: Iterable[StrPath | None] = (), *, binary: bool = False,
                  encoding: str = "utf-8") -> contextlib.AbstractContextManager[TextIO | BinaryIO]:
    """Write ``path`` by the rules of this module: a text (or ``binary``) stream whose ``name`` is the
    file being written (the temporary file, or the target when written through), committed when the
    block ends without an exception. OutputError (nothing opened) when ``path`` is one of ``inputs``."""
    return _atomic_output(path, inputs, binary, encoding)


@contextlib.contextmanager
def _atomic_output(path: StrPath, inputs: Iterable[StrPath | None], binary: bool, encoding: str
                   ) -> Iterator[TextIO | BinaryIO]:
    check_outputs([path], inputs)
    name = os.fspath(path)
    mode, enc = ("wb", None) if binary else ("w", encoding)
    if writes_through(path):
        try:
            stream = cast("TextIO | BinaryIO", open(path, mode, encoding=enc))  # noqa: SIM115 - _closing
        except OSError as exc:
            raise OutputError(f"{name}: cannot write: {exc.strerror}") from exc
        with _closing(stream, name, None):
            yield stream
        return
    target = os.path.realpath(path)  # a symlink stays a link: the file it points to is replaced
    old = _target_stat(target)
    directory, base = os.path.split(target)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=".tmp", dir=directory or ".")
    except OSError as exc:
        raise OutputError(f"{name}: cannot write: {exc.strerror}") from exc
    try:
        if old is not None:
            os.fchmod(fd, stat.S_IMODE(old.st_mode))
            if os.geteuid() == 0:
                os.fchown(fd, old.st_uid, old.st_gid)
        else:
            os.fchmod(fd, 0o666 & ~_umask())
        stream = cast("TextIO | BinaryIO", open(tmp, mode, encoding=enc,  # noqa: SIM115 - _closing
                                                 opener=lambda _p, _f: fd))
    except BaseException as exc:
        os.close(fd)
        os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"{name}: cannot write: {exc.strerror}") from exc
        raise
    with _closing(stream, name, (tmp, target)):
        yield stream


@contextlib.contextmanager
def _closing(stream: TextIO | BinaryIO, name: str, rename: tuple[str, str] | None) -> Iterator[None]:
    """Close ``stream`` after the block; on success flush, sync and rename ``tmp`` over ``target`` (when
    ``rename``), on any exception remove ``tmp`` and re-raise (an OSError as an OutputError)."""
    try:
        try:
            yield
            stream.flush()
            if rename is not None:
                os.fsync(stream.fileno())
            stream.close()
            if rename is not None:
                os.replace(*rename)
        except BaseException:
            with contextlib.suppress(OSError):  # the first error is the one reported
                stream.close()
            if rename is not None:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(rename[0])
            raise
    except OSError as exc:
        raise OutputError(f"{name}: cannot write: {exc.strerror}") from exc
