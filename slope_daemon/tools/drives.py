"""One drive of a set (:class:`.manifest.DriveSpec`) through the daemon's pipeline: the per-log work that
``slope-daemon batch`` and ``benchmark --real`` share.

A CAN log goes through :func:`.replay.run_replay` (exactly what ``slope-daemon replay`` runs); a recorded
table (:mod:`.signaltable`) is first encoded as the CAN frames of the example vehicle's DBC and goes
through :func:`.replay.estimates`, the same loop. The estimates can be written as replay's CSV on the way.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from slope_daemon.config import Config
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.records import Estimate
from slope_daemon.tools.manifest import DriveSpec
from slope_daemon.tools.reference import Table, load_reference
from slope_daemon.tools.replay import estimates, run_replay, write_csv
from slope_daemon.tools.signaltable import apply_masks, encode_frames, read_recorded


@dataclass(frozen=True)
class DriveReplay:
    """What the daemon published for one drive, and what it read."""

    rows: list[Estimate]
    frames: int  # CAN frames read from the log (or encoded from the table)
    drops: dict[str, int]  # the decoder's drops by reason


class _Discard(io.TextIOBase):
    def write(self, s: str) -> int:
        return len(s)


def replay_drive(drive: DriveSpec, cfg: Config, out: TextIO | None = None) -> DriveReplay:
    """Run ``drive`` with ``cfg``; the CSV of ``slope-daemon replay`` to ``out`` if given."""
    channel = drive.channel_of(cfg)
    rows: list[Estimate] = []
    if drive.log is not None:
        sink = out if out is not None else _Discard()
        result = run_replay(cfg, drive.log, sink, channel, rows.append)  # type: ignore[arg-type]
        return DriveReplay(rows, result.read.frames, dict(result.pipeline.decoder.drops))
    assert drive.table is not None and drive.format is not None
    frames = encode_frames(read_recorded(drive.table, drive.format).signals, cfg, channel)
    pipeline = build_pipeline(cfg)
    if out is None:
        rows = list(estimates(pipeline, frames))
    else:
        write_csv(out, estimates(pipeline, frames), rows.append)
    return DriveReplay(rows, len(frames), dict(pipeline.decoder.drops))


def has_reference(drive: DriveSpec) -> bool:
    """A reference CSV, or a recorded table (which carries its own)."""
    return drive.reference is not None or drive.table is not None


def reference_of(drive: DriveSpec) -> Table:
    """The drive's reference (``t``, ``slope_deg``), masked."""
    if drive.reference is not None:
        cols = dict(load_reference(drive.reference).columns)
    else:
        assert drive.table is not None and drive.format is not None
        rec = read_recorded(drive.table, drive.format)
        cols = {"t": rec.signals.t_s, "slope_deg": rec.reference_deg}
    t = np.asarray(cols["t"], dtype=np.float64)
    return {"t": t, "slope_deg": apply_masks(t, np.asarray(cols["slope_deg"], dtype=np.float64), drive.masks)}
