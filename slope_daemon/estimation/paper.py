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

Other input rates. ``T`` is the paper's *sample period*: its step, and the period its per-sample tuning
(``alpha``, ``N``, ``p``, ``Q = I``, ``R``) was chosen at. The accelerometer's period is measured from the
frames' timestamps (:class:`.prefilter.SamplePeriod` over blocks of ``PERIOD_BLOCK`` frames, flagged frames
included; until then the period the pipeline expects, from the config or the DBC, else ``T``). Within
``T_BAND`` of ``T`` the filter is the paper's, exactly. Otherwise it runs at the measured period ``P``
(:func:`paper_tuning`): ``A`` of eq. 4 with ``P``, and the tuning keeps the paper's time constants in seconds
(``r = P/T``): ``N`` is the window's duration ``N*T`` (``round(N/r)`` samples, at least 2), the low-pass
keeps its time constant (``alpha' = 1 - (1-alpha)^r``), and the noise keeps its spectral density
(``Q' = r*Q``, ``R' = R/r``, so ``p' = p/r``): the steady-state gain, bandwidth and delay of the filter are
those of the paper's at 100 Hz. Each change of the period in use restarts the filter (INIT for ``N*T``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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
from slope_daemon.estimation.prefilter import FramePeriod, LowPass, SamplePeriod
from slope_daemon.records import Estimate, Kind, Status
from slope_daemon.units import G_MPS2

if TYPE_CHECKING:
    from slope_daemon.config import FilterConfig

R1 = (0.3129, 0.0831)  # the paper's measured variances of speed (m^2/s^2) and acceleration (m^2/s^4), eq. 7
R3_GAIN = 1e4  # R3 = 1e4 * R1, the paper's best fixed choice
V, A_SENX, SLOPE = 0, 1, 2  # the paper's state indices: speed, accelerometer reading, slope (rad)
DIVERGED_SLOPE_RAD = 10.0  # a state slope beyond this (or a NaN P_ii) is divergence: reset
PERIOD_BLOCK = 20  # the accelerometer period is measured over blocks of this many frame intervals ...
PERIOD_MEMORY = 25  # ... averaged over about this many blocks
T_BAND = 0.1  # a measured period within 10 % of T is T (one frame lost in a block moves it by 5 %)
PERIOD_BAND = 0.05  # away from T, the period in use follows the measured one when they differ by more
MAX_PERIOD_S = 1.0  # a block whose mean interval is longer (a silence) measures no sample period, s


@dataclass(frozen=True)
class PaperTuning:
    """The paper's filter at the sample period ``step_s`` (``ratio = step_s / T``; module docstring)."""

    step_s: float  # the filter's step (A of eq. 4), s
    ratio: float  # step_s / T
    alpha: float  # eq. 5 low-pass coefficient
    window: int  # eq. 8 N, samples
    gain: float  # eq. 9 p
    q: float  # Q = q * I
    r: tuple[float, float]  # R (paper-fixed; the start value of paper's R(k))


def paper_tuning(cfg: FilterConfig, adaptive: bool, step_s: float) -> PaperTuning:
    """The tuning at ``step_s``: the configured (paper's) values at ``step_s == cfg.period_s``, else the same
    time constants and noise densities in seconds (module docstring)."""
    q, r = (1.0, R3_GAIN) if adaptive else (float(cfg.fixed_q_scale), float(cfg.fixed_r_scale))
    r_var = (R1[0] * r, R1[1] * r)  # R3 (paper-fixed: r_scale*R1)
    if step_s == cfg.period_s:  # the paper's filter, value for value
        return PaperTuning(step_s, 1.0, cfg.alpha, cfg.window, cfg.gain, q, r_var)
    k = step_s / cfg.period_s
    alpha = 1.0 - (1.0 - cfg.alpha) ** k  # the same time constant: (1 - alpha')^(1/P) = (1 - alpha)^(1/T)
    window = max(2, round(cfg.window / k))  # the same duration N*T
    return PaperTuning(step_s, k, alpha, window, cfg.gain / k, q * k, (r_var[0] / k, r_var[1] / k))


class PaperEstimator(Estimator):
    """The paper's filter; ``adaptive=False`` is ``paper-fixed`` (Q2 = I, R3 = 1e4*R1). ``accel_period_s``:
    the accelerometer period the pipeline expects (config or DBC; None: not known), used until measured."""

    def __init__(self, cfg: FilterConfig, adaptive: bool = True, accel_period_s: float | None = None) -> None:
        self.profile = "paper" if adaptive else "paper-fixed"
        self.accel_gain = 1.0
        self.adaptive = adaptive
        self.cfg = cfg
        self.T_s = cfg.period_s  # the paper's T (eq. 4): the sample period its tuning is defined at, s
        known = accel_period_s is not None and 0.0 < accel_period_s <= MAX_PERIOD_S
        self.frames = FramePeriod(SamplePeriod(accel_period_s if accel_period_s is not None and known
                                               else self.T_s, MAX_PERIOD_S, PERIOD_MEMORY), PERIOD_BLOCK)
        self.period = self.frames.period  # the accelerometer's measured period
        self.kf = KalmanFilter(3, 2)
        self.kf.H[:] = paper_H()  # H of eq. 4
        self.lp_v = LowPass(cfg.alpha)  # eq. 5 on the speed
        self.lp_a = LowPass(cfg.alpha)  # eq. 5 on the acceleration
        self._z = np.zeros(2)
        self.reset()

    @property
    def step_s(self) -> float:
        """The period the filter runs at: ``T``, or the measured period when it disagrees (s)."""
        return self.tuning.step_s

    def _use(self, measured_s: float) -> None:
        """Run at ``T`` when ``measured_s`` is within ``T_BAND`` of it, else at ``measured_s``."""
        T = self.T_s
        step = T if abs(measured_s - T) <= T_BAND * T else measured_s
        self.tuning = tune = paper_tuning(self.cfg, self.adaptive, step)
        self.kf.F[:] = paper_F(step, G_MPS2)  # A of eq. 4
        self.lp_v.alpha = self.lp_a.alpha = tune.alpha
        self.rule = PaperAdaptiveR(tune.window, tune.gain)  # eq. 8-9
        self.window = tune.window  # the paper's N (eq. 8), samples

    def reset(self) -> None:
        self.frames.reset()
        self._use(self.period.period_s)
        self._restart()

    def _restart(self) -> None:
        """The filter from scratch (its period and the held samples stay)."""
        kf = self.kf
        kf.x[:] = 0.0
        kf.P[:] = np.eye(3)  # P0 = I
        kf.Q[:] = np.eye(3) * self.tuning.q  # Q = Q2 = I (paper-fixed: fixed_q_scale * I)
        kf.R[:] = self.tuning.r  # R3 (paper-fixed: r_scale*R1; adaptive: R(k))
        self.lp_v.reset()
        self.lp_a.reset()
        self.rule.reset()
        self.k = 0  # steps taken
        self.v_raw = math.nan
        self.a_raw = math.nan

    def _frame(self, t_s: float, value: float = math.nan) -> None:
        """One more accelerometer frame (good or not; a duplicate is not counted, see
        :class:`.prefilter.FramePeriod`): at the end of a block, a change of the period in use restarts the
        filter."""
        if not self.frames.frame(t_s, value):
            return
        measured = self.period.period_s
        step = self.step_s
        if abs(measured - step) > (T_BAND if step == self.T_s else PERIOD_BAND) * step:
            v_raw = self.v_raw
            self._use(measured)
            self._restart()
            self.v_raw = v_raw  # the latest speed still holds

    def on_speed(self, t_s: float, speed_mps: float) -> None:
        if math.isfinite(speed_mps) and abs(speed_mps) <= SPEED_LIMIT_MPS:
            self.v_raw = speed_mps

    def on_missing(self, t_s: float, kind: Kind) -> None:
        if kind is Kind.ACCEL:  # the paper holds the last value; the frame counts for the period
            self._frame(t_s)

    def on_accel(self, t_s: float, accel_mps2: float) -> bool:
        self._frame(t_s, accel_mps2)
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
            self._restart()  # diverged on absurd input: start again rather than publish garbage
        return True

    def estimate(self, t_s: float) -> Estimate:
        slope = finite_or(self.kf.x.item(SLOPE), 0.0, SLOPE_LIMIT_RAD)
        sigma = finite_or(math.sqrt(max(self.kf.P.item(SLOPE, SLOPE), 0.0)), SIGMA_LIMIT_RAD, SIGMA_LIMIT_RAD)
        if self.k < self.window:
            status, reason = Status.INIT, "converging" if self.k else "no data"
        else:
            status, reason = Status.VALID, ""
        return Estimate(t_s, slope, sigma, status, self.v_raw, self.a_raw, reason)
