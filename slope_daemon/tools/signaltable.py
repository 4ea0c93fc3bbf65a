"""Recorded signal tables (speed and accelerometer as columns, e.g. KITTI's OXTS files) as CAN frames.

A recorded table has no CAN frames, but the daemon should see one exactly as a gateway would: its two
columns are encoded with a DBC (by default the example vehicle's, ``dbc/example_vehicle.dbc``, the
built-in config's messages) into python-can Messages at the table's own timestamps, so that the DBC,
decode, input timeouts and publish schedule are all exercised by the replay of a real drive.

Encoding (:func:`encode_frames`) is the inverse of :class:`.canio.decode.InputDecoder` for the config's
inputs: SI value -> the DBC's physical unit (the config's ``unit``/``scale``) -> raw, rounded to the
signal's resolution (so the decoded value is within half a raw step of the table's), clipped to the DBC
range and never onto a signal-not-available raw value; the validity flag is set to its ``equals``, a
multiplexer to the first value that selects the signal, every other signal of the message to raw 0. The
speed frame of a row comes before its accelerometer frame (same timestamp); a message carrying both is one
frame.

KITTI OXTS (``kitti-oxts``, see ``../shared/data/real/SOURCES.md``): speed along the path
``sqrt(vn^2 + ve^2 + vu^2)``, accelerometer ``ax`` (body-frame specific force, gravity included), time
``t_s``. Its reference (:func:`path_grade_deg`) is the path grade ``atan2(vu, hypot(vn, ve))`` over a
centred window of ``window_s`` (sum of ``vu`` over sum of ``hypot(vn, ve)``), NaN unless the window lies
inside the drive and the car moves at ``>= min_speed_mps`` at every sample of it.

A row with ``posmode`` and ``velmode`` both -1 (no GPS solution in that packet) was filled in by the
recording, not measured: on the development drives every field of such a row is the straight line
between its measured neighbours (to the float's precision), and 2011_09_30_drive_0028 starts with 1.4 s
of them on a straight line into its first measured packet, a speed rising at exactly 0.554 m/s^2 beside
an ``ax`` ramping from -0.2 to +0.4. A bus would have carried no frame for a packet that never came, so
none is encoded (:attr:`SignalTable.measured`): the daemon sees the gap and its input timeouts, not the
straight line. The reference is unknown at such a row;
a window around a measured row may hold some, whose ``vu`` is the straight line between two measured
packets (leaving out every such window too gave KITTI pooled 0.349 instead of 0.348, with 3 % fewer
samples).

Command line (writes ``NAME.candump.log``, ``NAME_reference.csv`` (``t_s,slope_deg``) and ``NAME.toml``, the
config that replays the log, into ``--out-dir``)::

    python -m slope_daemon.tools.signaltable DRIVE_oxts.csv --out-dir DIR [--name NAME] [--channel can0]
        [--mask T0:T1]...
    slope-daemon replay DIR/NAME.candump.log --config DIR/NAME.toml --out est.csv
    slope-daemon evaluate est.csv DIR/NAME_reference.csv

Errors are one line ``slope-daemon: ...`` with the exit codes of ``slope-daemon`` (README "Exit codes").
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from cantools.database.can import Message
from numpy.typing import NDArray

from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.decode import BitField, InputDecoder, build_decoder
from slope_daemon.config import Config, load_config
from slope_daemon.errors import ConfigError, LogError, SlopeError, UsageError
from slope_daemon.outputs import atomic_output, check_outputs
from slope_daemon.records import Kind
from slope_daemon.sim.writer import check_channel
from slope_daemon.tools.reference import read_table

FloatArray = NDArray[np.float64]
Mask = tuple[float, float]  # a closed time range [t0, t1] in s (the log's clock) left out of the reference

FORMATS = ("kitti-oxts",)
KITTI_COLUMNS = ("t", "vn", "ve", "vu", "ax")
REFERENCE_WINDOW_S = 1.0
REFERENCE_MIN_SPEED_MPS = 3.0
TIME_EPS_S = 1e-6  # a sample this close to a window's edge is inside it (rounding of the times)
FILLED_MODE = -1.0  # OXTS posmode and velmode of a packet the recording filled in


@dataclass(frozen=True)
class SignalTable:
    """A drive's inputs as columns in SI units, ``t_s`` increasing (the log's clock)."""

    t_s: FloatArray
    speed_mps: FloatArray
    accel_mps2: FloatArray
    measured: NDArray[np.bool_] | None = None  # False: a row the recording filled in; no frame for it

    def period_s(self) -> float:
        """The median sample period."""
        return float(np.median(np.diff(self.t_s))) if len(self.t_s) > 1 else math.nan


@dataclass(frozen=True)
class Recorded:
    """A recorded drive: its inputs and the reference slope on the same times (NaN = unknown)."""

    signals: SignalTable
    reference_deg: FloatArray


def path_grade_deg(t_s: FloatArray, vn: FloatArray, ve: FloatArray, vu: FloatArray,
                   window_s: float = REFERENCE_WINDOW_S,
                   min_speed_mps: float = REFERENCE_MIN_SPEED_MPS) -> FloatArray:
    """The path grade at each ``t_s`` over the centred window ``[t - window_s/2, t + window_s/2]`` (a sample
    within :data:`TIME_EPS_S` of an edge is in): ``atan2(sum vu, sum hypot(vn, ve))`` in deg; NaN where the
    window reaches beyond the table (by more than half a period) or the path speed of any sample in it is
    below ``min_speed_mps``."""
    t = np.asarray(t_s, dtype=np.float64)
    half = window_s / 2.0
    horizontal = np.hypot(vn, ve)
    slow = (np.sqrt(horizontal**2 + np.asarray(vu) ** 2) < min_speed_mps) | ~np.isfinite(horizontal + vu)
    lo = np.searchsorted(t, t - half - TIME_EPS_S, side="left")
    hi = np.searchsorted(t, t + half + TIME_EPS_S, side="right")
    csum = np.concatenate(([0.0], np.cumsum(np.where(slow, 0.0, vu))))
    hsum = np.concatenate(([0.0], np.cumsum(np.where(slow, 0.0, horizontal))))
    nslow = np.concatenate(([0], np.cumsum(slow)))
    grade = np.degrees(np.arctan2(csum[hi] - csum[lo], hsum[hi] - hsum[lo]))
    tol = 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    inside = (t - half >= t[0] - tol) & (t + half <= t[-1] + tol) if len(t) else np.zeros(0, dtype=bool)
    return np.where(inside & (nslow[hi] - nslow[lo] == 0), grade, np.nan)


def apply_masks(t_s: FloatArray, values: FloatArray, masks: Sequence[Mask]) -> FloatArray:
    """``values`` with NaN at every time inside one of the closed ranges ``masks``."""
    out = np.array(values, dtype=np.float64)
    for t0, t1 in masks:
        out[(t_s >= t0) & (t_s <= t1)] = np.nan
    return out


def read_kitti_oxts(path: str | Path) -> Recorded:
    """A KITTI OXTS CSV (``frame,timestamp,t_s,`` then the 30 OXTS fields): inputs and path grade."""
    cols = read_table(path, KITTI_COLUMNS, text={"timestamp"})
    t = np.asarray(cols["t"], dtype=np.float64)
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise LogError(f"{path}: t_s must increase from row to row (at least 2 rows)")
    vn, ve, vu = (np.asarray(cols[k], dtype=np.float64) for k in ("vn", "ve", "vu"))
    speed = np.sqrt(vn**2 + ve**2 + vu**2)
    measured = None
    if "posmode" in cols and "velmode" in cols:  # both -1: the packet was filled in (module docstring)
        filled = (np.asarray(cols["posmode"], dtype=np.float64) == FILLED_MODE) & (
            np.asarray(cols["velmode"], dtype=np.float64) == FILLED_MODE)
        measured = ~filled
        if int(measured.sum()) < 2:
            raise LogError(f"{path}: fewer than 2 measured rows (posmode and velmode are -1 in the others)")
    table = SignalTable(t, speed, np.asarray(cols["ax"], dtype=np.float64), measured)
    grade = path_grade_deg(t, vn, ve, vu)
    if measured is not None:
        grade[~measured] = np.nan  # unknown where nothing was measured
    return Recorded(table, grade)


def read_recorded(path: str | Path, fmt: str) -> Recorded:
    """A recorded table of format ``fmt`` (one of :data:`FORMATS`)."""
    if fmt == "kitti-oxts":
        return read_kitti_oxts(path)
    raise ConfigError(f"{path}: unknown table format {fmt!r} (known: {', '.join(FORMATS)})")


def _raw(field: BitField, sig_min: float | None, sig_max: float | None, physical: FloatArray,
         sna: bool) -> NDArray[np.int64]:
    """DBC physical values -> raw integers: rounded, clipped to the DBC and bit range, off the SNA codes."""
    raw = np.rint((physical - field.offset) / field.scale)
    lo, hi = (-(field.mask >> 1) - 1, field.mask >> 1) if field.signed else (0, field.mask)
    if sna:  # keep clear of the patterns the decoder reads as "not available"
        lo, hi = (lo + 1, hi - 1) if field.signed else (1 if field.offset != 0.0 else 0, hi - 1)
    if sig_min is not None and sig_max is not None and sig_min < sig_max:
        a, b = sorted(((sig_min - field.offset) / field.scale, (sig_max - field.offset) / field.scale))
        lo, hi = max(lo, math.ceil(a - 1e-9)), min(hi, math.floor(b + 1e-9))
    clipped: NDArray[np.int64] = np.clip(np.nan_to_num(raw, nan=0.0), lo, hi).astype(np.int64)
    return clipped


def _raw_columns(dec: InputDecoder, si: FloatArray, sna: bool) -> dict[str, NDArray[np.int64]]:
    """The raw values of one input's signals (and its flag and multiplexers) for every row."""
    physical = np.asarray(si, dtype=np.float64) / dec.gain
    out = {}
    for field in dec.fields:
        sig = dec.message.get_signal_by_name(field.name)
        out[field.name] = _raw(field, sig.minimum, sig.maximum, physical, sna)
    if dec.valid_field is not None:
        out[dec.valid_field.name] = np.full(len(si), dec.valid_equals, dtype=np.int64)
    for mux, ids in dec.multiplexers:
        out[mux.name] = np.full(len(si), min(ids), dtype=np.int64)
    return out


def encode_frames(table: SignalTable, cfg: Config | None = None, channel: str = "can0") -> list[can.Message]:
    """The table's measured rows as CAN frames of ``cfg``'s inputs (default: the built-in config, the
    example vehicle's DBC), timestamps = ``table.t_s``, in time order (see the module docstring)."""
    cfg = cfg if cfg is not None else load_config()
    check_channel(channel)
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    decoder = build_decoder(cfg, vehicle)
    columns = {Kind.SPEED: table.speed_mps, Kind.ACCEL: table.accel_mps2}
    sna = {Kind.SPEED: cfg.speed.sna, Kind.ACCEL: cfg.accel.sna}
    messages: dict[int, tuple[Message, dict[str, NDArray[np.int64]]]] = {}  # speed's message first
    for dec in sorted(decoder.inputs, key=lambda d: d.kind is not Kind.SPEED):
        _msg, raws = messages.setdefault(id(dec.message), (dec.message, {}))
        raws.update(_raw_columns(dec, columns[dec.kind], sna[dec.kind]))
    encoders = []
    for msg, raws in messages.values():
        lists = {k: v.tolist() for k, v in raws.items()}
        encoders.append((msg, [(s.name, lists.get(s.name)) for s in msg.signals]))
    frames = []
    for i, t in enumerate(table.t_s.tolist()):
        if table.measured is not None and not table.measured[i]:
            continue  # filled in by the recording: no frame came
        for msg, signals in encoders:
            data = {name: 0 if values is None else values[i] for name, values in signals}
            frames.append(can.Message(timestamp=t, arbitration_id=msg.frame_id,
                                      is_extended_id=bool(msg.is_extended_frame), is_fd=bool(msg.is_fd),
                                      data=msg.encode(data, scaling=False, strict=False), channel=channel))
    return frames


def candump_lines(frames: Sequence[can.Message]) -> list[str]:
    """``(t) channel ID#DATA`` lines as ``candump -L`` writes them (``ID##F...`` for CAN FD)."""
    out = []
    for m in frames:
        fid = f"{m.arbitration_id:08X}" if m.is_extended_id else f"{m.arbitration_id:03X}"
        sep = "##0" if m.is_fd else "#"
        out.append(f"({m.timestamp:.6f}) {m.channel} {fid}{sep}{bytes(m.data).hex().upper()}\n")
    return out


def write_candump(frames: Sequence[can.Message], path: str | Path) -> None:
    """The frames as a candump log file (written atomically)."""
    with atomic_output(path, encoding="ascii") as out:
        out.writelines(candump_lines(frames))


def write_reference(t_s: FloatArray, slope_deg: FloatArray, path: str | Path) -> None:
    """A reference CSV ``t_s,slope_deg`` (``nan`` where unknown), as ``slope-daemon evaluate`` reads it."""
    with atomic_output(path) as out:
        out.write("t_s,slope_deg\n")
        out.writelines(f"{t:.6f},{'nan' if math.isnan(s) else f'{s:.5f}'}\n"
                       for t, s in zip(t_s.tolist(), slope_deg.tolist(), strict=True))


def replay_config(table: SignalTable, channel: str = "can0") -> str:
    """The config (TOML) that replays :func:`encode_frames`'s log with the built-in example vehicle: the
    inputs' period is the table's (the DBC's 10/20 ms would time a 10 Hz table out)."""
    period_ms = round(1000.0 * table.period_s(), 1)
    return (f"# replays a recorded table encoded by slope_daemon.tools.signaltable (example vehicle DBC)\n"
            f"[bus]\nchannel = \"{channel}\"\n\n[speed]\nperiod_ms = {period_ms:g}\n\n"
            f"[accel]\nperiod_ms = {period_ms:g}\n")


def export(table_path: Path, out_dir: Path, name: str, fmt: str = "kitti-oxts", channel: str = "can0",
           masks: Sequence[Mask] = ()) -> tuple[Path, Path, Path]:
    """Write ``NAME.candump.log``, ``NAME_reference.csv`` and ``NAME.toml`` into ``out_dir``."""
    check_channel(channel)
    paths = (out_dir / f"{name}.candump.log", out_dir / f"{name}_reference.csv", out_dir / f"{name}.toml")
    check_outputs(paths, [table_path])
    rec = read_recorded(table_path, fmt)
    frames = encode_frames(rec.signals, channel=channel)
    write_candump(frames, paths[0])
    write_reference(rec.signals.t_s, apply_masks(rec.signals.t_s, rec.reference_deg, masks), paths[1])
    with atomic_output(paths[2]) as out:
        out.write(replay_config(rec.signals, channel))
    return paths


def _mask(text: str) -> Mask:
    try:
        t0, t1 = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T0:T1 in seconds, got {text!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 <= t1):
        raise argparse.ArgumentTypeError(f"expected finite T0 <= T1, got {text!r}")
    return (t0, t1)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m slope_daemon.tools.signaltable",
                                description="Write a recorded signal table (a KITTI OXTS CSV) as a candump "
                                "log of the example vehicle, its reference CSV and the config to replay it.")
    p.add_argument("table", type=Path, help="the recorded table (e.g. DERIVED_<drive>_oxts.csv)")
    p.add_argument("--out-dir", type=Path, required=True, help="folder for NAME.candump.log, "
                   "NAME_reference.csv, NAME.toml")
    p.add_argument("--name", help="output name (default: the table's name without _oxts.csv)")
    p.add_argument("--format", default="kitti-oxts", choices=FORMATS, help="table format")
    p.add_argument("--channel", default="can0", help="CAN channel written in the log (default can0)")
    p.add_argument("--mask", type=_mask, action="append", default=[], metavar="T0:T1",
                   help="a time range (s, the table's t_s) with an unknown reference (repeatable)")
    args = p.parse_args(argv)
    name = args.name or args.table.name.removesuffix(".csv").removesuffix("_oxts").removeprefix("DERIVED_")
    try:
        if not args.out_dir.is_dir():
            raise UsageError(f"--out-dir {args.out_dir}: not a folder")
        try:
            check_channel(args.channel)
        except ValueError as e:
            raise UsageError(f"--channel: {e}") from None
        for path in export(args.table, args.out_dir, name, args.format, args.channel, args.mask):
            print(path)
    except SlopeError as e:
        print(f"slope-daemon: {e}", file=sys.stderr)
        return e.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
