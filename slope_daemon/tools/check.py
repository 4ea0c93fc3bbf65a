"""``slope-daemon check LOG --config F``: does this log and this configuration make sense for a slope?

Per configured input: the frame rate against the expected period, the range of the decoded SI values and
the unit used, what was dropped and why (validity flag, signal-not-available, implausible, wrong DLC, ...),
and the longest run of one exact value (a stuck input). Then the acceleration against dv/dt from the speed:
a strongly negative correlation means the accelerometer reads the other way (``scale = -1``); a residual
``a - dv/dt`` near zero at every speed while the estimate shows no grade anywhere means the signal is
probably dv/dt computed from the wheel speeds, with no gravity in it, and useless for a slope. Finally the
estimate itself, replayed through the same pipeline as the daemon. The log is read twice, in constant memory
apart from two float arrays of the decoded samples.
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
from numpy.typing import NDArray

from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.decode import Decoder, InputDecoder, build_decoder
from slope_daemon.canio.logs import ReadStats, read_log, require_frames
from slope_daemon.config import Config, InputConfig
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.records import Kind, Status
from slope_daemon.tools.replay import estimates

GRID_S = 0.1  # the cross-check resamples both inputs on this grid, s
SMOOTH_S = 1.0  # centred moving average applied to both before differentiating, s
MOVING_MPS = 1.0  # the cross-check uses only the moving parts of the log
RESIDUAL_MPS = 2.0  # the residual bands start above the wheel-speed dropout (about 2 km/h) and its smear
HIGHPASS_S = 4.0  # the sign test compares the changes: both minus their moving average over this, s
MIN_DVDT_STD = 0.2  # m/s^2: less than this much acceleration/braking cannot tell the sign
SIGN_CORR = 0.5  # |correlation| beyond this is a verdict
NO_GRAVITY_MPS2 = 0.05  # |median residual| below this in every speed band ...
NO_GRAVITY_STD = 0.1  # ... with this little scatter ...
FLAT_DEG = 0.5  # ... while the estimate never leaves +-0.5 deg: probably no gravity in the signal
SPEED_BANDS = ((RESIDUAL_MPS, 5.0), (5.0, 15.0), (15.0, 25.0), (25.0, math.inf))  # m/s
STUCK_ACCEL_DV = 1.0  # accel constant while the speed changes by this much, m/s
STUCK_SPEED_STD = 0.5  # speed constant (moving) while the accelerometer varies this much, m/s^2
STUCK_MIN_S = 1.0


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
    drops: Counter[str] = field(default_factory=Counter)

    @property
    def name(self) -> str:
        return "speed" if self.kind is Kind.SPEED else "accel"

    @property
    def si_unit(self) -> str:
        return "m/s" if self.kind is Kind.SPEED else "m/s^2"


def _collect(decoder: Decoder, configs: tuple[InputConfig, InputConfig],
             frames: Iterator[can.Message]) -> list[_Input]:
    inputs = {id(d): _Input(d.kind, c, d) for d, c in zip(decoder.inputs, configs, strict=True)}
    for msg in frames:
        routed = decoder.samples(msg)
        if routed is None:
            continue
        t = float(msg.timestamp)
        for dec in routed:
            value = dec.value
            inp = inputs[id(dec)]
            inp.frames += 1
            inp.frame_t.append(t)
            if value == value:  # not NaN
                inp.t.append(t)
                inp.v.append(value)
    for inp in inputs.values():
        inp.drops = decoder.input_drops(inp.dec)  # a dropped frame counts for each input of its message
    return list(inputs.values())


def _longest_run(t: NDArray[np.float64], v: NDArray[np.float64]) -> tuple[float, int, int]:
    """(duration s, first index, last index) of the longest run of one exact value."""
    if len(v) < 2:
        return 0.0, 0, 0
    breaks = np.flatnonzero(np.diff(v) != 0.0)
    starts = np.concatenate(([0], breaks + 1))
    ends = np.concatenate((breaks, [len(v) - 1]))
    dur = t[ends] - t[starts]
    k = int(np.argmax(dur))
    return float(dur[k]), int(starts[k]), int(ends[k])


def _describe(inp: _Input, warnings: list[str]) -> list[str]:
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
    jumps = int((gaps < -0.2).sum())
    if jumps:
        warnings.append(f"CLOCK: [{inp.name}] the log's time goes back {jumps} time{'s' * (jumps != 1)} "
                        "(a spliced log or a clock step)")
    if want and rate > 0 and not 0.5 < rate * want < 2.0:
        warnings.append(f"RATE: [{inp.name}] {msg.name} comes at {rate:.1f} Hz, expected {1 / want:.1f} Hz")
    t, v = np.asarray(inp.t), np.asarray(inp.v)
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
    if good == 0:
        warnings.append(f"NO SAMPLES: [{inp.name}] every frame was dropped ({total_drops}); check the "
                        "validity rule, the signal and the plausibility limits")
    run_s, i0, _ = _longest_run(t, v)
    if run_s > 0:
        lines.append(f"  longest constant run: {run_s:.1f} s at {v[i0]:.3f} {inp.si_unit}")
    return lines


def _stuck(speed: _Input, accel: _Input, warnings: list[str]) -> None:
    ts, vs = _in_time_order(speed)
    ta, va = _in_time_order(accel)
    if len(vs) < 2 or len(va) < 2:
        return
    run_s, i0, i1 = _longest_run(ta, va)
    if run_s >= STUCK_MIN_S:
        dv = np.interp([ta[i0], ta[i1]], ts, vs)
        if abs(dv[1] - dv[0]) >= STUCK_ACCEL_DV:
            warnings.append(f"STUCK: [accel] stays at {va[i0]:.3f} m/s^2 for {run_s:.1f} s while the speed "
                            f"changes by {abs(dv[1] - dv[0]):.1f} m/s")
    run_s, i0, i1 = _longest_run(ts, vs)
    if run_s >= STUCK_MIN_S and abs(vs[i0]) > MOVING_MPS:
        inside = va[(ta >= ts[i0]) & (ta <= ts[i1])]
        if len(inside) > 10 and float(np.std(inside)) > STUCK_SPEED_STD:
            warnings.append(f"STUCK: [speed] stays at {vs[i0]:.2f} m/s for {run_s:.1f} s while the "
                            f"accelerometer varies (std {np.std(inside):.2f} m/s^2)")


def _smooth(x: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    if n <= 1 or len(x) < n:
        return x
    kernel = np.ones(n) / n
    padded = np.concatenate((np.full(n // 2, x[0]), x, np.full(n - 1 - n // 2, x[-1])))
    return np.convolve(padded, kernel, mode="valid")


def _cross_check(speed: _Input, accel: _Input, max_slope_deg: float | None, warnings: list[str]) -> list[str]:
    lines = ["cross-check: acceleration against dv/dt from the speed"]
    ts, vs = _in_time_order(speed)
    ta, va = _in_time_order(accel)
    if len(ts) < 10 or len(ta) < 10:
        return [*lines, "  not enough samples of both inputs"]
    t0, t1 = max(ts[0], ta[0]), min(ts[-1], ta[-1])
    if t1 - t0 < 10 * SMOOTH_S:
        return [*lines, f"  both inputs together for only {max(t1 - t0, 0.0):.1f} s: too short to check"]
    grid = np.arange(t0, t1, GRID_S)
    n = max(1, round(SMOOTH_S / GRID_S))
    v = _smooth(np.interp(grid, ts, vs), n)
    a = _smooth(np.interp(grid, ta, _smooth(va, max(1, round(GRID_S / max(_period(ta), 1e-3))))), n)
    dvdt = np.gradient(v, GRID_S)
    gap_ok = _near_samples(grid, ts, 1.0) & _near_samples(grid, ta, 1.0)
    mask = (np.abs(v) > MOVING_MPS) & gap_ok
    moving_s = float(mask.sum()) * GRID_S
    if moving_s < 5.0 or float(np.std(dvdt[mask])) < MIN_DVDT_STD:
        return [*lines, f"  not enough driving to check the sign ({moving_s:.0f} s above {MOVING_MPS:g} m/s"
                        + (f", dv/dt std {np.std(dvdt[mask]):.2f} m/s^2)" if moving_s > 0 else ")")]
    # the sign test on the changes only: the slow gravity term of a on a grade would dilute the correlation
    hp = max(3, round(HIGHPASS_S / GRID_S))
    corr = float(np.corrcoef((a - _smooth(a, hp))[mask], (dvdt - _smooth(dvdt, hp))[mask])[0, 1])
    lines.append(f"  {moving_s:.0f} s moving; correlation of acceleration with dv/dt {corr:+.2f}")
    if corr <= -SIGN_CORR:
        warnings.append(f"SIGN REVERSED: the acceleration reads opposite to dv/dt (correlation {corr:+.2f}); "
                        "set scale = -1 under [accel]")
    elif corr < SIGN_CORR:
        warnings.append(f"WEAK: acceleration and dv/dt hardly agree (correlation {corr:+.2f}): is it the "
                        "longitudinal axis?")
    else:
        lines.append("  sign: OK (acceleration follows dv/dt)")
    resid = a - dvdt
    flat_everywhere = True
    for lo, hi in SPEED_BANDS:
        band = mask & (np.abs(v) >= lo) & (np.abs(v) < hi)
        if band.sum() < 20:
            continue
        med, std = float(np.median(resid[band])), float(np.std(resid[band]))
        lines.append(f"  residual a - dv/dt at {lo:g}-{hi:g} m/s: median {med:+.3f}, std {std:.3f} m/s^2 "
                     f"(gravity on a 1 % grade: 0.098)")
        flat_everywhere &= abs(med) < NO_GRAVITY_MPS2 and std < NO_GRAVITY_STD
    if flat_everywhere and corr >= SIGN_CORR and max_slope_deg is not None and max_slope_deg < FLAT_DEG:
        warnings.append("NO GRAVITY: the acceleration equals dv/dt at every speed and the estimate shows no "
                        "grade anywhere: probably a signal computed from the wheel speeds, useless for a "
                        "slope (or the whole log is on a flat road); use the accelerometer's own signal")
    return lines


def _in_time_order(inp: _Input) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t, v = np.asarray(inp.t), np.asarray(inp.v)
    order = np.argsort(t, kind="stable")  # a log whose clock jumped back: interpolation needs order
    return t[order], v[order]


def _period(t: NDArray[np.float64]) -> float:
    return float(np.median(np.diff(t))) if len(t) > 1 else 0.0


def _near_samples(grid: NDArray[np.float64], t: NDArray[np.float64], max_gap_s: float) -> NDArray[np.bool_]:
    idx = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    return (t[idx] - t[idx - 1]) <= max_gap_s


def _estimate(cfg: Config, log_path: Path, channel: str | None) -> tuple[list[str], float | None]:
    """Report lines of a replay through the daemon's own pipeline; the 95th percentile of |slope|, deg."""
    pipeline = build_pipeline(cfg)
    status: Counter[Status] = Counter()
    slopes: list[float] = []
    for est in estimates(pipeline, read_log(log_path, ReadStats(), channel)):
        status[est.status] += 1
        if est.status is Status.VALID:
            slopes.append(est.slope_deg)
    total = sum(status.values())
    if total == 0:
        return ["estimate: no output"], None
    shares = ", ".join(f"{s.word} {100.0 * n / total:.0f} %" for s, n in sorted(status.items()))
    lines = [f"estimate ({cfg.filter.profile} profile): {total} rows: {shares}"]
    if not slopes:
        return [*lines, "  never valid"], None
    arr = np.asarray(slopes)
    lines.append(f"  valid slope {arr.min():+.2f} .. {arr.max():+.2f} deg, median {np.median(arr):+.2f} deg")
    return lines, float(np.percentile(np.abs(arr), 95))


def run_check(cfg: Config, log_path: Path, channel: str | None = None) -> str:
    """The ``slope-daemon check`` report (several lines, no trailing newline).

    Raises :class:`~slope_daemon.errors.SlopeError` subclasses (DbcError, SignalError, UnitError, LogError)
    for what cannot be checked at all."""
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    decoder = build_decoder(cfg, vehicle)  # its inputs: speed, then accel
    read = ReadStats()
    speed, accel = _collect(decoder, (cfg.speed, cfg.accel), read_log(log_path, read, channel))
    if not read.channels:  # not one frame on any channel: a LogError, as in every command (a wrong
        require_frames(read, log_path, channel)  # --channel is reported below, with the log's channels)
    where = f" on channel {channel}" if channel else ""
    lines = [f"slope-daemon check: {log_path}{where}, config {cfg.source}"
             + (f" (preset {cfg.preset})" if cfg.preset else ""),
             f"log: {read.summary()}; channels in the log: {', '.join(sorted(read.channels)) or 'none'}"]
    warnings: list[str] = []
    for inp in (speed, accel):
        lines += _describe(inp, warnings)
    _stuck(speed, accel, warnings)
    est_lines, max_slope = _estimate(cfg, log_path, channel) if read.frames else ([], None)
    lines += _cross_check(speed, accel, max_slope, warnings)
    lines += est_lines
    lines += [f"WARNING {w}" for w in warnings] or ["no problems found"]
    return "\n".join(lines)
