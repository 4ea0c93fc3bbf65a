"""The ``paper`` / ``paper-fixed`` profiles: the paper's filter (:class:`PaperEstimator`).

Data flow per accelerometer sample: :class:`.prefilter.LowPass` (eq. 5) on both inputs -> the 3-state
:class:`.kalman.KalmanFilter` (eq. 4) with ``R`` from :class:`.adaptive.PaperAdaptiveR` (eq. 8-9, ``paper``)
or fixed (``paper-fixed``) -> :class:`.records.Estimate`.


``paper`` / ``paper-fixed`` (Guan et al. 2024): one filter step per accelerometer sample with the latest speed
sample (sample-and-hold, as the paper's fixed-step 10 ms Simulink model sees it), a fixed period ``T``
(``cfg.period_s``), both inputs through the eq. 5 low-pass, the 3-state model of :mod:`.kalman`, ``Q = I`` and
``R = R(k)`` of eq. 8-9 (``paper``, computed on the raw bus samples, as eq. 8 says) or ``R3 = 1e4*R1``
(``paper-fixed``). The paper gives no value for the low-pass coefficient; ``cfg.alpha`` defaults to 0.2, a
time constant of 4 samples (40 ms, corner ~4 Hz at 100 Hz): it takes the vibration off the accelerometer
without adding delay comparable to the filter's own (measured on the simulator: 0.05-1.0 change the paper's
RMSE by less than 15 %). No calibration is applied: it is the paper's algorithm.
The paper's state starts at ``[v0, a0, 0]`` with ``P = I``; it reports INIT until the variance window is full.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from slope_daemon.estimation.adaptive import PaperAdaptiveR
from slope_daemon.estimation.base import (
    ACCEL_LIMIT_MPS2,
    SIGMA_LIMIT_RAD,
    SLOPE_LIMIT_RAD,
    SPEED_LIMIT_MPS,
    Estimator,
    finite_or,
)
from slope_daemon.estimation.kalman import KalmanFilter, paper_F, paper_H
from slope_daemon.estimation.prefilter import LowPass
from slope_daemon.records import Estimate, Status
from slope_daemon.units import G_MPS2

if TYPE_CHECKING:
    from slope_daemon.config import FilterConfig
    from slope_daemon.records import Kind

R1 = (0.3129, 0.0831)  # the paper's measured variances of speed (m^2/s^2) and acceleration (m^2/s^4), eq. 7
R3_GAIN = 1e4  # R3 = 1e4 * R1, the paper's best fixed choice
V, A_SENX, SLOPE = 0, 1, 2  # the paper's state indices: speed, accelerometer reading, slope (rad)
DIVERGED_SLOPE_RAD = 10.0  # a state slope beyond this (or a NaN P_ii) is divergence: reset


class PaperEstimator(Estimator):
    """The paper's filter; ``adaptive=False`` is ``paper-fixed`` (Q2 = I, R3 = 1e4*R1)."""

    def __init__(self, cfg: FilterConfig, adaptive: bool = True) -> None:
        self.profile = "paper" if adaptive else "paper-fixed"
        self.adaptive = adaptive
        self.T_s = cfg.period_s  # the paper's fixed step T (eq. 4), s
        self.window = cfg.window  # the paper's N (eq. 8), samples: its definition counts samples
        self.q_scale = float(cfg.fixed_q_scale)  # paper-fixed Q = q_scale * I
        self.r_scale = float(cfg.fixed_r_scale)  # paper-fixed R = r_scale * R1
        self.kf = KalmanFilter(3, 2)
        self.kf.F[:] = paper_F(self.T_s, G_MPS2)  # A of eq. 4
        self.kf.H[:] = paper_H()  # H of eq. 4
        self.lp_v = LowPass(cfg.alpha)  # eq. 5 on the speed
        self.lp_a = LowPass(cfg.alpha)  # eq. 5 on the acceleration
        self.rule = PaperAdaptiveR(cfg.window, cfg.gain)  # eq. 8-9
        self._z = np.zeros(2)
        self.reset()

    def reset(self) -> None:
        kf = self.kf
        kf.x[:] = 0.0
        kf.P[:] = np.eye(3)  # P0 = I
        q, r = (1.0, R3_GAIN) if self.adaptive else (self.q_scale, self.r_scale)
        kf.Q[:] = np.eye(3) * q  # Q = Q2 = I (paper-fixed: fixed_q_scale * I)
        kf.R[:] = (R1[0] * r, R1[1] * r)  # R3 (paper-fixed: r_scale*R1; adaptive: R(k))
        self.lp_v.reset()
        self.lp_a.reset()
        self.rule.reset()
        self.k = 0  # steps taken
        self.v_raw = math.nan
        self.a_raw = math.nan

    def on_speed(self, t_s: float, speed_mps: float) -> None:
        if math.isfinite(speed_mps) and abs(speed_mps) <= SPEED_LIMIT_MPS:
            self.v_raw = speed_mps

    def on_missing(self, t_s: float, kind: Kind) -> None:
        pass  # the paper holds the last value

    def on_accel(self, t_s: float, accel_mps2: float) -> bool:
        if not (math.isfinite(accel_mps2) and abs(accel_mps2) <= ACCEL_LIMIT_MPS2):
            return False
        if self.v_raw != self.v_raw:  # no speed yet
            return False
        self.a_raw = accel_mps2
        kf = self.kf
        z = self._z
        z[0] = self.lp_v.step(self.v_raw)  # eq. 5
        z[1] = self.lp_a.step(accel_mps2)  # eq. 5
        if self.adaptive:
            r_v, r_a = self.rule.push(self.v_raw, accel_mps2)  # R(k) = diag(D(v), D(a)) * p, eq. 8-9
            kf.R[0] = r_v
            kf.R[1] = r_a
        if self.k == 0:
            kf.x[V] = z[0]  # x0 = [v0, a0, 0]
            kf.x[A_SENX] = z[1]
        else:
            kf.predict()  # x = A x, P = A P A^T + Q
            kf.update(z)  # K = P H^T (H P H^T + R)^-1, x = x + K (z - H x), P = (I - K H) P
        self.k += 1
        if not (abs(kf.x.item(SLOPE)) < DIVERGED_SLOPE_RAD and math.isfinite(kf.P.item(SLOPE, SLOPE))):
            self.reset()  # diverged on absurd input: start again rather than publish garbage
        return True

    def estimate(self, t_s: float) -> Estimate:
        slope = finite_or(self.kf.x.item(SLOPE), 0.0, SLOPE_LIMIT_RAD)
        sigma = finite_or(math.sqrt(max(self.kf.P.item(SLOPE, SLOPE), 0.0)), SIGMA_LIMIT_RAD, SIGMA_LIMIT_RAD)
        if self.k < self.window:
            status, reason = Status.INIT, "converging" if self.k else "no data"
        else:
            status, reason = Status.VALID, ""
        return Estimate(t_s, slope, sigma, status, self.v_raw, self.a_raw, reason)
