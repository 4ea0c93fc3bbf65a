"""``slope-daemon check LOG --config F``: does this log and this configuration make sense for a slope?

Per configured input: the frame rate against the expected period, the range of the decoded SI values and
the unit used, what was dropped and why (validity flag, signal-not-available, implausible, wrong DLC, ...),
and the longest run of one exact value (a stuck input). A note, not a warning, for frames decoded in the
other format than the DBC's (classic frames of a message it marks CAN FD, or the reverse: decoded all the
same, :mod:`slope_daemon.canio.decode`) or at another length. Then the acceleration against dv/dt from the
speed: a strongly negative correlation means the accelerometer reads the other way (``scale = -1``); a
residual ``a - dv/dt`` near zero at every speed while the estimate shows no grade anywhere means the signal is
probably dv/dt computed from the wheel speeds, with no gravity in it, and useless for a slope. Finally the
estimate itself, replayed through the same pipeline as the daemon; with a paper profile, the period its
filter ran at, and a PERIOD warning when the accelerometer's measured period is not the paper's T. The log
is read twice, in constant memory apart from float arrays of the decoded samples.

Time: the log's clock is cut into segments (:mod:`slope_daemon.pipeline.segments`: steps back, steps
forward and silences over 1 s); the checks that compare times (constant runs, the stuck tests, the
cross-check's grid) run within each segment, on grids as long as the segments, and their statistics are
pooled over all segments. The last line is the verdict, made from the warnings alone (:func:`verdict`):
"no problems found" only when there is none. A readable log exits 0 whatever it found: it is a report.
"""

from __future__ import annotations

from array import array
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
from numpy.typing import NDArray

from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.decode import CLASSIC_MAX_BYTES, Decoder, InputDecoder, Route, build_decoder
from slope_daemon.canio.logs import ReadStats, read_log, require_frames
from slope_daemon.config import Config, InputConfig
from slope_daemon.estimation.paper import PaperEstimator
from slope_daemon.files import is_regular
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.pipeline.segments import MAX_GAP_S, ClockSegments
from slope_daemon.records import Kind, Status
from slope_daemon.tools.crosscheck import MOVING_MPS, Series, cross_check
from slope_daemon.tools.replay import estimates

STUCK_ACCEL_DV = 1.0  # accel constant while the speed changes by this much, m/s
STUCK_SPEED_STD = 0.5  # speed constant (moving) while the accelerometer varies this much, m/s^2
STUCK_MIN_S = 1.0
DROPPED_SHARE = 0.5  # more than half of an input's frames dropped is a problem (a power cycle: a quarter)


@dataclass
class _Input:
    """What one configured input gave over the whole log."""

    kind: Kind
    cfg: InputConfig
    dec: InputDecoder
    frames: int = 0
    frame_t: array[float] = field(default_factory=lambda: array("d"))  # every frame's time, for the rate
    t: array[float] = field(default_factory=lambda: array("d"))
    v: array[float] = field(default_factory=lambda: array("d"))
    seg: array[int] = field(default_factory=lambda: array("q"))  # the clock segment of each sample
    drops: Counter[str] = field(default_factory=Counter)
    route: Route | None = None  # its message's frame checks and counts (set after the log is read)

    @property
    def name(self) -> str:
        return "speed" if self.kind is Kind.SPEED else "accel"

    @property
    def si_unit(self) -> str:
        return "m/s" if self.kind is Kind.SPEED else "m/s^2"


def _collect(decoder: Decoder, configs: tuple[InputConfig, InputConfig],
             frames: Iterator[can.Message], clock: ClockSegments) -> list[_Input]:
    inputs = {id(d): _Input(d.kind, c, d) for d, c in zip(decoder.inputs, configs, strict=True)}
    for msg in frames:
        t = float(msg.timestamp)
        k = clock.see(t)
        routed = decoder.samples(msg)
        if routed is None:
            continue
        for dec in routed:
            value = dec.value
            inp = inputs[id(dec)]
            inp.frames += 1
            inp.frame_t.append(t)
            if value == value:  # not NaN
                inp.t.append(t)
                inp.v.append(value)
                inp.seg.append(k)
    for inp in inputs.values():
        inp.drops = decoder.input_drops(inp.dec)  # a dropped frame counts for each input of its message
        inp.route = decoder.route(inp.dec)
    return list(inputs.values())


def _longest_run(t: NDArray[np.float64], v: NDArray[np.float64],
                 seg: NDArray[np.int64]) -> tuple[float, int, int]:
    """(duration s, first index, last index) of the longest run of one exact value within a segment."""
    if len(v) < 2:
        return 0.0, 0, 0
    breaks = np.flatnonzero((np.diff(v) != 0.0) | (np.diff(seg) != 0))
    starts = np.concatenate(([0], breaks + 1))
    ends = np.concatenate((breaks, [len(v) - 1]))
    dur = t[ends] - t[starts]
    k = int(np.argmax(dur))
    return float(dur[k]), int(starts[k]), int(ends[k])


def _describe(inp: _Input, warnings: list[str], bus_fd: bool) -> list[str]:
    cfg, dec = inp.cfg, inp.dec
    msg = dec.message
    sigs = ", ".join(f.name for f in dec.fields) + (" (mean)" if len(dec.fields) > 1 else "")
    lines = [f"[{inp.name}] {msg.name} (0x{msg.frame_id:X}) {sigs}: DBC unit {dec.unit!r}, "
             f"x{dec.gain:.6g} to {inp.si_unit}" + (f" (scale {cfg.scale:g})" if cfg.scale != 1.0 else "")]
    if cfg.valid is not None:
        lines[0] += f"; valid when {cfg.valid.signal} = {cfg.valid.equals}"
    if inp.frames == 0:
        lines.append("  no frames of this message in the log (wrong channel, bus or DBC?)")
        warnings.append(f"NO FRAMES: [{inp.name}] {msg.name} never appears in the log")
        return lines
    gaps = np.diff(np.asarray(inp.frame_t))
    steady = gaps[(gaps > 0.0) & (gaps <= 1.0)]  # silences, duplicates and clock jumps left out
    rate = 1.0 / float(np.median(steady)) if len(steady) else 0.0
    want = dec.dbc_period_s
    lines.append(f"  frames {inp.frames}, {rate:.1f} Hz over {float(steady.sum()):.1f} s of traffic"
                 + (f" (expected {1 / want:.1f} Hz)" if want else " (no period in the DBC or config)"))
    if want and rate > 0 and not 0.5 < rate * want < 2.0:
        warnings.append(f"RATE: [{inp.name}] {msg.name} comes at {rate:.1f} Hz, expected {1 / want:.1f} Hz")
    t, v, seg = _in_time_order(inp)
    good = len(v)
    lines.append(f"  samples {good} good ({100.0 * good / inp.frames:.1f} %)" + (
        f", range {v.min():.3f} .. {v.max():.3f} {inp.si_unit}, mean {v.mean():.3f}" if good else ""))
    total_drops = sum(inp.drops.values())
    if total_drops:
        lines.append("  dropped: " + ", ".join(f"{k} {n} ({100.0 * n / inp.frames:.1f} %)"
                                               for k, n in sorted(inp.drops.items())))
        if inp.drops["flagged invalid"] and cfg.valid is not None:
            lines.append(f"  validity flag {cfg.valid.signal} != {cfg.valid.equals} in "
                         f"{inp.drops['flagged invalid']} frames")
    else:
        lines.append("  dropped: none")
    lines += _format_notes(inp, bus_fd)
    if good == 0:
        warnings.append(f"NO SAMPLES: [{inp.name}] every frame was dropped ({total_drops}); check the "
                        "validity rule, the signal and the plausibility limits")
    elif total_drops > DROPPED_SHARE * inp.frames:
        warnings.append(f"DROPPED: [{inp.name}] {100.0 * total_drops / inp.frames:.1f} % of the frames were "
                        "dropped (" + ", ".join(f"{k} {n}" for k, n in sorted(inp.drops.items()))
                        + "); check the validity rule, the signal and the plausibility limits")
    run_s, i0, _ = _longest_run(t, v, seg)
    if run_s > 0:
        lines.append(f"  longest constant run: {run_s:.1f} s at {v[i0]:.3f} {inp.si_unit}")
    return lines


def _format_notes(inp: _Input, bus_fd: bool) -> list[str]:
    """Notes (not warnings) on frames of another format or length than the DBC's that were decoded all the
    same, on signals past a classic frame's 8 bytes with ``[bus] fd`` false, and a hint on frames too short
    for the signals."""
    route, msg = inp.route, inp.dec.message
    if route is None:
        return []
    lines = []
    if route.other_format:
        what = ("classic frames of a message the DBC marks CAN FD (VFrameFormat)" if route.is_fd else
                "CAN FD frames of a classic message")
        lines.append(f"  note: {route.other_format} {what}: decoded all the same (the payload layout is the "
                     "same)")
    if route.lengths:
        sizes = ", ".join(f"{n} of {size} bytes" for size, n in sorted(route.lengths.items()))
        lines.append(f"  note: frames {sizes}, not the DBC's {route.length}: decoded from their first "
                     f"{min(route.length, max(route.lengths))} bytes, which hold the signals")
    if route.min_bytes > CLASSIC_MAX_BYTES and not bus_fd:
        lines.append(f"  note: the signals use the first {route.min_bytes} bytes, more than a classic frame "
                     "has: on a live bus the daemon receives such frames only with [bus] fd = true")
    short = inp.drops["too short for its signals"]
    if short:
        lines.append(f"  {short} frames too short for the signals, which use the first {route.min_bytes} "
                     f"bytes of the DBC's {route.length}-byte {msg.name}"
                     + (" (an FD message on a classic bus?)" if route.length > CLASSIC_MAX_BYTES else ""))
    return lines


def _stuck(speed: _Input, accel: _Input, warnings: list[str]) -> None:
    ts, vs, ks = _in_time_order(speed)
    ta, va, ka = _in_time_order(accel)
    if len(vs) < 2 or len(va) < 2:
        return
    run_s, i0, i1 = _longest_run(ta, va, ka)
    same = ks == ka[i0]  # the speed in the run's segment
    if run_s >= STUCK_MIN_S and same.any():
        dv = np.interp([ta[i0], ta[i1]], ts[same], vs[same])
        if abs(dv[1] - dv[0]) >= STUCK_ACCEL_DV:
            warnings.append(f"STUCK: [accel] stays at {va[i0]:.3f} m/s^2 for {run_s:.1f} s while the speed "
                            f"changes by {abs(dv[1] - dv[0]):.1f} m/s")
    run_s, i0, i1 = _longest_run(ts, vs, ks)
    if run_s >= STUCK_MIN_S and abs(vs[i0]) > MOVING_MPS:
        inside = va[(ka == ks[i0]) & (ta >= ts[i0]) & (ta <= ts[i1])]
        if len(inside) > 10 and float(np.std(inside)) > STUCK_SPEED_STD:
            warnings.append(f"STUCK: [speed] stays at {vs[i0]:.2f} m/s for {run_s:.1f} s while the "
                            f"accelerometer varies (std {np.std(inside):.2f} m/s^2)")


def _in_time_order(inp: _Input) -> Series:
    """(t, v, segment), by segment and in time order within each (jitter back is put in order)."""
    t, v = np.asarray(inp.t, dtype=np.float64), np.asarray(inp.v, dtype=np.float64)
    seg = np.asarray(inp.seg, dtype=np.int64)
    order = np.lexsort((t, seg))
    return t[order], v[order], seg[order]


def _estimate(cfg: Config, frames: Iterable[can.Message],
              warnings: list[str]) -> tuple[list[str], float | None]:
    """Report lines of a replay through the daemon's own pipeline; the 95th percentile of |slope|, deg."""
    pipeline = build_pipeline(cfg)
    status: Counter[Status] = Counter()
    slopes: list[float] = []
    for est in estimates(pipeline, frames):
        status[est.status] += 1
        if est.status is Status.VALID:
            slopes.append(est.slope_deg)
    total = sum(status.values())
    if total == 0:
        warnings.append("NO ESTIMATE: the pipeline published nothing for this log")
        return ["estimate: no output"], None
    shares = ", ".join(f"{s.word} {100.0 * n / total:.0f} %" for s, n in sorted(status.items()))
    lines = [f"estimate ({cfg.filter.profile} profile): {total} rows: {shares}"]
    if isinstance(pipeline.estimator, PaperEstimator):
        lines += _paper_period(pipeline.estimator, warnings)
    if not slopes:
        warnings.append(f"NEVER VALID: none of the {total} estimates is valid ({shares})")
        return [*lines, "  never valid"], None
    arr = np.asarray(slopes)
    lines.append(f"  valid slope {arr.min():+.2f} .. {arr.max():+.2f} deg, median {np.median(arr):+.2f} deg")
    return lines, float(np.percentile(np.abs(arr), 95))


def _paper_period(est: PaperEstimator, warnings: list[str]) -> list[str]:
    """The period a paper profile's filter ran at (at the end of the log), and a PERIOD warning when it is not
    the paper's T: the accelerometer's measured period disagrees with ``[filter] period_s``."""
    step_ms, t_ms, measured_ms = 1000.0 * est.step_s, 1000.0 * est.T_s, 1000.0 * est.period.period_s
    if est.step_s == est.T_s:
        return [f"  step: the paper's T = {t_ms:g} ms ([filter] period_s), the accelerometer's measured "
                f"period {measured_ms:.2f} ms: the paper's filter exactly"]
    warnings.append(f"PERIOD: [accel] comes every {measured_ms:.1f} ms, not at the paper's T = {t_ms:g} ms "
                    f"([filter] period_s): {est.profile} runs at the measured period with the paper's time "
                    "constants (README \"Reproducing the paper\"), not its exact filter")
    tune = est.tuning
    return [f"  step: {step_ms:.2f} ms, the accelerometer's measured period (the paper's T = {t_ms:g} ms): "
            f"N = {tune.window} samples ({tune.window * tune.step_s:.2f} s), alpha {tune.alpha:.3g}, "
            f"Q x{tune.ratio:.3g}, R and p x{1.0 / tune.ratio:.3g}"]


def run_check(cfg: Config, log_path: Path, channel: str | None = None) -> str:
    """The ``slope-daemon check`` report (several lines, no trailing newline).

    Raises :class:`~slope_daemon.errors.SlopeError` subclasses (DbcError, SignalError, UnitError, LogError)
    for what cannot be checked at all."""
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    decoder = build_decoder(cfg, vehicle)  # its inputs: speed, then accel
    read = ReadStats()
    clock = ClockSegments()
    kept = None if is_regular(log_path) else list(read_log(log_path, read, channel))  # a stream reads once
    frames = iter(kept) if kept is not None else read_log(log_path, read, channel)
    speed, accel = _collect(decoder, (cfg.speed, cfg.accel), frames, clock)
    if not read.channels:  # not one frame on any channel: a LogError, as in every command (a wrong
        require_frames(read, log_path, channel)  # --channel is reported below, with the log's channels)
    where = f" on channel {channel}" if channel else ""
    lines = [f"slope-daemon check: {log_path}{where}, config {cfg.source}"
             + (f" (preset {cfg.preset})" if cfg.preset else ""),
             f"log: {read.summary()}; channels in the log: {', '.join(sorted(read.channels)) or 'none'}"]
    warnings: list[str] = []
    lines += _time(clock, warnings)
    for inp in (speed, accel):
        lines += _describe(inp, warnings, cfg.bus.fd)
    _stuck(speed, accel, warnings)
    again = kept if kept is not None else read_log(log_path, ReadStats(), channel)
    est_lines, max_slope = _estimate(cfg, again, warnings) if read.frames else ([], None)
    lines += cross_check(_in_time_order(speed), _in_time_order(accel), max_slope, warnings)
    lines += est_lines
    lines += [f"WARNING {w}" for w in warnings]
    lines.append(verdict(warnings))
    return "\n".join(lines)


def _time(clock: ClockSegments, warnings: list[str]) -> list[str]:
    """The log's clock: its segments, and a CLOCK warning when it steps back."""
    count = clock.index + 1
    if count <= 1:
        return []
    back = clock.steps_back
    lines = [f"time: {count} segments of the log's clock ({back} step{'s' * (back != 1)} back, "
             f"{count - 1 - back} forward or silences over {MAX_GAP_S:g} s); "
             f"{float(clock.durations_s.sum()):.1f} s of log in them, checked segment by segment"]
    if back:
        warnings.append(f"CLOCK: the log's time goes back {back} time{'s' * (back != 1)} (a spliced log or a "
                        "clock step)")
    return lines


def verdict(warnings: list[str]) -> str:
    """The report's last line, from its warnings alone: the one place that says whether it found problems."""
    if not warnings:
        return "no problems found"
    kinds = list(dict.fromkeys(w.split(":", 1)[0] for w in warnings))
    return (f"{len(warnings)} problem{'s' * (len(warnings) != 1)} found: {', '.join(kinds)} "
            "(see the WARNING lines)")
