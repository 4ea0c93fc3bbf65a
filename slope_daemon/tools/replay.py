"""Offline replay: a CAN log -> the same pipeline as the live daemon -> an estimate CSV.

Between two frames, the timer slots that the live daemon would have served are served here in the log's
own time, so the CSV holds exactly the frames the daemon would have published. Over a silence longer
than :data:`MAX_SILENT_ROWS_S` the timer rows stop (after the ``input_timeout`` is on record) and resume
with the traffic, so that a log with an hour's gap does not write an hour of identical rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import TextIO, TypeVar

import can

from slope_daemon.canio.bus import bus_event
from slope_daemon.canio.logs import ReadStats, read_log, require_frames
from slope_daemon.config import Config
from slope_daemon.pipeline.core import Pipeline, build_pipeline
from slope_daemon.pipeline.segments import ClockSegments
from slope_daemon.records import CSV_COLUMNS, Estimate, csv_row

T = TypeVar("T")
MAX_SILENT_ROWS_S = 1.0
READ_AHEAD_FRAMES = 256  # frames parsed in one run before the pipeline sees them (see _read_ahead)


@dataclass
class ReplayResult:
    rows: int
    read: ReadStats
    pipeline: Pipeline

    def summary(self) -> str:
        p = self.pipeline
        drops = ", ".join(f"{k} {v}" for k, v in sorted(p.decoder.drops.items())) or "none"
        return (f"replay: {self.read.summary()}; {p.stats.samples['speed']} speed and "
                f"{p.stats.samples['accel']} accel samples; dropped: {drops}; {self.rows} estimates")


def estimates(pipeline: Pipeline, frames: Iterable[can.Message]) -> Iterator[Estimate]:
    """Run ``frames`` (python-can Messages in time order) through ``pipeline`` as the live service does (an
    error frame through the bus adapter), yielding what it publishes."""
    last_t = -math.inf
    next_deadline, on_timer, on_message = pipeline.next_deadline, pipeline.on_timer, pipeline.on_message
    on_bus_event = pipeline.on_bus_event
    gridded = False  # the first timer slot was served (the deadline never goes back to -inf after it)
    isfinite = math.isfinite
    clock = ClockSegments()  # the shared rule: a step back of the frame clock starts over from there
    see = clock.see
    for msg in frames:
        t = msg.timestamp
        if t > last_t and isfinite(last_t):
            silent = t - last_t > MAX_SILENT_ROWS_S
            stop = last_t + MAX_SILENT_ROWS_S if silent else t
            while (deadline := next_deadline()) < stop:
                est = on_timer(deadline).estimate
                if est is None:
                    break
                yield est
            if silent:  # skip the rest of the silence: one row as the traffic resumes
                est = on_timer(t).estimate
                if est is not None:
                    yield est
        if msg.is_error_frame:
            on_bus_event(bus_event(msg))
        else:
            est = on_message(msg).estimate
            if est is not None:
                yield est
        if isfinite(t):
            see(t)
            last_t = clock.latest_s
            if not gridded:
                if next_deadline() == -math.inf:
                    first = on_timer(t).estimate  # the first timer slot starts the grid
                    if first is not None:
                        yield first
                gridded = next_deadline() != -math.inf


def segmented_estimates(pipeline: Pipeline, frames: Iterable[can.Message]) -> Iterator[tuple[int, Estimate]]:
    """:func:`estimates` with the segment (:class:`.segments.ClockSegments`) of each row: that of the frame
    it was published for, the timer rows served before a segment's first frame (earlier than it) being
    the previous segment's."""
    clock = ClockSegments()
    tag, pending, start = 0, 0, -math.inf  # the rows' segment; the segment that starts at ``start``

    def tagged() -> Iterator[can.Message]:
        nonlocal tag, pending, start
        for msg in frames:
            tag = pending
            k = clock.see(msg.timestamp)
            if k != pending:
                pending, start = k, msg.timestamp
            yield msg

    for est in estimates(pipeline, tagged()):
        if est.t >= start:
            tag = pending
        yield tag, est


def _read_ahead(frames: Iterator[T], n: int = READ_AHEAD_FRAMES) -> Iterator[T]:
    """The same items, parsed ``n`` at a time: alternating parser and pipeline frame by frame costs ~5 us a
    frame more (CPU cache locality; 31 -> 26.5 us per frame for a whole replay), memory stays bounded."""
    while chunk := list(islice(frames, n)):
        yield from chunk


def write_csv(out: TextIO, rows: Iterable[Estimate],
              on_estimate: Callable[[Estimate], None] | None = None) -> int:
    """Replay's estimate CSV to ``out``: the header, then one line per estimate (each also to
    ``on_estimate``); the number of rows."""
    out.write(",".join(CSV_COLUMNS) + "\n")
    n = 0
    for est in rows:
        out.write(csv_row(est) + "\n")
        n += 1
        if on_estimate is not None:
            on_estimate(est)
    return n


def run_replay(cfg: Config, log_path: Path, out: TextIO, channel: str | None = None,
               on_estimate: Callable[[Estimate], None] | None = None) -> ReplayResult:
    """Replay ``log_path`` and write the CSV to ``out``."""
    pipeline = build_pipeline(cfg)
    read = ReadStats()
    rows = write_csv(out, estimates(pipeline, _read_ahead(read_log(log_path, read, channel))), on_estimate)
    require_frames(read, log_path, channel)
    return ReplayResult(rows, read, pipeline)
