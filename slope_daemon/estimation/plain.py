"""The ``plain-kf`` profile: a textbook 3-state Kalman filter, a comparison baseline only.

It is what an engineer would write in an afternoon, kept deliberately simple so that the real-drive
benchmark (``slope-daemon benchmark --real``) can show whether ``default``'s features earn their keep. Not
tuned on any drive: its constants are round numbers in physical units, chosen from what a road and a car
do, and it has none of ``default``'s gating, detectors, standstill mode, pitch model or calibration.

State ``x = [v, a, s]``: speed (m/s), acceleration dv/dt (m/s^2), sine of the slope. Continuous model
``v' = a``, ``a' = white jerk``, ``s' = white noise``, discretised for each sample's own ``dt`` (time in
seconds, so the same constants serve 10 Hz and 100 Hz inputs)::

    F = [[1, dt, 0], [0, 1, 0], [0, 0, 1]]
    Q = [[q_j dt^3/3, q_j dt^2/2, 0], [q_j dt^2/2, q_j dt, 0], [0, 0, q_s dt]]

Measurements, each at its own timestamp (the filter predicts to it first): speed ``z = v`` and the
accelerometer (specific force, gravity included) ``z = a + g s``. Constants:

* ``q_j = 1 m^2/s^5``: a driver changes the acceleration by about 1 m/s^2 within a second;
* ``q_s = 4e-4 1/s``: the grade changes by about 2 % in a second (a 1000 m vertical curve at 72 km/h);
* ``sigma_v = 0.1 m/s``: a speed signal's noise and resolution;
* ``sigma_f = 0.3 m/s^2``: body vibration and pitch on the accelerometer (1-2 deg of pitch is 0.2-0.3 m/s^2).

Start: at the first accelerometer sample after a speed sample, ``x = [v, 0, clamp(f / g)]`` with
``P = diag(sigma_v^2, 1 m^2/s^4, 0.1^2)``. INIT until the slope's sigma is below 2 deg, then VALID (the
pipeline still says ``input_timeout``/``degraded`` for missing or stuck inputs). A sample more than 0.5 s
behind the state, or a gap over 1 s, resets it. No calibration is applied. Pure: no I/O, clock, logging.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from slope_daemon.estimation.base import (
    ACCEL_LIMIT_MPS2,
    SIGMA_LIMIT_RAD,
    SLOPE_LIMIT_SIN,
    SPEED_LIMIT_MPS,
    Estimator,
    finite_or,
)
from slope_daemon.estimation.kalman import KalmanFilter
from slope_daemon.records import Estimate, Status
from slope_daemon.units import G_MPS2

if TYPE_CHECKING:
    from slope_daemon.records import Kind

V, A, S = 0, 1, 2
JERK_PSD = 1.0  # q_j, m^2/s^5
SLOPE_PSD = 4e-4  # q_s, (sine of slope)^2 per s
SPEED_SIGMA_MPS = 0.1
ACCEL_SIGMA_MPS2 = 0.3
INIT_ACCEL_SIGMA_MPS2 = 1.0
INIT_SLOPE_SIGMA = 0.1  # sine
VALID_SIGMA_RAD = math.radians(2.0)  # converged from the 5.7 deg it starts with
MAX_GAP_S = 1.0
MAX_BACK_S = 0.5


class PlainKalmanEstimator(Estimator):
    """``plain-kf``: the 3-state filter of the module docstring."""

    profile = "plain-kf"
    accel_gain = 1.0

    def __init__(self) -> None:
        self.kf = KalmanFilter(3, 2)
        self._h_speed = np.array([1.0, 0.0, 0.0])
        self._h_accel = np.array([0.0, 1.0, G_MPS2])
        self.reset()

    def reset(self) -> None:
        self.started = False
        self.t_s = -math.inf  # the state's time
        self.v_in = math.nan
        self.a_in = math.nan
        self.t_speed = -math.inf

    def _start(self, t_s: float, accel_mps2: float) -> None:
        kf = self.kf
        kf.x[:] = (self.v_in, 0.0, finite_or(accel_mps2 / G_MPS2, 0.0, SLOPE_LIMIT_SIN))
        kf.P[:] = np.diag((SPEED_SIGMA_MPS**2, INIT_ACCEL_SIGMA_MPS2**2, INIT_SLOPE_SIGMA**2))
        self.t_s = t_s
        self.started = True

    def _predict_to(self, t_s: float) -> bool:
        """Predict the state to ``t_s``; False (and a reset) when ``t_s`` is far behind it or after a gap."""
        dt = t_s - self.t_s
        if dt < -MAX_BACK_S or dt > MAX_GAP_S:
            self.reset()
            return False
        if dt <= 0.0:
            return True  # a little behind (jitter, a delayed signal): update at the state's time
        kf = self.kf
        kf.F[V, A] = dt
        q = kf.Q
        q[V, V] = JERK_PSD * dt**3 / 3.0
        q[V, A] = q[A, V] = JERK_PSD * dt**2 / 2.0
        q[A, A] = JERK_PSD * dt
        q[S, S] = SLOPE_PSD * dt
        kf.predict()
        self.t_s = t_s
        return True

    def on_speed(self, t_s: float, speed_mps: float) -> None:
        if not (math.isfinite(speed_mps) and abs(speed_mps) <= SPEED_LIMIT_MPS):
            return
        self.v_in = speed_mps
        self.t_speed = t_s
        if self.started and self._predict_to(t_s):
            self.kf.update_row(self._h_speed, speed_mps, SPEED_SIGMA_MPS**2, V)

    def on_accel(self, t_s: float, accel_mps2: float) -> bool:
        if not (math.isfinite(accel_mps2) and abs(accel_mps2) <= ACCEL_LIMIT_MPS2):
            return False
        self.a_in = accel_mps2
        if not self.started or not self._predict_to(t_s):
            if self.v_in != self.v_in:
                return False  # no speed yet
            self._start(t_s, accel_mps2)
            return True
        self.kf.update_row(self._h_accel, accel_mps2, ACCEL_SIGMA_MPS2**2, A)
        if not (abs(self.kf.x.item(S)) < 1.0 and math.isfinite(self.kf.P.item(S, S))):
            self.reset()  # numerically lost on absurd input: start again
        return True

    def on_missing(self, t_s: float, kind: Kind) -> None:
        pass  # a missing sample is simply not measured; the pipeline reports stale inputs

    def estimate(self, t_s: float) -> Estimate:
        if not self.started:
            return Estimate(t_s, 0.0, SIGMA_LIMIT_RAD, Status.INIT, self.v_in, self.a_in, "no data")
        s = finite_or(self.kf.x.item(S), 0.0, SLOPE_LIMIT_SIN)
        p_ss = self.kf.P.item(S, S)
        sigma = math.sqrt(p_ss / (1.0 - s * s)) if p_ss > 0.0 else SIGMA_LIMIT_RAD  # d asin(s) = ds / cos
        sigma = min(sigma, SIGMA_LIMIT_RAD)
        status, reason = (Status.VALID, "") if sigma < VALID_SIGMA_RAD else (Status.INIT, "converging")
        return Estimate(t_s, math.asin(s), sigma, status, self.v_in, self.a_in, reason)
