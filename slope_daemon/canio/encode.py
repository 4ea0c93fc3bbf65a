"""Estimate -> ROAD_SLOPE frame (and back, for consumers and tests).

Frame layout (``dbc/slope_daemon.dbc``, Intel byte order, 8 bytes, default ID 0x3F0)::

    byte 0-1  SlopeAngle    int16   0.01 deg   saturates at +-90 deg,      0x8000 = SNA
    byte 2-3  RoadGrade     int16   0.01 %     saturates at +-327.67 %,    0x8000 = SNA
    byte 4    SlopeSigma    uint8   0.02 deg   saturates at 254 (5.08 deg), 255  = SNA
    byte 5    SlopeStatus   bits 0-3 (records.Status), SlopeCounter bits 4-7 (alive counter mod 16)
    byte 6    SlopeReserved 0
    byte 7    SlopeCrc      CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over bytes 0-6

The encoder packs with :mod:`struct` (the hot path); the layout is checked once against the DBC at
construction, and the tests compare every field with cantools. NaN is never encoded: a non-finite slope or a
NaN sigma goes out as SNA with status FAULT.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from cantools.database.can import Database, Message
from cantools.database.errors import Error as CantoolsError

from slope_daemon import resources
from slope_daemon.errors import ConfigError, DbcError
from slope_daemon.records import Estimate, Status

OUTPUT_MESSAGE = "ROAD_SLOPE"
DEFAULT_FRAME_ID = 0x3F0

SLOPE_SCALE_DEG = 0.01
GRADE_SCALE_PCT = 0.01
SIGMA_SCALE_DEG = 0.02
SLOPE_MAX_RAW = 9000  # 90 deg
GRADE_MAX_RAW = 32767  # 327.67 %
SIGMA_MAX_RAW = 254  # 5.08 deg
INT16_SNA = -32768
SIGMA_SNA = 255
COUNTER_MODULO = 16

# (name, start bit, length, signed, scale) as the struct packing below assumes them.
LAYOUT: tuple[tuple[str, int, int, bool, float], ...] = (
    ("SlopeAngle", 0, 16, True, SLOPE_SCALE_DEG),
    ("RoadGrade", 16, 16, True, GRADE_SCALE_PCT),
    ("SlopeSigma", 32, 8, False, SIGMA_SCALE_DEG),
    ("SlopeStatus", 40, 4, False, 1.0),
    ("SlopeCounter", 44, 4, False, 1.0),
    ("SlopeReserved", 48, 8, False, 1.0),
    ("SlopeCrc", 56, 8, False, 1.0),
)

_HEAD = struct.Struct("<hhBBB")  # slope, grade, sigma, status|counter<<4, reserved


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table()


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, not reflected, xor-out 0xFF (``b"123456789"`` -> 0x4B)."""
    crc = 0xFF
    table = _CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def shipped_dbc_path() -> Path:
    """The output DBC shipped with the package (wheel: ``slope_daemon/dbc``; source tree: ``<repo>/dbc``)."""
    try:
        return resources.dbc_path(resources.OUTPUT_DBC)
    except FileNotFoundError as exc:
        raise DbcError(str(exc)) from exc


def load_output_db(path: Path | None = None) -> Database:
    """Load the output DBC strictly; :class:`DbcError` naming the file when that fails."""
    dbc = path or shipped_dbc_path()
    try:
        db = cantools.database.load_file(str(dbc), strict=True)
    except (OSError, CantoolsError, ValueError) as exc:
        raise DbcError(f"{dbc}: cannot load output DBC: {exc}") from exc
    if not isinstance(db, Database):
        raise DbcError(f"{dbc}: not a CAN database")
    return db


def _resolve(db: Database, message: str | int) -> Message:
    try:
        if isinstance(message, int):
            return db.get_message_by_frame_id(message)
        return db.get_message_by_name(message)
    except KeyError as exc:
        raise DbcError(f"output DBC: no message {message!r}") from exc


def check_layout(msg: Message) -> None:
    """Raise :class:`DbcError` unless ``msg`` has exactly the layout this module packs."""
    if msg.length != 8:
        raise DbcError(f"output DBC: message {msg.name} must be 8 bytes, is {msg.length}")
    for name, start, length, signed, scale in LAYOUT:
        try:
            sig = msg.get_signal_by_name(name)
        except KeyError as exc:
            raise DbcError(f"output DBC: message {msg.name} lacks signal {name}") from exc
        if (sig.start, sig.length, sig.is_signed, sig.byte_order, float(sig.scale), float(sig.offset)) != (
                start, length, signed, "little_endian", scale, 0.0):
            raise DbcError(f"output DBC: signal {msg.name}.{name} does not have the ROAD_SLOPE layout")


def _raw_int16(value: float, limit: int) -> int:
    if value >= limit:
        return limit
    if value <= -limit:
        return -limit
    return round(value)


def raw_fields(e: Estimate) -> tuple[int, int, int, int]:
    """(slope, grade, sigma, status) raw values with saturation; NaN/inf slope or NaN sigma -> SNA + FAULT."""
    status = int(e.status) if 0 <= int(e.status) <= Status.FAULT else int(Status.FAULT)
    slope = e.slope_rad
    if math.isfinite(slope):
        slope_raw = _raw_int16(math.degrees(slope) / SLOPE_SCALE_DEG, SLOPE_MAX_RAW)
        grade_raw = _raw_int16(100.0 * math.tan(slope) / GRADE_SCALE_PCT, GRADE_MAX_RAW)
    else:
        slope_raw = grade_raw = INT16_SNA
        status = int(Status.FAULT)
    sigma = e.sigma_rad
    if sigma != sigma:  # NaN
        sigma_raw = SIGMA_SNA
        status = int(Status.FAULT)
    else:
        s = math.degrees(sigma) / SIGMA_SCALE_DEG if sigma < 1e6 else float(SIGMA_MAX_RAW)
        sigma_raw = SIGMA_MAX_RAW if s >= SIGMA_MAX_RAW else (0 if s <= 0.0 else round(s))
    return slope_raw, grade_raw, sigma_raw, status


class Encoder:
    """Builds ROAD_SLOPE frames; the alive counter advances with every frame built.

    ``db`` defaults to the shipped DBC; ``frame_id`` (the ``[output] frame_id`` setting) overrides the DBC's
    ID; IDs above 0x7FF are sent as extended frames.
    """

    def __init__(self, db: Database | None = None, *, message: str | int = OUTPUT_MESSAGE,
                 frame_id: int | None = None) -> None:
        self.message = _resolve(db if db is not None else load_output_db(), message)
        check_layout(self.message)
        fid = self.message.frame_id if frame_id is None else frame_id
        if not 0 <= fid <= 0x1FFFFFFF:
            raise ConfigError(f"[output] frame_id: {fid:#x} is not a CAN ID (0..0x1FFFFFFF)")
        self.frame_id: int = fid
        self.is_extended_id: bool = fid > 0x7FF or (frame_id is None and self.message.is_extended_frame)
        cycle_ms = self.message.cycle_time
        self.cycle_time_s: float | None = cycle_ms / 1000.0 if cycle_ms else None
        self.counter = 0  # the counter value of the next frame

    def pack(self, e: Estimate) -> bytes:
        """The 8 data bytes for ``e``; advances the alive counter."""
        slope_raw, grade_raw, sigma_raw, status = raw_fields(e)
        head = _HEAD.pack(slope_raw, grade_raw, sigma_raw, status | (self.counter << 4), 0)
        self.counter = (self.counter + 1) % COUNTER_MODULO
        return head + bytes((crc8_j1850(head),))

    def encode(self, e: Estimate) -> can.Message:
        """A ready-to-send :class:`can.Message` for ``e``; advances the alive counter."""
        return can.Message(arbitration_id=self.frame_id, is_extended_id=self.is_extended_id,
                           data=self.pack(e), check=False)


@dataclass(frozen=True, slots=True)
class SlopeFrame:
    """A decoded ROAD_SLOPE frame. Physical values are NaN where the frame says SNA."""

    slope_deg: float
    grade_pct: float
    sigma_deg: float
    status: int  # records.Status value; 5..15 are reserved (treat as fault)
    counter: int
    crc: int
    crc_ok: bool
    lost: int | None = None  # frames missing before this one by the counter (0 = in sequence, None = unknown)

    @property
    def usable(self) -> bool:
        """CRC right, counter in sequence (or first frame) and status valid or degraded."""
        return self.crc_ok and (self.lost is None or self.lost == 0) and self.status in (Status.VALID,
                                                                                       Status.DEGRADED)


def decode_frame(data: bytes) -> SlopeFrame:
    """Decode 8 ROAD_SLOPE bytes (no counter check; see :class:`FrameChecker`)."""
    if len(data) != 8:
        raise ValueError(f"ROAD_SLOPE has 8 bytes, got {len(data)}")
    slope_raw, grade_raw, sigma_raw, status_counter, _ = _HEAD.unpack_from(data)
    return SlopeFrame(
        slope_deg=math.nan if slope_raw == INT16_SNA else slope_raw * SLOPE_SCALE_DEG,
        grade_pct=math.nan if grade_raw == INT16_SNA else grade_raw * GRADE_SCALE_PCT,
        sigma_deg=math.nan if sigma_raw == SIGMA_SNA else sigma_raw * SIGMA_SCALE_DEG,
        status=status_counter & 0x0F,
        counter=status_counter >> 4,
        crc=data[7],
        crc_ok=crc8_j1850(bytes(data[:7])) == data[7],
    )


class FrameChecker:
    """What a consumer does: decode, check the CRC and that the alive counter advanced by one."""

    def __init__(self) -> None:
        self.last_counter: int | None = None
        self.crc_errors = 0
        self.lost_frames = 0
        self.repeated = 0

    def check(self, data: bytes) -> SlopeFrame:
        f = decode_frame(data)
        if not f.crc_ok:
            self.crc_errors += 1
            return f
        lost = None if self.last_counter is None else (f.counter - self.last_counter - 1) % COUNTER_MODULO
        if lost == COUNTER_MODULO - 1:
            self.repeated += 1  # same counter again: frozen publisher
        elif lost:
            self.lost_frames += lost
        self.last_counter = f.counter
        return SlopeFrame(f.slope_deg, f.grade_pct, f.sigma_deg, f.status, f.counter, f.crc, f.crc_ok, lost)
