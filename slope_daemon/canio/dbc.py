"""Loading DBC files and resolving the configured messages and signals.

Real files are often rejected by a strict parser: we always load with ``strict=False`` (overlapping
signals in unrelated messages are common) and, when cantools still refuses a file, fall back to loading
only the blocks the configuration needs (their ``BO_``/``SG_`` lines and the value tables, attributes and
comments that belong to them), logging once what was skipped and why.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal

from slope_daemon.config import MAX_INPUT_PERIOD_MS, MIN_INPUT_PERIOD_MS
from slope_daemon.errors import DbcError, SignalError
from slope_daemon.files import read_regular

log = logging.getLogger(__name__)

_KEYWORDS = frozenset({
    "VERSION", "NS_", "BS_", "BU_", "BO_", "SG_", "CM_", "BA_DEF_", "BA_DEF_DEF_", "BA_", "VAL_",
    "VAL_TABLE_", "BO_TX_BU_", "SIG_VALTYPE_", "SG_MUL_VAL_", "EV_", "ENVVAR_DATA_", "SGTYPE_",
    "SIG_GROUP_", "CAT_DEF_", "FILTER", "BA_DEF_REL_", "BA_REL_", "BA_DEF_DEF_REL_", "BU_SG_REL_",
    "BU_EV_REL_", "BU_BO_REL_", "SIG_TYPE_REF_", "SIGTYPE_VALTYPE_", "EV_DATA_",
})
_BO_RE = re.compile(r"BO_\s+(\d+)\s+(\S+?)\s*:")
_HEADER = ("VERSION", "NS_", "BS_", "BU_", "BA_DEF_", "BA_DEF_DEF_", "VAL_TABLE_")
_PER_ID = {  # statement prefix -> regex capturing the message id it belongs to
    "CM_": re.compile(r'CM_\s+(?:BO_\s+(\d+)\s+"|SG_\s+(\d+)\s+\w+\s+")'),
    "BA_": re.compile(r'BA_\s+"[^"]*"\s+(?:BO_\s+(\d+)|SG_\s+(\d+)\s+\w+)\s'),
    "VAL_": re.compile(r"VAL_\s+(\d+)\s"),
    "SIG_VALTYPE_": re.compile(r"SIG_VALTYPE_\s+(\d+)\s"),
    "BO_TX_BU_": re.compile(r"BO_TX_BU_\s+(\d+)\s"),
    "SG_MUL_VAL_": re.compile(r"SG_MUL_VAL_\s+(\d+)\s"),
}
_NETWORK_BA = re.compile(r'BA_\s+"[^"]*"\s+(?!BO_|SG_|BU_|EV_)')


def _statements(text: str) -> list[str]:
    """Split DBC text into statements: a keyword at column 0 starts one; indented lines continue it."""
    out: list[str] = []
    in_string = False
    for line in text.splitlines():
        token = line.split(maxsplit=1)[0].rstrip(":") if line.strip() else ""
        starts = not in_string and line[:1] not in (" ", "\t") and token in _KEYWORDS
        if starts or not out:
            out.append(line)
        else:
            out[-1] += "\n" + line
        in_string ^= (line.count('"') - line.count('\\"')) % 2 == 1
    return out


def _extract(text: str, needed: Iterable[str | int]) -> tuple[str, list[str], int]:
    """Keep the header and the blocks of ``needed`` messages. Returns (text, kept names, skipped count)."""
    stmts = _statements(text)
    ids: dict[int, str] = {}
    for s in stmts:
        m = _BO_RE.match(s)
        if m:
            ids[int(m.group(1))] = m.group(2)
    wanted_refs = set(needed)
    keep_ids = {fid for fid, name in ids.items()
                if name in wanted_refs or fid in wanted_refs or (fid & 0x1FFFFFFF) in wanted_refs}
    kept: list[str] = []
    for s in stmts:
        head = s.split(maxsplit=1)[0].rstrip(":") if s.strip() else ""
        if head in _HEADER:
            kept.append(s)
        elif head == "BO_":
            m = _BO_RE.match(s)
            if m and int(m.group(1)) in keep_ids:
                kept.append(s)
        elif head in _PER_ID:
            m = _PER_ID[head].match(s)
            mine = m is not None and int(next(g for g in m.groups() if g is not None)) in keep_ids
            if mine or (head == "BA_" and _NETWORK_BA.match(s)):
                kept.append(s)
    names = sorted(ids[i] for i in keep_ids)
    return "\n".join(kept) + "\n", names, len(ids) - len(keep_ids)


def load_file(path: Path, needed: Sequence[str | int]) -> Database:
    """Load one DBC file, falling back to the blocks of the ``needed`` messages if cantools rejects it."""
    raw = read_regular(path, "DBC file", DbcError).decode("utf-8", errors="replace")
    text = raw.removeprefix("\ufeff").replace("\r\n", "\n").replace("\r", "\n")  # as text mode reads it
    try:
        db = cantools.database.load_string(text, database_format="dbc", strict=False)
        assert isinstance(db, Database)
        return db
    except Exception as exc:  # cantools raises several unrelated types for a broken file
        reason = str(exc).splitlines()[0][:160]
        first_error = exc
    block_text, names, skipped = _extract(text, needed)
    if not names:
        raise DbcError(f"{path}: cantools rejected the file ({reason}) and it defines none of the "
                       f"configured messages") from first_error
    try:
        db = cantools.database.load_string(block_text, database_format="dbc", strict=False)
    except Exception as exc:
        raise DbcError(f"{path}: cantools rejected the file ({reason}), and also the blocks of "
                       f"{', '.join(names)}: {str(exc).splitlines()[0][:160]}") from exc
    log.warning("%s: cantools rejected the whole file (%s); loaded only %s, skipped %d other messages",
                path, reason, ", ".join(names), skipped)
    assert isinstance(db, Database)
    return db


@dataclass(frozen=True)
class VehicleDbc:
    """The vehicle's DBC files, each loaded on its own (IDs may repeat across buses)."""

    databases: tuple[tuple[Path, Database], ...]

    def find_message(self, ref: str | int, where: str) -> Message:
        """The message named ``ref`` (a name, or a frame id). Found in several places (files, or twice in
        one) with different definitions, it is ambiguous: a :class:`DbcError` naming two of the places."""
        found = [(path, msg) for path, db in self.databases for msg in db.messages
                 if (msg.name == ref if isinstance(ref, str) else msg.frame_id == ref)]
        shown = ref if isinstance(ref, str) else f"0x{ref:X}"
        if not found:
            files = ", ".join(p.name for p, _ in self.databases)
            raise SignalError(f"{where}: message {shown!r} is not defined in {files}")
        (path, msg), *others = found
        for other_path, other in others:
            if _definition(other) != _definition(msg):
                by_id = isinstance(ref, str) and other.frame_id != msg.frame_id
                hint = "name it by frame id, or " if by_id else ""
                raise DbcError(f"{where}: message {shown!r} is ambiguous: {_place(path, msg)} and "
                               f"{_place(other_path, other)} define it differently ({hint}remove one)")
        return msg

    def messages(self) -> list[Message]:
        return [m for _p, db in self.databases for m in db.messages]

    def cycle_time_s(self, msg: Message) -> float | None:
        """:func:`cycle_time_s` of ``msg``, one of these files' messages."""
        path = next(p for p, db in self.databases if any(m is msg for m in db.messages))
        return cycle_time_s(msg, path)


def _place(path: Path, msg: Message) -> str:
    return f"{msg.name} (frame 0x{msg.frame_id:X}) in {path}"


def _definition(msg: Message) -> tuple[object, ...]:
    """What decoding a message depends on: its frame, cycle time and signals (the message's name aside). Not
    its FD flag: a frame is decoded by its length (:mod:`slope_daemon.canio.decode`), so a maker's classic
    and FD files defining a message alike but for ``VFrameFormat`` agree."""
    signals = sorted((s.name, s.start, s.length, s.byte_order, bool(s.is_signed), bool(s.is_float),
                      float(s.scale), float(s.offset), s.unit or "", bool(s.is_multiplexer),
                      s.multiplexer_signal or "", tuple(s.multiplexer_ids or ())) for s in msg.signals)
    return msg.frame_id, bool(msg.is_extended_frame), msg.length, msg.cycle_time, tuple(signals)


def load_vehicle(paths: Sequence[Path], needed: Sequence[str | int]) -> VehicleDbc:
    return VehicleDbc(tuple((p, load_file(p, needed)) for p in paths))


def find_signal(msg: Message, name: str, where: str) -> Signal:
    for sig in msg.signals:
        if sig.name == name:
            return sig
    known = ", ".join(s.name for s in msg.signals[:12])
    raise SignalError(f"{where}: signal {name!r} is not in message {msg.name} (has: {known})")


def multiplexer_values(sig: Signal, msg: Message, where: str) -> dict[str, frozenset[int]]:
    """The multiplexer values under which ``sig`` is in a frame of ``msg``: {multiplexer signal: values},
    through every level of an extended (nested) multiplexer; empty for a signal in every frame."""
    out: dict[str, frozenset[int]] = {}
    while sig.multiplexer_ids is not None and sig.multiplexer_signal is not None:
        if sig.multiplexer_signal in out:
            raise SignalError(f"{where}: the multiplexers of {msg.name} form a loop (a broken DBC)")
        out[sig.multiplexer_signal] = frozenset(sig.multiplexer_ids)
        sig = find_signal(msg, sig.multiplexer_signal, where)
    return out


def cycle_time_s(msg: Message, path: Path) -> float | None:
    """The ``GenMsgCycleTime`` of ``msg`` (from the DBC file ``path``) in seconds; None when the DBC declares
    none (its default 0 means "not cyclic"), or declares one outside the physical range of an input
    period (``MIN_INPUT_PERIOD_MS`` .. ``MAX_INPUT_PERIOD_MS``): then a warning names the message and file,
    and the period is learned from the traffic."""
    explicit = msg.dbc.attributes.get("GenMsgCycleTime") if msg.dbc is not None else None
    ms = explicit.value if explicit is not None else msg.cycle_time  # cantools reads an explicit 0 as None
    if ms is None or (ms == 0 and explicit is None):
        return None
    if isinstance(ms, (int, float)) and MIN_INPUT_PERIOD_MS <= ms <= MAX_INPUT_PERIOD_MS:  # NaN is not
        return float(ms) / 1000.0
    log.warning("%s: message %s (0x%X): GenMsgCycleTime %r ms is not a period (outside %g..%g ms); ignored, "
                "the period is learned from the traffic", path, msg.name, msg.frame_id, ms,
                MIN_INPUT_PERIOD_MS, MAX_INPUT_PERIOD_MS)
    return None
