"""Reading CAN logs: candump ``.log``, SavvyCAN/GVRET CSV, and everything else python-can reads.

The format is sniffed from the content first (a file's extension is often wrong) and from the
extension second. candump and GVRET text is parsed here line by line so that a damaged line (a
truncated last line, logger garbage) is skipped and counted instead of ending the replay; other formats go
through ``can.LogReader``, where an error mid-file ends the read and is reported. Memory is constant: frames
are yielded one at a time.
"""

from __future__ import annotations

import io
import logging
import os
import re
import stat
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, TextIO, cast

import can

from slope_daemon.errors import LogError
from slope_daemon.files import BoundedText, Prefixed, open_stream, read_head, text_lines

log = logging.getLogger(__name__)

_CANDUMP = re.compile(r"^\s*\((\d+(?:\.\d+)?)\)\s+(\S+)\s+([0-9A-Fa-f]{1,8})(#{1,2})(\S*)\s*(?:[TR])?\s*$")
_GVRET_HEADER = "time stamp,id,extended"
SNIFF_LINES = 20  # candump if any of the first lines is a candump frame
SNIFF_BYTES = 4096  # read for the sniff, kept, and read again from the buffer by the parser
_HEX = frozenset("0123456789abcdefABCDEF")
_FD_LENGTHS = frozenset({0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64})


@dataclass
class ReadStats:
    frames: int = 0
    skipped_lines: int = 0
    first_bad_line: int | None = None
    error: str | None = None  # what ended a python-can read early
    channels: set[str] = field(default_factory=set)

    def summary(self) -> str:
        parts = [f"{self.frames} frames"]
        if self.skipped_lines:
            first = f" (first at line {self.first_bad_line})" if self.first_bad_line is not None else ""
            parts.append(f"{self.skipped_lines} unreadable lines skipped{first}")
        if self.error:
            parts.append(f"read stopped early: {self.error}")
        return ", ".join(parts)


def require_frames(read: ReadStats, log_path: Path, channel: str | None) -> None:
    """:class:`LogError` when reading ``log_path`` (on ``channel``) gave no CAN frame at all."""
    if read.frames == 0:
        where = f" on channel {channel!r} (channels in the log: {', '.join(sorted(read.channels)) or 'none'})"
        raise LogError(f"{log_path}: no readable CAN frames{where if channel else ''}")


def _bad(stats: ReadStats, lineno: int) -> None:
    stats.skipped_lines += 1
    if stats.first_bad_line is None:
        stats.first_bad_line = lineno


def _parse_candump(line: str) -> can.Message | None:
    m = _CANDUMP.match(line)
    if m is None:
        return None
    ts, channel, ident, sep, payload = m.groups()
    is_fd = sep == "##"
    flags = 0
    if is_fd:
        if not payload or payload[0] not in _HEX:
            return None
        flags = int(payload[0], 16)
        payload = payload[1:]
    remote = payload.startswith("R")
    if remote:
        payload = ""
    if len(payload) % 2 or not _HEX.issuperset(payload):
        return None
    data = bytes.fromhex(payload)
    if len(data) > (64 if is_fd else 8) or (is_fd and len(data) not in _FD_LENGTHS):
        return None
    can_id = int(ident, 16)
    if len(ident) != 8 and can_id > 0x7FF:  # candump writes 3 digits for 11-bit ids, 8 for 29-bit ids
        return None
    is_error = len(ident) == 8 and bool(can_id & 0x20000000)
    return can.Message(timestamp=float(ts), arbitration_id=can_id & 0x1FFFFFFF,
                       is_extended_id=len(ident) == 8, is_remote_frame=remote, is_error_frame=is_error,
                       is_fd=is_fd,
                       bitrate_switch=bool(flags & 1), error_state_indicator=bool(flags & 2),
                       data=data, channel=channel, check=False)


@dataclass(frozen=True)
class _GvretColumns:
    """Where SavvyCAN/GVRET CSV keeps each field; found from the header (newer files add a ``Dir`` column)."""

    time: int = 0
    ident: int = 1
    extended: int = 2
    bus: int = 3
    length: int = 4
    data: int = 5

    @classmethod
    def from_header(cls, header: str) -> _GvretColumns:
        names = [c.strip().lower() for c in header.lstrip("\ufeff").split(",")]
        where = {n: i for i, n in enumerate(names)}
        length = where.get("len", where.get("dlc"))
        if "bus" not in where or length is None or "d1" not in where:
            return cls()
        return cls(where.get("time stamp", 0), where.get("id", 1), where.get("extended", 2), where["bus"],
                   length, where["d1"])


_OLD_GVRET = _GvretColumns()  # ``Time Stamp,ID,Extended,Bus,LEN,D1..D8``


def _parse_gvret(line: str, col: _GvretColumns = _OLD_GVRET) -> can.Message | None:
    cols = line.strip().split(",")
    if len(cols) <= col.length:
        return None
    try:
        ts_us = int(cols[col.time])
        can_id = int(cols[col.ident], 16)
        ext = cols[col.extended].strip().lower() in ("true", "1")
        bus = cols[col.bus].strip()
        n = int(cols[col.length])
        if not 0 <= n <= 8 or len(cols) < col.data + n:
            return None
        data = bytes(int(b, 16) for b in cols[col.data:col.data + n])
        timestamp = ts_us / 1e6
    except (ValueError, OverflowError):  # not numbers, bytes over 0xFF, a timestamp beyond a float
        return None
    if not 0 <= can_id <= (0x1FFFFFFF if ext else 0x7FF):
        return None
    return can.Message(timestamp=timestamp, arbitration_id=can_id, is_extended_id=ext, data=data,
                       channel=f"can{bus}" if bus.isdigit() else bus, check=False)


def sniff(path: Path) -> str:
    """'candump', 'gvret' or 'python-can' (left to python-can by extension), from the start of ``path``."""
    with open_stream(path, "log file", LogError) as fh:
        return _sniff_head(_head(fh, path))


def _head(fh: BinaryIO, path: Path) -> bytes:
    try:
        return read_head(fh, SNIFF_BYTES)
    except OSError as exc:
        raise LogError(f"{path}: cannot read log file: {exc.strerror}") from exc


def _sniff_head(head: bytes) -> str:
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff")
    lines = [ln for ln in text.splitlines()[:-1] if ln.strip()][:SNIFF_LINES]  # the last may be cut off
    first = lines[0] if lines else text
    if first.lower().replace(" ", "").startswith(_GVRET_HEADER.replace(" ", "")):
        return "gvret"
    if any(_CANDUMP.match(ln) for ln in lines) or _CANDUMP.match(first):  # a damaged first line is no reason
        return "candump"                                                  # to give up on the rest
    return "python-can"


def read_log(path: Path, stats: ReadStats, channel: str | None = None) -> Iterator[can.Message]:
    """Frames of ``path`` in file order; ``channel`` keeps only that channel's frames. The log is opened
    and read once, so a FIFO or ``/dev/stdin`` reads as a file does; lines are bounded in length."""
    fh = open_stream(path, "log file", LogError)
    regular = stat.S_ISREG(os.fstat(fh.fileno()).st_mode)
    try:
        head = _head(fh, path)
    except LogError:
        fh.close()
        raise
    raw = Prefixed(head, fh)
    with io.BufferedReader(raw) as stream:
        kind = _sniff_head(head)
        if kind == "python-can":
            yield from _read_python_can(_Source(path, head, stream, raw, regular), stats, channel)
            return
        yield from _read_text(stream, kind, stats, channel)


def _read_text(stream: BinaryIO, kind: str, stats: ReadStats, channel: str | None) -> Iterator[can.Message]:
    columns = _OLD_GVRET
    for lineno, line in enumerate(text_lines(stream), 1):
        if line is None:  # longer than any frame line: skipped unread
            _bad(stats, lineno)
            continue
        if kind == "gvret" and lineno == 1:
            columns = _GvretColumns.from_header(line)
            continue
        if not line.strip():
            continue
        msg = _parse_candump(line) if kind == "candump" else _parse_gvret(line, columns)
        if msg is None:
            _bad(stats, lineno)
            continue
        stats.channels.add(str(msg.channel))
        if channel is not None and msg.channel != channel:
            continue
        stats.frames += 1
        yield msg


class _TolerantAscReader(can.ASCReader):
    """python-can's ASC reader, but a damaged frame line is skipped and counted instead of ending the read
    (its ``__iter__`` already skips a ``None`` from the frame parsers)."""

    def __init__(self, file: BoundedText, stats: ReadStats) -> None:
        super().__init__(cast(TextIO, file))
        self._stats = stats

    def _skip(self, parse: Callable[..., can.Message | None], *args: Any) -> can.Message | None:
        try:
            return parse(*args)
        except (ValueError, IndexError, KeyError, TypeError):  # what int()/split()/Message() raise on junk
            self._stats.skipped_lines += 1
            return None

    def _process_classic_can_frame(  # type: ignore[override]
            self, line: str, msg_kwargs: dict[str, Any]) -> can.Message | None:
        return self._skip(super()._process_classic_can_frame, line, msg_kwargs)

    def _process_fd_can_frame(  # type: ignore[override]
            self, line: str, msg_kwargs: dict[str, Any]) -> can.Message | None:
        return self._skip(super()._process_fd_can_frame, line, msg_kwargs)


_MAGIC = {".blf": b"LOGG", ".mf4": b"MDF "}  # binary formats: refuse a wrong file before python-can opens it
_HEADER_BYTES = {".blf": 144, ".mf4": 64}  # python-can leaks the file handle when the header is cut short
_BLF_FILE_SIZE_AT = 16  # the header's uint64 file size (after "LOGG", the header size and 8 version bytes)


@dataclass(frozen=True)
class _Source:
    """An opened log: its path, the bytes sniffed, the stream from its first byte, and whether it is a regular
    file (python-can's SQLite, MF4 and gzip readers need one: they are given the path)."""

    path: Path
    head: bytes
    stream: BinaryIO
    raw: Prefixed  # for the byte offset reached
    regular: bool


_STREAM_READERS: dict[str, Callable[[Any], can.io.generic.MessageReader]] = {
    ".blf": can.BLFReader, ".csv": can.CSVReader, ".log": can.CanutilsLogReader, ".trc": can.TRCReader,
}


def _open_reader(src: _Source, stats: ReadStats) -> tuple[can.io.generic.MessageReader, BoundedText | None]:
    suffix = src.path.suffix.lower()
    if suffix == ".asc":
        text = BoundedText(src.stream)
        return _TolerantAscReader(text, stats), text
    if suffix == ".blf":
        return can.BLFReader(src.stream), None
    if suffix in _STREAM_READERS:
        text = BoundedText(src.stream)
        return _STREAM_READERS[suffix](text), text
    if not src.regular:
        known = ", ".join([".asc", *_STREAM_READERS])
        raise LogError(f"{src.path}: unknown log format (a stream is read as candump or GVRET text, or by "
                       f"its extension: {known}; other formats need a regular file)")
    return can.LogReader(str(src.path)), None


def _offset(src: _Source) -> int:
    """How far the reader got into the log, bytes (what it consumed, not what was buffered ahead)."""
    return src.stream.tell()


def _blf_short(src: _Source, reader: can.io.generic.MessageReader) -> str | None:
    """Why a BLF read that ended without an error ended early, or None: python-can stops silently at a
    truncated object or file."""
    declared = struct.unpack_from("<Q", src.head, _BLF_FILE_SIZE_AT)[0]
    if declared and _offset(src) < declared:
        return f"truncated BLF: its header gives {declared} bytes"
    if getattr(reader, "_tail", b""):
        return "truncated BLF: an incomplete object at the end"
    return None


def _read_python_can(src: _Source, stats: ReadStats, channel: str | None) -> Iterator[can.Message]:
    path, suffix = src.path, src.path.suffix.lower()
    magic = _MAGIC.get(suffix)
    if magic is not None:
        head = src.head[:_HEADER_BYTES[suffix]]
        if not head.startswith(magic):
            raise LogError(f"{path}: not a {suffix[1:].upper()} file (wrong header)")
        if len(head) < _HEADER_BYTES[suffix]:
            raise LogError(f"{path}: truncated {suffix[1:].upper()} file ({len(head)} bytes, "
                           f"the header alone is {_HEADER_BYTES[suffix]})")
    try:
        reader, text = _open_reader(src, stats)
    except LogError:
        raise
    except (ValueError, NotImplementedError) as exc:
        raise LogError(f"{path}: not a CAN log format this tool reads ({exc})") from exc
    except Exception as exc:
        raise LogError(f"{path}: cannot open log: {exc}") from exc
    try:
        for msg in reader:
            raw_channel = msg.channel
            if isinstance(raw_channel, int):  # ASC/BLF number channels from 0: call them can0, can1, ...
                msg.channel = f"can{raw_channel}"
            stats.channels.add(str(msg.channel))
            if channel is not None and channel not in (str(msg.channel), str(raw_channel)):
                continue
            stats.frames += 1
            yield msg
        if suffix == ".blf":
            stats.error = _blf_short(src, reader)
    except Exception as exc:  # third-party readers raise many types on damaged input
        if stats.frames == 0:
            raise LogError(f"{path}: cannot read log: {exc}") from exc
        stats.error = f"{type(exc).__name__}: {exc}"
    finally:
        stopped_at = _offset(src)  # before stop() closes the stream
        reader.stop()
        if text is not None:
            stats.skipped_lines += text.long_lines
    if stats.error:
        stats.error += f" (after {stats.frames} frames, at byte {stopped_at})"
        log.warning("%s: read stopped early: %s", path, stats.error)
