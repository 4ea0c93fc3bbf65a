"""``slope-daemon replay --smooth``: the offline fixed-interval Rauch-Tung-Striebel smoother (no delay).

For engineers who analyse logs rather than drive with them: every estimate uses the whole log, the past and
the future, so a grade change is seen where it happens, not a filter delay later.

Model (3 states, our own; the physics of the ``default`` profile): ``x = [v, a, s]`` -- speed (m/s), vehicle
acceleration dv/dt (m/s^2), ``s = sin(slope)``. Between two samples ``dt`` apart::

    F = [[1, dt, 0], [0, 1, 0], [0, 0, 1]]                      (constant acceleration, constant slope)
    Q = q_jerk [[dt^3/3, dt^2/2, 0], [dt^2/2, dt, 0], [0, 0, 0]] + diag(0, 0, q_slope |v| dt + q_floor dt)

(white jerk; the slope random-walks per metre travelled, so it stands still with the car). Measurements,
each sample on its own time stamp:

* speed: ``z = speed_scale * v_CAN = v`` (``H = [1, 0, 0]``); a reading of 0 means "below the wheel-speed
  sensors' threshold": ``v`` uniform in ``[0, 2 km/h]`` (mean and variance of that), and after 0.3 s of 0
  with a quiet accelerometer a standstill: ``v = 0`` and ``a = 0``;
* accelerometer: ``z = sign * a_CAN - offset - g * theta_pitch = a + g s`` (``H = [0, 1, g]``) with the
  calibration's sign and offset and the body pitch of the calibrated suspension mode driven by the
  zero-phase smoothed dv/dt of the speed; its noise variance is the local variance of the accelerometer's
  high-pass residual (vibration grows with speed); samples beyond 4 sigma of the prediction (bumps) are not
  used.

Forward Kalman filter storing the predicted and filtered ``x``, ``P`` and ``F`` of every step, then the
backward RTS pass: ``C_k = P_k|k F_k+1^T P_k+1|k^-1``, ``x_k|N = x_k|k + C_k (x_k+1|N - x_k+1|k)``,
``P_k|N = P_k|k + C_k (P_k+1|N - P_k+1|k) C_k^T``. A hole longer than 1 s splits the log into intervals
smoothed separately. Output rows are those of ``replay`` (same times, status and inputs), with the smoothed
slope and its sigma.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import can
import numpy as np
from numpy.typing import NDArray

from .calibrate import Samples, decode_frames, gaussian, moving_mean, pitch_mode
from .config import CalibrationConfig, Config
from .dbc import load_vehicle
from .logs import ReadStats, read_log, require_frames
from .pipeline import build_pipeline
from .records import CSV_COLUMNS, Estimate, Status, csv_row
from .replay import estimates
from .units import G_MPS2

FloatArray = NDArray[np.float64]

Q_JERK = 4.0  # white jerk spectral density, m^2/s^5
Q_SLOPE_PER_M = 1e-6  # slope (sine) random walk per metre travelled, 1/m
Q_FLOOR = 1e-9  # ... and per second, 1/s
R_SPEED = 0.012**2  # speed noise variance, m^2/s^2
DROPOUT_MPS = 2.0 / 3.6  # wheel-speed sensors read 0 below this
STANDSTILL_S = 0.3  # speed 0 this long with a quiet accelerometer: standstill
QUIET_STD_MPS2 = 0.05
R_ZUPT = 0.01**2  # standstill pseudo-measurements v = 0, a = 0
R_ACCEL_FLOOR = 0.01**2  # accelerometer noise variance floor, m^2/s^4
GATE = 16.0  # chi-square gate, 1 dof
GAP_S = 1.0  # a hole longer than this splits the log into separate intervals
SIGMA_FLOOR_RAD = math.radians(0.1)  # model error (pitch, dropout) not in P, added in quadrature


@dataclass(frozen=True)
class Smoothed:
    """The smoothed state at every sample time (both inputs merged, time order)."""

    t_s: FloatArray
    x: FloatArray  # (n, 3): v, a, s
    var_s: FloatArray  # smoothed variance of s
    used: int  # accelerometer samples used (not gated out)
    rejected: int


def _accel_measurements(samples: Samples, cal: CalibrationConfig) -> tuple[FloatArray, FloatArray]:
    """(z, R) per accelerometer sample: calibrated ``a + g s`` and its local noise variance."""
    t_a = samples.t_accel_s
    a = cal.accel_sign * samples.accel_mps2 - cal.accel_offset_mps2
    if len(t_a) < 2 or len(samples.t_speed_s) < 2:
        return a, np.full(len(a), 0.05**2)
    dt = 0.01
    grid = np.arange(t_a[0], t_a[-1] + dt, dt)
    v = np.interp(grid, samples.t_speed_s, samples.speed_mps * cal.speed_scale)
    u = np.convolve(v, gaussian(0.06, dt, derivative=True), mode="same")  # zero-phase dv/dt
    if cal.pitch_gain_rad_per_mps2 != 0.0:
        p = pitch_mode(u, cal.pitch_freq_hz, cal.pitch_damping, dt) if cal.pitch_freq_hz > 0.0 else u
        theta = cal.pitch_gain_rad_per_mps2 * np.interp(t_a, grid, p)
        a = a - G_MPS2 * theta
    ag = np.interp(grid, t_a, a)
    hp = ag - np.convolve(ag, gaussian(0.1, dt), mode="same")
    var, _ = moving_mean(hp * hp, np.ones(len(grid), dtype=bool), 100)
    return a, np.maximum(np.interp(t_a, grid, var) * 2.0, R_ACCEL_FLOOR)


def smooth_samples(samples: Samples, cal: CalibrationConfig) -> Smoothed:
    """Forward filter + RTS backward pass over the decoded samples (module docstring)."""
    z_a, r_a = _accel_measurements(samples, cal)
    kinds = np.concatenate((np.zeros(len(samples.t_speed_s), dtype=np.int8),
                            np.ones(len(samples.t_accel_s), dtype=np.int8)))
    ts = np.concatenate((samples.t_speed_s, samples.t_accel_s))
    zs = np.concatenate((samples.speed_mps * cal.speed_scale, z_a))
    rs = np.concatenate((np.full(len(samples.t_speed_s), R_SPEED), r_a))
    order = np.argsort(ts, kind="stable")
    ts, kinds, zs, rs = ts[order], kinds[order], zs[order], rs[order]
    a_raw = np.concatenate((np.zeros(len(samples.t_speed_s)), z_a))[order]
    is_a = kinds == 1
    quiet = np.zeros(len(ts), dtype=bool)
    if is_a.any():  # accelerometer std over the last ~0.5 s (50 samples), held to every row
        za = a_raw[is_a]
        m1, _ = moving_mean(za, np.ones(len(za), dtype=bool), 50)
        m2, _ = moving_mean(za * za, np.ones(len(za), dtype=bool), 50)
        q = np.sqrt(np.maximum(m2 - m1 * m1, 0.0)) < QUIET_STD_MPS2
        idx = np.clip(np.cumsum(is_a) - 1, 0, len(za) - 1)
        quiet = q[idx]
    n = len(ts)
    x_out = np.zeros((n, 3))
    var_out = np.full(n, 0.04)
    used = rejected = 0
    start = 0
    for end in [*(np.flatnonzero(np.diff(ts) > GAP_S) + 1).tolist(), n]:
        if end > start:
            xs, ps, u_, r_ = _interval(ts[start:end], kinds[start:end], zs[start:end], rs[start:end],
                                       quiet[start:end])
            x_out[start:end] = xs
            var_out[start:end] = ps
            used += u_
            rejected += r_
        start = end
    return Smoothed(ts, x_out, var_out, used, rejected)


def _interval(ts: FloatArray, kinds: NDArray[np.int8], zs: FloatArray, rs: FloatArray,
              quiet: NDArray[np.bool_]) -> tuple[FloatArray, FloatArray, int, int]:
    n = len(ts)
    xp = np.zeros((n, 3))  # predicted x_k|k-1
    Pp = np.zeros((n, 3, 3))
    xf = np.zeros((n, 3))  # filtered x_k|k
    Pf = np.zeros((n, 3, 3))
    Fs = np.zeros((n, 3, 3))
    h_v = np.array([1.0, 0.0, 0.0])
    h_a = np.array([0.0, 1.0, G_MPS2])
    first_a = next((k for k in range(n) if kinds[k] == 1), None)
    x = np.array([0.0, 0.0, (zs[first_a] / G_MPS2) if first_a is not None else 0.0])
    first_v = next((k for k in range(n) if kinds[k] == 0), None)
    x[0] = zs[first_v] if first_v is not None else 0.0
    P = np.diag([1.0, 1.0, 0.2**2])
    t_prev = ts[0]
    t_zero = math.nan
    used = rejected = 0
    for k in range(n):
        dt = max(float(ts[k] - t_prev), 0.0)
        t_prev = float(ts[k])
        F = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        q_s = (Q_SLOPE_PER_M * abs(x[0]) + Q_FLOOR) * dt
        Q = Q_JERK * np.array([[dt**3 / 3, dt**2 / 2, 0.0], [dt**2 / 2, dt, 0.0], [0.0, 0.0, 0.0]])
        Q[2, 2] = q_s
        x = F @ x  # x = F x
        P = F @ P @ F.T + Q  # P = F P F^T + Q
        Fs[k], xp[k], Pp[k] = F, x, P
        rows: list[tuple[FloatArray, float, float, float]] = []  # (h, z, r, gate)
        if kinds[k] == 0:
            if zs[k] < 0.05:  # below the wheel-speed threshold
                t_zero = t_zero if t_zero == t_zero else float(ts[k])
                if ts[k] - t_zero >= STANDSTILL_S and quiet[k]:
                    rows += [(h_v, 0.0, R_ZUPT, math.inf), (np.array([0.0, 1.0, 0.0]), 0.0, R_ZUPT, math.inf)]
                else:
                    rows.append((h_v, 0.5 * DROPOUT_MPS, DROPOUT_MPS**2 / 12.0, math.inf))
            else:
                t_zero = math.nan
                rows.append((h_v, float(zs[k]), float(rs[k]), math.inf))
        else:
            rows.append((h_a, float(zs[k]), float(rs[k]), GATE))
        for h, z, r, gate in rows:
            PHt = P @ h  # P H^T
            S = float(h @ PHt) + r  # S = H P H^T + R
            y = z - float(h @ x)  # y = z - H x
            if y * y > gate * S:
                rejected += 1
                continue
            K = PHt / S  # K = P H^T S^-1
            x = x + K * y  # x = x + K y
            P = P - np.outer(K, PHt)  # P = (I - K H) P
            used += kinds[k] == 1
        xf[k], Pf[k] = x, P
    xs = xf.copy()
    Ps = Pf.copy()
    for k in range(n - 2, -1, -1):
        C = Pf[k] @ Fs[k + 1].T @ np.linalg.inv(Pp[k + 1])  # C = P_k|k F^T P_k+1|k^-1
        xs[k] = xf[k] + C @ (xs[k + 1] - xp[k + 1])  # x_k|N = x_k|k + C (x_k+1|N - x_k+1|k)
        Ps[k] = Pf[k] + C @ (Ps[k + 1] - Pp[k + 1]) @ C.T  # P_k|N = P_k|k + C (P_k+1|N - P_k+1|k) C^T
    return xs, Ps[:, 2, 2], used, rejected


def smoothed_estimates(cfg: Config, frames: list[can.Message]) -> list[Estimate]:
    """The replay rows of ``frames`` with the smoothed slope and sigma in place of the causal ones."""
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    sm = smooth_samples(decode_frames(cfg, frames, vehicle), cfg.calibration)
    rows = list(estimates(build_pipeline(cfg, vehicle), iter(frames)))
    if not rows or len(sm.t_s) == 0:
        return rows
    t = np.array([e.t for e in rows])
    s = np.clip(np.interp(t, sm.t_s, sm.x[:, 2]), -0.7, 0.7)
    var = np.interp(t, sm.t_s, sm.var_s)
    inside = (t >= sm.t_s[0]) & (t <= sm.t_s[-1])
    out = []
    var_offset = (cfg.calibration.accel_offset_sigma_mps2 / G_MPS2) ** 2  # the calibration's own doubt
    for e, sk, vk, ok in zip(rows, s.tolist(), var.tolist(), inside.tolist(), strict=True):
        sigma = min(math.sqrt(max(vk, 0.0) / (1.0 - sk * sk) + SIGMA_FLOOR_RAD**2 + var_offset), 1.0)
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
    out.write(",".join(CSV_COLUMNS) + "\n")
    for e in rows:
        out.write(csv_row(e) + "\n")
    return f"replay --smooth: {read.summary()}; {len(rows)} smoothed estimates (RTS, no delay)"
