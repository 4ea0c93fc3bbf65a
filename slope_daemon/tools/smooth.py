"""``slope-daemon replay --smooth``: the offline fixed-interval Rauch-Tung-Striebel smoother (no delay).

For engineers who analyse logs rather than drive with them: every estimate uses the whole log, the past and
the future, so a grade change is seen where it happens, not a filter delay later.

Model: the ``default`` profile's, the same object (:class:`.model.DefaultModel`: the 4 states
``x = [v, a, s, c]``, ``F``, ``Q``, the measurement rows and the constants) run by the same
:class:`~slope_daemon.estimation.kalman.KalmanFilter`. Where the smoother differs from the causal filter it
says so below. Measurements, each sample on its own time stamp:

* speed: ``z = speed_scale * v_CAN`` with the model's row ``h_v`` (the configured speed delay); a reading of 0
  means "below the wheel-speed sensors' threshold": it only bounds ``v`` to ``[0, dropout]``, as in the causal
  filter (its mean ``dropout / 2`` as a measurement, before, said the speed had dropped to it at once);
* accelerometer: ``z = sign * a_CAN - offset - g K (H f - f) = (1 + g K) (a + g s)`` (``h_a``, the body's
  static pitch under the load transfer of the specific force ``f = a + g s``: see
  :meth:`.model.DefaultModel.h_a`) with the calibration's sign and offset; with a pitch mode ``H`` (the
  estimator's discretisation, :func:`slope_daemon.calibration.signal.pitch_mode`) its dynamic rest is taken
  off, driven by the zero-phase smoothed dv/dt of the speed (the road's share of ``f`` changes too slowly
  to leave a rest in a 1-2 Hz mode).
  Its noise variance is the smoother's own (the causal filter measures it on line, the smoother can look
  ahead): the local variance of the accelerometer's high-pass residual (vibration grows with speed); samples
  beyond the model's gate (4 sigma) of the prediction (bumps) are not used;
* standstill: the causal filter's rule (:class:`~slope_daemon.estimation.standstill.Standstill`): the speed
  has read 0 for ``standstill_s``, the accelerometer is quiet *and* the estimated acceleration is small;
  then ``v = 0``, ``a = 0`` and the slope rate 0 at each accelerometer sample. A quiet accelerometer alone
  (before) put ``a = 0`` on a car that still braked smoothly below the wheel-speed threshold, and the
  braking went into the slope (simulated tsdc-trip max error 0.76 deg, garage-ramp 0.57; now 0.22-0.26).
  The slope rate's pseudo-measurement is firmer than the causal filter's (``DefaultModel.r_zupt_c_smoother``):
  the rate state is a time derivative the model holds constant through a stop, and the two-sided pass would
  otherwise extrapolate the rate of the drive before (or after) the stop into a ramp over it.

Three parameters differ, on purpose, and the model says so (:meth:`DefaultModel.for_smoother`). The sigma
floor is 0.1 deg, not 0.05: the two-sided ``P`` is much smaller than the causal one, so the model errors it
leaves out weigh more (with 0.05 deg, 78 % of ``garage-ramp``'s errors were within 2 sigma, 87 % with 0.1;
that was before the standstill rule above, and since then both give 97-100 % on the simulator). The
slope's random walk (per second while moving, :mod:`slope_daemon.estimation.model`) is 3.3x smaller than the
causal filter's: with the causal value it follows the body's pitch over long bumps (simulated urban-bumps);
10x smaller (before, chosen on the simulator) it lost to the causal filter on the real drives (README
"Calibration", the smoother).
The smoother keeps the slope-rate state (the model's ``q_curv``), which the causal filter has off by
default. The standstill's slope-rate pseudo-measurement is firm (1e-4 1/s per sample) where the causal
filter's is soft (3e-3: see ``DefaultModel.r_zupt_c``).

The forward pass is that Kalman filter, storing the predicted and filtered ``x``, ``P`` and ``F`` of every
step, then the backward RTS pass: ``C_k = P_k|k F_k+1^T P_k+1|k^-1``, ``x_k|N = x_k|k + C_k (x_k+1|N -
x_k+1|k)``, ``P_k|N = P_k|k + C_k (P_k+1|N - P_k+1|k) C_k^T``. The log is cut into the segments of its clock
(:mod:`slope_daemon.pipeline.segments`: a step back, or forward or a silence beyond the model's ``gap_s``),
each smoothed on its own, on grids as long as the segment; a hole longer than ``gap_s`` inside one splits it
into intervals smoothed separately too. A segment too short to smooth keeps the causal rows; a log with no
segment to smooth (all timestamps equal, a single frame) is refused (LogError). Output rows are those of
``replay`` (same times, status and inputs), with the smoothed slope and its sigma.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import can
import numpy as np
from numpy.typing import NDArray

from slope_daemon.calibration.inputs import Samples, decode_frames
from slope_daemon.calibration.signal import gaussian, moving_mean, pitch_mode
from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.logs import ReadStats, read_log, require_frames
from slope_daemon.config import CalibrationConfig, Config
from slope_daemon.errors import LogError
from slope_daemon.estimation.base import SIGMA_LIMIT_RAD, SLOPE_LIMIT_SIN
from slope_daemon.estimation.kalman import KalmanFilter
from slope_daemon.estimation.model import DIM_X, A, C, DefaultModel, S, V
from slope_daemon.estimation.standstill import Standstill
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.records import Estimate, Status
from slope_daemon.tools.replay import segmented_estimates, write_csv
from slope_daemon.units import G_MPS2

FloatArray = NDArray[np.float64]

GRID_DT_S = 0.01  # the grid of the accelerometer's noise and pitch signals, s
DVDT_SIGMA_S = 0.06  # Gaussian width of the zero-phase dv/dt that drives the pitch mode's dynamic rest, s
HP_SIGMA_S = 0.1  # the accelerometer's high-pass residual: minus its Gaussian average of this width, s
NOISE_WINDOW_S = 1.0  # its local variance over this window, s ...
NOISE_SCALE = 2.0  # ... times this (the residual's low-frequency share of the vibration)
R_ACCEL_SHORT = 0.05**2  # the accelerometer noise variance when the log is too short to measure it, m^2/s^4
VAR_UNKNOWN = 0.04  # the slope-sine variance of rows no interval covers


@dataclass(frozen=True)
class Smoothed:
    """The smoothed state at every sample time (both inputs merged, time order)."""

    t_s: FloatArray
    x: FloatArray  # (n, 4): v, a, s, c (the model's state)
    var_s: FloatArray  # smoothed variance of s
    used: int  # accelerometer samples used (not gated out)
    rejected: int
    seg: NDArray[np.int64]  # the clock segment of each row (ascending; time order within each)


def _accel_measurements(samples: Samples, cal: CalibrationConfig,
                        model: DefaultModel) -> tuple[FloatArray, FloatArray]:
    """(z, R) per accelerometer sample: calibrated ``a + g s`` and its local noise variance."""
    t_a = samples.t_accel_s
    a = cal.accel_sign * samples.accel_mps2 - cal.accel_offset_mps2
    if len(t_a) < 2 or len(samples.t_speed_s) < 2 or t_a[-1] - t_a[0] < NOISE_WINDOW_S:
        return a, np.full(len(a), R_ACCEL_SHORT)
    dt = GRID_DT_S
    grid = np.arange(t_a[0], t_a[-1] + dt, dt)
    k = cal.pitch_gain_rad_per_mps2
    if k != 0.0 and cal.pitch_freq_hz > 0.0:  # the mode's dynamic rest K (H f - f); static: in h_a
        v = np.interp(grid, samples.t_speed_s, samples.speed_mps * cal.speed_scale)
        u = np.convolve(v, gaussian(DVDT_SIGMA_S, dt, derivative=True), mode="same")  # zero-phase dv/dt
        rest = pitch_mode(u, cal.pitch_freq_hz, cal.pitch_damping, dt) - u  # (the road's g sin: too slow
        a = a - G_MPS2 * k * np.interp(t_a, grid, rest)  # to leave a rest in a 1-2 Hz mode)
    ag = np.interp(grid, t_a, a)
    hp = ag - np.convolve(ag, gaussian(HP_SIGMA_S, dt), mode="same")
    var, _ = moving_mean(hp * hp, np.ones(len(grid), dtype=bool), round(NOISE_WINDOW_S / dt))
    return a, np.maximum(np.interp(t_a, grid, var) * NOISE_SCALE, model.r_accel_floor)


def smooth_samples(samples: Samples, cal: CalibrationConfig, speed_delay_s: float = 0.0,
                   model: DefaultModel | None = None) -> Smoothed:
    """Forward filter + RTS backward pass over the decoded samples (module docstring), each clock segment
    on its own; a segment without 2 samples of each input over a positive time is left out."""
    model = DefaultModel().for_smoother() if model is None else model
    parts = []
    for k in range(samples.segment_count):
        seg = samples.segment(k)
        t_v, t_a = seg.t_speed_s, seg.t_accel_s
        if len(t_v) >= 2 and len(t_a) >= 2 and max(t_v[-1], t_a[-1]) > min(t_v[0], t_a[0]):
            parts.append((k, _smooth_segment(seg, cal, speed_delay_s, model)))
    if not parts:
        return Smoothed(np.zeros(0), np.zeros((0, DIM_X)), np.zeros(0), 0, 0, np.zeros(0, dtype=np.int64))
    return Smoothed(np.concatenate([p.t_s for _, p in parts]), np.concatenate([p.x for _, p in parts]),
                    np.concatenate([p.var_s for _, p in parts]), sum(p.used for _, p in parts),
                    sum(p.rejected for _, p in parts),
                    np.concatenate([np.full(len(p.t_s), k, dtype=np.int64) for k, p in parts]))


def _smooth_segment(samples: Samples, cal: CalibrationConfig, speed_delay_s: float,
                    model: DefaultModel) -> Smoothed:
    z_a, r_a = _accel_measurements(samples, cal, model)
    kinds = np.concatenate((np.zeros(len(samples.t_speed_s), dtype=np.int8),
                            np.ones(len(samples.t_accel_s), dtype=np.int8)))
    ts = np.concatenate((samples.t_speed_s, samples.t_accel_s))
    zs = np.concatenate((samples.speed_mps * cal.speed_scale, z_a))
    rs = np.concatenate((np.full(len(samples.t_speed_s), model.r_speed), r_a))
    order = np.argsort(ts, kind="stable")
    ts, kinds, zs, rs = ts[order], kinds[order], zs[order], rs[order]
    t_a = samples.t_accel_s  # the accelerometer's mean period (frames stamped in pairs have a median of 0)
    period_s = float(t_a[-1] - t_a[0]) / (len(t_a) - 1) if len(t_a) > 1 and t_a[-1] > t_a[0] else GRID_DT_S
    n = len(ts)
    x_out = np.zeros((n, DIM_X))
    var_out = np.full(n, VAR_UNKNOWN)
    used = rejected = 0
    start = 0
    h_v = model.h_v(speed_delay_s)
    h_a = model.h_a(cal.pitch_gain_rad_per_mps2)
    for end in [*(np.flatnonzero(np.diff(ts) > model.gap_s) + 1).tolist(), n]:
        if end > start:
            xs, ps, u_, r_ = _interval(model, h_v, h_a, ts[start:end], kinds[start:end], zs[start:end],
                                       rs[start:end], period_s)
            x_out[start:end] = xs
            var_out[start:end] = ps
            used += u_
            rejected += r_
        start = end
    return Smoothed(ts, x_out, var_out, used, rejected, np.zeros(n, dtype=np.int64))


def _interval(model: DefaultModel, h_v: FloatArray, h_a: FloatArray, ts: FloatArray, kinds: NDArray[np.int8],
              zs: FloatArray, rs: FloatArray, period_s: float) -> tuple[FloatArray, FloatArray, int, int]:
    n = len(ts)
    xp = np.zeros((n, DIM_X))  # predicted x_k|k-1
    Pp = np.zeros((n, DIM_X, DIM_X))
    xf = np.zeros((n, DIM_X))  # filtered x_k|k
    Pf = np.zeros((n, DIM_X, DIM_X))
    Fs = np.zeros((n, DIM_X, DIM_X))
    h_still_v = np.eye(DIM_X)[V]  # a reading of 0 bounds v itself; standstill: v = 0 ...
    h_still_a = np.eye(DIM_X)[A]  # ... a = 0 ...
    h_still_c = np.eye(DIM_X)[C]  # ... and c = 0
    still = Standstill(model.quiet_window_s, model.quiet_std_mps2**2, model.standstill_s, period_s)
    first_a = next((k for k in range(n) if kinds[k] == 1), None)
    first_v = next((k for k in range(n) if kinds[k] == 0), None)
    kf = KalmanFilter(DIM_X, 1)  # the filter the causal estimator runs, here storing every step for RTS
    kf.x[S] = (zs[first_a] / h_a.item(S)) if first_a is not None else 0.0
    kf.x[V] = zs[first_v] if first_v is not None else 0.0
    kf.P = model.p0()
    dropout = model.dropout_mps
    if first_v is not None and zs[first_v] < model.v_zero_mps:  # reads 0: uniform in [0, dropout]
        kf.x[V] = 0.5 * dropout
        kf.P[V, V] = dropout**2 / 12.0
    kf.Q[:] = 0.0  # the model writes its two blocks, the rest stays 0 (F: identity but its dt entries)
    t_prev = ts[0]
    used = rejected = 0
    for k in range(n):
        dt = max(float(ts[k] - t_prev), 0.0)
        t_prev = float(ts[k])
        model.fill(kf.Fm, kf.Qm, dt, kf.xm[V])  # the model's F and Q for dt at the speed v
        kf.predict()  # x = F x, P = F P F^T + Q
        Fs[k], xp[k], Pp[k] = kf.F, kf.x, kf.P
        rows: list[tuple[FloatArray, float, float]] = []  # (h, z, r) of this step's speed or pseudo-rows
        if kinds[k] == 0:
            if zs[k] < model.v_zero_mps:  # below the wheel-speed threshold: v is somewhere in [0, dropout]
                still.reads_zero(float(ts[k]))
                if kf.xm[V] > dropout:
                    rows.append((h_still_v, dropout, model.r_speed))
                elif kf.xm[V] < 0.0:
                    rows.append((h_still_v, 0.0, model.r_speed))
            else:
                still.moving()
                rows.append((h_v, float(zs[k]), float(rs[k])))
        else:
            if still.push(float(ts[k]), float(zs[k]), kf.xm[A]):  # the causal filter's standstill rule
                rows += [(h_still_v, 0.0, model.r_zupt_v), (h_still_a, 0.0, model.r_zupt_a),
                         (h_still_c, 0.0, model.r_zupt_c)]
        for h, z, r in rows:
            kf.update_row(h, z, r)  # y = z - H x, S = H P H^T + R, K = P H^T / S, x += K y, P -= K S K^T
        if kinds[k] == 1:  # the accelerometer sample itself, gated
            if kf.update_row(h_a, float(zs[k]), float(rs[k]), 0, model.gate):
                used += 1
            else:
                rejected += 1
        xf[k], Pf[k] = kf.x, kf.P
    xs = xf.copy()
    Ps = Pf.copy()
    for k in range(n - 2, -1, -1):
        # C = P_k|k F^T P_k+1|k^-1, as the solve C^T = P_k+1|k^-1 F P_k|k (both covariances symmetric)
        Ck = np.linalg.solve(Pp[k + 1], Fs[k + 1] @ Pf[k]).T
        xs[k] = xf[k] + Ck @ (xs[k + 1] - xp[k + 1])  # x_k|N = x_k|k + C (x_k+1|N - x_k+1|k)
        Ps[k] = Pf[k] + Ck @ (Ps[k + 1] - Pp[k + 1]) @ Ck.T  # P_k|N = P_k|k + C (P_k+1|N - P_k+1|k) C^T
    return xs, Ps[:, S, S], used, rejected


def smoothed_estimates(cfg: Config, frames: list[can.Message]) -> list[Estimate]:
    """The replay rows of ``frames`` with the smoothed slope and sigma in place of the causal ones; each row
    takes its clock segment's smoothing (:func:`.replay.segmented_estimates`); the rows of a segment left
    unsmoothed (too short: :func:`smooth_samples`) stay the causal filter's. :class:`LogError` when no
    segment can be smoothed."""
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    samples = decode_frames(cfg, frames, vehicle)
    sm = smooth_samples(samples, cfg.calibration, cfg.filter.speed_delay_s)
    tagged = list(segmented_estimates(build_pipeline(cfg, vehicle), iter(frames)))
    rows = [e for _, e in tagged]
    if not rows:
        return rows
    if len(sm.t_s) == 0:
        raise LogError("nothing to smooth: no stretch of the log with a continuous clock has 2 speed and 2 "
                       "accelerometer samples over a positive time")
    segs = np.array([k for k, _ in tagged], dtype=np.int64)  # ascending, like sm.seg
    t = np.array([e.t for e in rows])
    s = np.full(len(rows), math.nan)
    var = np.full(len(rows), math.nan)
    inside = np.zeros(len(rows), dtype=bool)
    n_seg = samples.segment_count + 1
    rb, sb = np.searchsorted(segs, np.arange(n_seg)), np.searchsorted(sm.seg, np.arange(n_seg))
    for k in np.unique(sm.seg).tolist():
        r, m = slice(rb[k], rb[k + 1]), slice(sb[k], sb[k + 1])
        ts = sm.t_s[m]
        s[r] = np.clip(np.interp(t[r], ts, sm.x[m, S]), -SLOPE_LIMIT_SIN, SLOPE_LIMIT_SIN)
        var[r] = np.interp(t[r], ts, sm.var_s[m])
        inside[r] = (t[r] >= ts[0]) & (t[r] <= ts[-1])
    out = []
    var_offset = (cfg.calibration.accel_offset_sigma_mps2 / G_MPS2) ** 2  # the calibration's own doubt
    floor2 = DefaultModel().for_smoother().sigma_floor_rad ** 2  # model error not in P
    for e, sk, vk, ok in zip(rows, s.tolist(), var.tolist(), inside.tolist(), strict=True):
        if sk != sk:  # a segment not smoothed: the causal row
            out.append(e)
            continue
        sigma = min(math.sqrt(max(vk, 0.0) / (1.0 - sk * sk) + floor2 + var_offset), SIGMA_LIMIT_RAD)
        status, reason = e.status, e.reason
        if status is Status.INIT and ok and e.reason == "converging":
            status, reason = Status.VALID, ""  # the smoother has no convergence: the future is known
        out.append(Estimate(e.t, math.asin(sk), sigma, status, e.speed_mps, e.accel_mps2, reason))
    return out


def run_smooth(cfg: Config, log_path: Path, out: TextIO, channel: str | None = None) -> str:
    """``slope-daemon replay LOG --smooth --out EST.csv``: write the smoothed CSV; a one-line summary."""
    read = ReadStats()
    frames = list(read_log(log_path, read, channel))
    require_frames(read, log_path, channel)
    rows = smoothed_estimates(cfg, frames)
    write_csv(out, rows)
    return f"replay --smooth: {read.summary()}; {len(rows)} smoothed estimates (RTS, no delay)"
