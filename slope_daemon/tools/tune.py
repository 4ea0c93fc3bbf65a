"""``slope-daemon tune LOG [--truth TRUTH.csv]``: the paper's section 3 as a tool.

1. The measurement variances of speed and acceleration (the paper's R1, eq. 7). The paper took the variance
   of the signals themselves during an uphill run (0.3129 m^2/s^2 and 0.0831 m^2/s^4): "as the paper did" is
   ``np.var`` of the decoded signals over the log, which counts the driving (every change of speed) as
   noise. The noise-only variance is that of the high-pass residual (signal minus its 0.1 s Gaussian
   smoothing, divided by the share of white noise left in it): what a sensor noise model means.
2. The log replayed through the daemon's own pipeline over the paper's grid -- ``paper-fixed`` with
   ``R = R1, 100 R1, 1e4 R1, 1e6 R1`` at ``Q = I`` and ``Q = 0.01 I, I, 100 I`` at ``R3`` (R1 is the paper's
   constant, so that the settings are the paper's) -- over the adaptive rule's window ``N`` and gain ``p``
   (``paper``), and ``default`` for reference.
3. Per setting, with a truth: the paper's metrics (response delay, error range, error variance) and the RMSE
   (:func:`.evaluate.evaluate`); the suggestion is the lowest RMSE. Without a truth: the estimate's noise
   (std of its part above 1 Hz: 0.15 s Gaussian high-pass) and its lag behind the unfiltered slope
   ``(a - dv/dt)/g`` (the cross-correlation peak); the suggestion is the quietest setting whose lag is at
   most :data:`MAX_LAG_S`.
The log is read and decoded once; the replays share the frames and the DBC.

Time: of a log whose clock steps or pauses (:mod:`slope_daemon.pipeline.segments`), the variances, the raw
slope and the noise and lag come from the longest segment (both inputs together longest) and its rows of
each replay; the metrics against a truth use every row. A log whose longest segment is shorter than
:data:`MIN_TUNE_S` is refused (LogError).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from numpy.typing import NDArray

from slope_daemon.calibration.inputs import Samples, decode_frames
from slope_daemon.calibration.signal import gaussian, resample
from slope_daemon.canio.dbc import VehicleDbc, load_vehicle
from slope_daemon.canio.logs import ReadStats, read_log, require_frames
from slope_daemon.config import Config, FilterConfig
from slope_daemon.errors import LogError
from slope_daemon.estimation.paper import R1
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.tools.evaluate import Metrics, evaluate, load_truth
from slope_daemon.tools.progress import Progress
from slope_daemon.tools.replay import segmented_estimates
from slope_daemon.units import G_MPS2

FloatArray = NDArray[np.float64]

FIXED_R = (1.0, 1e2, 1e4, 1e6)  # R1, R2, R3, R4 at Q = I
FIXED_Q = (0.01, 100.0)  # ... and Q = 0.01 I, 100 I at R3 (Q = I at R3 is above)
WINDOWS = (25, 50, 100, 200)  # adaptive rule N, samples
GAINS = (1e2, 1e3, 1e4, 1e5)  # adaptive rule p
MAX_LAG_S = 1.0  # without a truth: the quietest setting with at most this lag is suggested
GRID_DT_S = 0.01
MIN_TUNE_S = 5.0  # the longest segment with both inputs must be this long, s


@dataclass(frozen=True)
class Setting:
    label: str
    filter: FilterConfig


@dataclass(frozen=True)
class Outcome:
    setting: Setting
    metrics: Metrics | None  # with a truth
    noise_deg: float  # std of the estimate above ~1 Hz
    lag_s: float  # behind the unfiltered slope (cross-correlation)


def settings(base: FilterConfig) -> list[Setting]:
    """The paper's grid, the adaptive rule's N x p, and ``default``."""
    fixed = dataclasses.replace(base, profile="paper-fixed")
    out = [Setting(f"paper-fixed R={r:g}*R1 Q=I",
                   dataclasses.replace(fixed, fixed_r_scale=r, fixed_q_scale=1.0)) for r in FIXED_R]
    out += [Setting(f"paper-fixed R=1e4*R1 Q={q:g}*I", dataclasses.replace(fixed, fixed_r_scale=1e4,
                                                                           fixed_q_scale=q)) for q in FIXED_Q]
    out += [Setting(f"paper N={n} p={p:g}", dataclasses.replace(base, profile="paper", window=n, gain=p))
            for n in WINDOWS for p in GAINS]
    out.append(Setting("default", dataclasses.replace(base, profile="default")))
    return out


def variances(samples: Samples) -> tuple[tuple[float, float], tuple[float, float]]:
    """((speed, accel) variance of the signals as the paper computed R1, (speed, accel) noise-only)."""
    paper = (float(np.var(samples.speed_mps)), float(np.var(samples.accel_mps2)))
    noise = []
    for t, x in ((samples.t_speed_s, samples.speed_mps), (samples.t_accel_s, samples.accel_mps2)):
        if len(t) < 50:
            noise.append(math.nan)
            continue
        steps = np.diff(t)
        steps = steps[steps > 0.0]
        if not steps.size:
            noise.append(math.nan)
            continue
        dt = float(np.median(steps))
        grid = np.arange(t[0], t[-1], dt)
        xg, ok = resample(grid, t, x)
        k = gaussian(0.1, dt)
        hp = xg - np.convolve(xg, k, mode="same")
        half = len(k) // 2
        ok[:half] = ok[len(ok) - half:] = False
        kept = 1.0 - 2.0 * float(k[half]) + float(np.sum(k * k))  # white noise's share left in the residual
        noise.append(float(np.var(hp[ok])) / kept if ok.any() else math.nan)
    return paper, (noise[0], noise[1])


def raw_slope(samples: Samples) -> tuple[FloatArray, FloatArray]:
    """The unfiltered slope ``(a - dv/dt) / g`` (deg) on a 100 Hz grid (dv/dt over a 60 ms Gaussian)."""
    t0 = max(samples.t_speed_s[0], samples.t_accel_s[0])
    t1 = min(samples.t_speed_s[-1], samples.t_accel_s[-1])
    grid = np.arange(t0, t1, GRID_DT_S)
    a, _ = resample(grid, samples.t_accel_s, samples.accel_mps2)
    v, _ = resample(grid, samples.t_speed_s, samples.speed_mps)
    u = np.convolve(v, gaussian(0.06, GRID_DT_S, derivative=True), mode="same")
    return grid, np.degrees(np.clip((a - u) / G_MPS2, -1.0, 1.0))


def noise_and_lag(t: FloatArray, slope_deg: FloatArray, ok: NDArray[np.bool_], raw_t: FloatArray,
                  raw_deg: FloatArray) -> tuple[float, float]:
    """(std of the estimate above ~1 Hz, lag behind the raw slope by cross-correlation) -- no truth needed."""
    if ok.sum() < 200 or len(raw_t) < 200:
        return math.nan, math.nan
    order = np.argsort(t[ok], kind="stable")  # jitter within a segment may put a row slightly early
    est = np.interp(raw_t, t[ok][order], slope_deg[ok][order])
    k = gaussian(0.15, GRID_DT_S)
    half = len(k) // 2
    hp = (est - np.convolve(est, k, mode="same"))[half:-half]
    noise = float(np.std(hp))
    e = est - est.mean()
    r = np.convolve(raw_deg, gaussian(0.1, GRID_DT_S), mode="same")  # the raw slope is very noisy
    r = r - r.mean()
    lags = np.arange(0, round(3.0 / GRID_DT_S) + 1)
    cc = [float(np.dot(e[k_:], r[: len(r) - k_])) / max(len(r) - k_, 1) for k_ in lags]
    return noise, float(lags[int(np.argmax(cc))] * GRID_DT_S)


def replay_setting(cfg: Config, vehicle: VehicleDbc, frames: Sequence[can.Message], setting: Setting,
                   truth: dict[str, NDArray[np.generic]] | None,
                   raw: tuple[FloatArray, FloatArray], segment: int = 0) -> Outcome:
    """Replay ``frames`` through the pipeline with ``setting``; its metrics, and the noise and lag of the
    rows in clock segment ``segment`` (that of ``raw``)."""
    pipeline = build_pipeline(dataclasses.replace(cfg, filter=setting.filter), vehicle)
    tagged = list(segmented_estimates(pipeline, iter(frames)))
    rows = [e for _, e in tagged]
    t = np.array([e.t for e in rows])
    y = np.array([e.slope_deg for e in rows])
    words = np.array([e.status.word for e in rows])
    ok = np.isin(words, ["valid", "degraded"])
    metrics = None
    if truth is not None:
        metrics = evaluate({"t": t, "slope_deg": y, "status": words,
                            "sigma_deg": np.array([e.sigma_deg for e in rows])}, truth)
    mine = np.array([k == segment for k, _ in tagged], dtype=bool)
    noise, lag = noise_and_lag(t[mine], y[mine], ok[mine], *raw)
    return Outcome(setting, metrics, noise, lag)


def _row(o: Outcome) -> str:
    m = o.metrics
    base = f"{o.setting.label:<30} {o.noise_deg:8.3f} {o.lag_s:6.2f}"
    if m is None:
        return base
    return (f"{base} {m.delay_s:7.2f}  [{m.err_min_deg:6.2f}, {m.err_max_deg:6.2f}] {m.err_var_deg2:8.4f} "
            f"{m.rmse_deg:7.3f}")


def run_tune(cfg: Config, log_path: Path, truth_path: Path | None = None, channel: str | None = None) -> str:
    """``slope-daemon tune``: the report text (variances, one line per setting, the suggestion)."""
    read = ReadStats()
    frames = list(read_log(log_path, read, channel))
    require_frames(read, log_path, channel)
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    every = decode_frames(cfg, frames, vehicle)
    segment = every.longest_index()
    samples = every.segment(segment)
    span_s = float(every.overlaps_s()[segment])
    where = f" (the longest of {every.segment_count} clock segments)" if every.segment_count > 1 else ""
    if len(samples.t_speed_s) < 50 or len(samples.t_accel_s) < 50 or span_s < MIN_TUNE_S:
        raise LogError(f"{log_path}: too short to tune on: {len(samples.t_speed_s)} speed and "
                       f"{len(samples.t_accel_s)} accelerometer samples over {span_s:.1f} s together{where}, "
                       f"need 50 of each over {MIN_TUNE_S:g} s")
    truth = load_truth(truth_path) if truth_path is not None else None
    (pv, pa), (nv, na) = variances(samples)
    raw = raw_slope(samples)
    grid = settings(cfg.filter)
    outcomes = []
    with Progress("tune", len(grid)) as bar:  # on stderr: a bar on a terminal, else a line a minute
        for s in grid:
            outcomes.append(replay_setting(cfg, vehicle, frames, s, truth, raw, segment))
            bar.advance(frames=len(frames))
    lines = [
        f"tune: {log_path} ({read.frames} frames, {len(samples.t_speed_s)} speed, "
        f"{len(samples.t_accel_s)} accel samples, {span_s:.1f} s{where})",
        f"R1 as the paper computed it (variance of the signals): speed {pv:.4g} m^2/s^2, "
        f"accel {pa:.4g} m^2/s^4 (paper: {R1[0]}, {R1[1]})",
        f"noise-only variance (high-pass residual):             speed {nv:.4g} m^2/s^2, "
        f"accel {na:.4g} m^2/s^4",
        "",
        f"{'setting':<30} {'noise°':>8} {'lag s':>6}" + (
            f" {'delay s':>7}  {'error range deg':>16} {'var deg²':>8} {'RMSE°':>7}" if truth else ""),
    ]
    lines += [_row(o) for o in outcomes]
    lines.append("")
    papers = [o for o in outcomes if o.setting.filter.profile != "default"]
    for scope, pool in (("suggested", outcomes), ("best of the paper's", papers)):
        best, rule = _best(pool, truth is not None)
        lines.append(f"{scope} ({rule}): {best.setting.label if best else 'none'}")
        if best is not None:
            lines.append("  [filter] " + _filter_keys(best.setting.filter))
    return "\n".join(lines)


def _best(outcomes: Sequence[Outcome], with_truth: bool) -> tuple[Outcome | None, str]:
    if with_truth:
        scored = [o for o in outcomes if o.metrics is not None and not math.isnan(o.metrics.rmse_deg)]
        return (min(scored, key=lambda o: o.metrics.rmse_deg if o.metrics else math.inf) if scored else None,
                "lowest RMSE against the truth")
    quick = [o for o in outcomes if not math.isnan(o.noise_deg) and o.lag_s <= MAX_LAG_S]
    return (min(quick, key=lambda o: o.noise_deg) if quick else None,
            f"quietest with a lag of at most {MAX_LAG_S:g} s")


def _filter_keys(f: FilterConfig) -> str:
    if f.profile == "paper-fixed":
        return (f'profile = "paper-fixed", fixed_r_scale = {f.fixed_r_scale:g}, '
                f"fixed_q_scale = {f.fixed_q_scale:g}")
    if f.profile == "paper":
        return f'profile = "paper", window = {f.window}, gain = {f.gain:g}'
    return f'profile = "{f.profile}"'
