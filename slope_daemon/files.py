"""Opening the files a user names, whatever they turn out to be.

Config and DBC files are read whole, so :func:`read_regular` takes only a regular file under
:data:`MAX_FILE_BYTES`: the path is opened with ``O_NONBLOCK`` (a FIFO cannot hang the open) and the opened
descriptor is checked with ``fstat`` before a byte is read (a FIFO, a device, a directory or an oversized
file is refused, as the error of the file's kind naming it). Logs are streams, read once: :func:`open_stream`
opens them, :class:`Prefixed` gives a reader the bytes already taken for the format sniff followed by the
rest of the stream, and :func:`bounded_lines` reads lines in memory bounded by :data:`MAX_LINE_BYTES`, an
over-long line coming out as ``None`` (to be skipped and counted) instead of growing without limit.
"""

from __future__ import annotations

import io
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from slope_daemon.errors import SlopeError

MAX_FILE_BYTES = 64 * 1024 * 1024  # a config or DBC file larger than this is refused unread
MAX_LINE_BYTES = 64 * 1024  # a log line longer than this is skipped as unreadable (real lines: < 300)

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def node_kind(mode: int) -> str:
    """What a non-regular file is, in words ("a FIFO", "a character device", ...)."""
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def read_regular(path: Path, what: str, error: type[SlopeError], limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of the regular file ``path`` (at most ``limit``), or ``error`` naming it and ``what`` it is
    ("config file", "DBC file") when it is missing, unreadable, not a regular file or too large."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror}") from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{path}: cannot read {what}: {node_kind(st.st_mode)}, not a regular file")
        if st.st_size > limit:
            raise error(_too_large(path, what, limit))
        data = _read_bounded(fd, limit + 1)  # a file may grow after the stat: the read is bounded too
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror}") from exc
    finally:
        os.close(fd)
    if len(data) > limit:
        raise error(_too_large(path, what, limit))
    return data


def _too_large(path: Path, what: str, limit: int) -> str:
    return f"{path}: cannot read {what}: larger than the limit of {limit / (1024 * 1024):g} MiB"


def _read_bounded(fd: int, size: int) -> bytes:
    parts: list[bytes] = []
    got = 0
    while got < size:
        chunk = os.read(fd, min(size - got, 1 << 20))
        if not chunk:
            break
        parts.append(chunk)
        got += len(chunk)
    return b"".join(parts)


def is_regular(path: Path) -> bool:
    """Whether ``path`` is a regular file (one that reads twice alike); False for a stream, a missing path."""
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except (OSError, ValueError):
        return False


def open_stream(path: Path, what: str, error: type[SlopeError]) -> BinaryIO:
    """``path`` opened for one sequential read (a regular file, a FIFO, ``/dev/stdin``); a directory, a
    missing or unreadable path is ``error``. Opening a FIFO waits for its writer, as ``cat`` does."""
    try:
        fh = path.open("rb")
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror}") from exc
    mode = os.fstat(fh.fileno()).st_mode
    if stat.S_ISDIR(mode):
        fh.close()
        raise error(f"{path}: cannot read {what}: a directory")
    return fh


def read_head(fh: BinaryIO, size: int) -> bytes:
    """Up to ``size`` bytes from the start of ``fh`` (fewer only at its end), read once."""
    parts: list[bytes] = []
    got = 0
    while got < size:
        chunk = fh.read(size - got)
        if not chunk:
            break
        parts.append(chunk)
        got += len(chunk)
    return b"".join(parts)


class Prefixed(io.RawIOBase):
    """``head`` (bytes already read from ``rest``) followed by the remainder of ``rest``: a stream read once
    for sniffing and then read on from where it was, with the byte offset reached in :attr:`offset`."""

    def __init__(self, head: bytes, rest: BinaryIO) -> None:
        super().__init__()
        self._head = memoryview(head)
        self._rest = rest
        self.offset = 0

    def readable(self) -> bool:
        return True

    def tell(self) -> int:
        return self.offset

    def readinto(self, buffer: bytearray | memoryview) -> int:  # type: ignore[override]
        out = memoryview(buffer).cast("B")
        if self._head.nbytes:
            n = min(len(out), self._head.nbytes)
            out[:n] = self._head[:n]
            self._head = self._head[n:]
        else:
            data = self._rest.read(len(out))
            n = len(data)
            out[:n] = data
        self.offset += n
        return n

    def close(self) -> None:
        self._rest.close()
        super().close()


def bounded_lines(fh: BinaryIO, limit: int = MAX_LINE_BYTES) -> Iterator[bytes | None]:
    """The lines of ``fh`` (newline kept); ``None`` for a line over ``limit`` bytes, which is read on to its
    end in pieces of ``limit`` and dropped, so memory stays bounded whatever a line's length."""
    while True:
        line = fh.readline(limit + 1)
        if not line:
            return
        if len(line) <= limit:
            yield line
            continue
        while line and not line.endswith(b"\n"):
            line = fh.readline(limit + 1)
        yield None


def text_lines(fh: BinaryIO, limit: int = MAX_LINE_BYTES) -> Iterator[str | None]:
    """:func:`bounded_lines` as text: UTF-8 with replacement, universal newlines (``\\r\\n``, ``\\r`` and
    ``\\n`` end a line, as text mode reads), each line with its ``\\n``."""
    for raw in bounded_lines(fh, limit):
        if raw is None:
            yield None
            continue
        text = raw.decode("utf-8", errors="replace")
        if "\r" not in text:
            yield text
            continue
        pieces = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
        yield from (piece + "\n" for piece in pieces[:-1])
        if pieces[-1]:
            yield pieces[-1]


class BoundedText(io.TextIOBase):
    """A text view of a byte stream for readers that iterate lines (python-can's text formats): UTF-8 with
    replacement, an over-long line replaced by an empty one and counted in :attr:`long_lines`."""

    def __init__(self, fh: BinaryIO, limit: int = MAX_LINE_BYTES) -> None:
        super().__init__()
        self._fh = fh
        self._lines = text_lines(fh, limit)
        self.long_lines = 0

    def readable(self) -> bool:
        return True

    def readline(self, size: int = -1) -> str:  # type: ignore[override]  # lines are bounded already
        line = next(self._lines, "")
        if line is None:
            self.long_lines += 1
            return "\n"
        return line

    def close(self) -> None:
        self._fh.close()
        super().close()
