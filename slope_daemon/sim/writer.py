"""Encoding the simulated frames with ``dbc/example_vehicle.dbc`` and writing the candump log and truth CSV.

Packing is vectorised: each signal's physical value is quantised to the DBC's resolution (round to the
nearest raw step), clipped to the DBC range, replaced by the raw value labelled ``SNA`` in the DBC where the
sensor said so, and shifted into a 64-bit word per frame in the DBC's byte order (start bit, length, sign
all read from the DBC). ``tests/test_sim_writer.py`` checks every byte against cantools' own decoder.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TextIO

import cantools
import numpy as np
from numpy.typing import NDArray

from slope_daemon.outputs import atomic_output
from slope_daemon.resources import EXAMPLE_DBC, dbc_path
from slope_daemon.sim.sensors import Frames

Frame = tuple[float, int, bytes]  # (timestamp s, arbitration id, data)

CHANNEL_MAX_CHARS = 255


def channel_problem(name: str) -> str | None:
    """Why ``name`` cannot be a channel token of a candump line (None: it can). A token is 1 to
    :data:`CHANNEL_MAX_CHARS` printable ASCII characters without white space: a candump reader splits the
    line at white space, and interface names (and python-can's channel names) are ASCII."""
    if not name:
        return "must not be empty"
    if len(name) > CHANNEL_MAX_CHARS:
        return f"longer than {CHANNEL_MAX_CHARS} characters"
    bad = next((c for c in name if not "!" <= c <= "~"), None)
    if bad is not None:
        return f"{bad!r} is not allowed (printable ASCII without white space only)"
    return None


def check_channel(name: str) -> str:
    """``name`` if it is a valid channel token, else ValueError (the CLI refuses such names before)."""
    problem = channel_problem(name)
    if problem is not None:
        raise ValueError(f"channel {name!r}: {problem}")
    return name

TRUTH_COLUMNS = ("t", "slope_deg", "grade_pct", "speed_mps", "accel_mps2", "pitch_deg", "moving",
                 "dist_m", "specific_force_mps2", "bump")
"""Truth CSV columns, every 10 ms: t (s, the log's time base), slope_deg (chassis slope: road under the axles,
without suspension pitch), grade_pct (100 tan slope), speed_mps (true, before tyre error and dropout),
accel_mps2 (true dv/dt), pitch_deg (suspension pitch, nose up > 0), moving (speed > 1 mm/s), dist_m,
specific_force_mps2 (what a perfect accelerometer reads: a cos(pitch) + g sin(slope + pitch); the sensor adds
offset, noise, vibration and bump kicks), bump (1 while an axle is on a bump or pothole)."""


@functools.cache
def example_db() -> cantools.database.can.Database:
    """The example vehicle's DBC, loaded strictly once."""
    db = cantools.database.load_file(str(dbc_path(EXAMPLE_DBC)), strict=True)
    if not isinstance(db, cantools.database.can.Database):
        raise TypeError(f"{EXAMPLE_DBC} is not a CAN database")
    return db


def _raw(signal: cantools.database.can.Signal, x: NDArray[np.float64], sna: NDArray[np.bool_] | None
         ) -> NDArray[np.int64]:
    """Physical values -> raw integers (quantised, clipped to the DBC range, SNA where flagged)."""
    raw = np.rint((x - signal.offset) / signal.scale).astype(np.int64)
    if signal.minimum is not None and signal.maximum is not None:
        lims = sorted(round((lim - signal.offset) / signal.scale) for lim in (signal.minimum, signal.maximum))
        raw = np.clip(raw, lims[0], lims[1])
    if sna is not None and np.any(sna):
        codes = [int(k) for k, label in (signal.choices or {}).items() if str(label) == "SNA"]
        if not codes:
            raise ValueError(f"{signal.name} has no SNA value in {EXAMPLE_DBC}")
        raw = np.where(sna, codes[0], raw)
    return raw


def pack(frames: Frames) -> NDArray[np.uint8]:
    """The data bytes of every frame, shape (n, dlc)."""
    msg = example_db().get_message_by_name(frames.message)
    n = len(frames.t_s)
    le = np.zeros(n, dtype=np.uint64)
    be = np.zeros(n, dtype=np.uint64)
    for sig in msg.signals:
        raw = _raw(sig, frames.values[sig.name], frames.sna.get(sig.name))
        bits = (raw & ((1 << sig.length) - 1)).astype(np.uint64)  # two's complement for signed
        if sig.byte_order == "little_endian":
            le |= bits << np.uint64(sig.start)
        else:
            msb = 8 * (sig.start // 8) + 7 - sig.start % 8  # position counted from byte 0's MSB
            be |= bits << np.uint64(64 - msb - sig.length)
    data = le.astype("<u8").view(np.uint8).reshape(n, 8) | be.astype(">u8").view(np.uint8).reshape(n, 8)
    return data[:, : msg.length]


def to_frames(blocks: Sequence[Frames], start_time_s: float) -> list[Frame]:
    """All messages' frames merged in timestamp order, timestamps shifted by ``start_time_s``."""
    db = example_db()
    ts, ids, datas = [], [], []
    for b in blocks:
        ts.append(b.t_s + start_time_s)
        ids.append(np.full(len(b.t_s), db.get_message_by_name(b.message).frame_id))
        datas.append(pack(b))
    t = np.concatenate(ts)
    order = np.argsort(t, kind="stable")
    id_all = np.concatenate(ids)[order].tolist()
    data_all = np.concatenate(datas)[order]
    t_all = t[order].tolist()
    return [(ti, fid, row.tobytes()) for ti, fid, row in zip(t_all, id_all, data_all, strict=True)]


def dump_candump(frames: Sequence[Frame], out: TextIO, channel: str = "can0") -> None:
    """Write ``(t) channel ID#DATA`` lines to ``out``, as ``candump -l`` does (``can.LogReader`` reads
    them)."""
    out.writelines(f"({t:.6f}) {channel} {fid:03X}#{data.hex().upper()}\n" for t, fid, data in frames)


def dump_truth(truth: Mapping[str, NDArray[np.float64]], out: TextIO) -> None:
    """Write the truth CSV to ``out``: :data:`TRUTH_COLUMNS` first (those present), then any other columns."""
    cols = [c for c in TRUTH_COLUMNS if c in truth] + [c for c in truth if c not in TRUTH_COLUMNS]
    fmts = {"t": "%.6f", "moving": "%d", "bump": "%d"}
    table = np.column_stack([np.asarray(truth[c], dtype=np.float64) for c in cols])
    np.savetxt(out, table, fmt=[fmts.get(c, "%.6f") for c in cols], delimiter=",", header=",".join(cols),
               comments="")


def write_candump(frames: Sequence[Frame], path: str | Path, channel: str = "can0") -> None:
    """:func:`dump_candump` into the file ``path`` (:func:`~slope_daemon.outputs.atomic_output`)."""
    check_channel(channel)  # before the file is opened: a bad name leaves no empty log behind
    with atomic_output(path, encoding="ascii") as out:
        dump_candump(frames, out, channel)


def write_truth(truth: Mapping[str, NDArray[np.float64]], path: str | Path) -> None:
    """:func:`dump_truth` into the file ``path`` (:func:`~slope_daemon.outputs.atomic_output`)."""
    with atomic_output(path) as out:
        dump_truth(truth, out)
