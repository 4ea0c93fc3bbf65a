"""The ``default`` profile's model, one object for the causal filter and the offline RTS smoother.

:class:`DefaultModel` holds the state layout (named indices :data:`V`, :data:`A`, :data:`S`, :data:`C`),
the transition ``F`` and process noise ``Q`` for a step ``dt`` at a speed ``v``, the measurement rows, and the
constants both :class:`.default.DefaultEstimator` and :mod:`.smooth` use. Pure: no I/O.

State ``x = [v, a, s, c]``: speed (m/s), vehicle acceleration dv/dt (m/s^2), ``s = sin(slope)`` and its rate
``c = ds/dt`` (1/s). Between two samples ``dt`` apart::

    F = [[1, dt, 0, 0 ], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1]]
    Q[v, a] = q_jerk [[dt^3/3, dt^2/2], [dt^2/2, dt]]                  (white jerk)
    Q[s, c] = qc [[dt^3/3, dt^2/2], [dt^2/2, dt]] + diag(q_s dt, 0)    (white slope curvature per metre)
    qc = q_curv |v|^3,   q_s = q_slope_per_s * min(|v| / v_slope_mps, (v_slope_mps / |v|)^slope_speed_power)
                                      + q_slope_floor

The road's slope is a function of distance, so it cannot change under a car that stands still, and at a
crawl it changes per metre (``q_slope_per_s / v_slope_mps`` per metre: a garage ramp's grade changes within a
few metres). Above ``v_slope_mps`` the rate per *second* falls with the speed: roads are built with vertical
curves whose length grows with the design speed, about with its square, so the grade changes per second
fall as 1/v; and the vibration, coloured, grows with the speed, which the measured R (white-equivalent)
under-states. Measured on the real drives (KITTI urban at 5-12 m/s, the RAV4 at 15-20 m/s, see README "Real
drives"): a per-metre random walk that suits the one is 2-3x off for the other; a per-second one falling as
1/v^2 suits both (1/v: KITTI the same, the RAV4 0.56 instead of 0.47 deg).
Measurements: speed ``z_v = v(t - delay) ~ v - delay * a`` (:meth:`DefaultModel.h_v`), accelerometer
``z_a = (1 + g K) (a + g s)`` with the body's static pitch under the load transfer (:meth:`DefaultModel.h_a`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slope_daemon.units import G_MPS2

FloatArray = NDArray[np.float64]

V, A, S, C = 0, 1, 2, 3  # state indices: speed, acceleration, sin(slope), its rate
DIM_X = 4


def _at(i: int, j: int) -> int:
    return i * DIM_X + j


# the entries fill() writes, as flat row-major indices of a DIM_X x DIM_X matrix (KalmanFilter.Fm, .Qm)
_VV, _VA, _AV, _AA = _at(V, V), _at(V, A), _at(A, V), _at(A, A)
_SS, _SC, _CS, _CC = _at(S, S), _at(S, C), _at(C, S), _at(C, C)


@dataclass(frozen=True)
class DefaultModel:
    """The ``default`` model's constants (SI units) and its ``F``, ``Q``, ``H`` (module docstring)."""

    q_jerk: float = 4.0  # white jerk spectral density, (m/s^3)^2 * s = m^2/s^5
    # slope (sine) random-walk density at v_slope_mps, 1/s (5e-4: the sine's std grows by 0.022 = 1.3 deg in
    # 1 s; 1.3e-4 at 10 m/s, 3e-5 at 20 m/s; real roads, see the module docstring; the simulator's roads were
    # smoother: 1e-7 per metre had been tuned on them and lagged every real hill)
    q_slope_per_s: float = 5e-4
    v_slope_mps: float = 5.0  # ... below this speed it shrinks with the speed (per metre: 1e-4 1/m) ...
    slope_speed_power: float = 2.0  # ... above it, it falls as (v_slope_mps / |v|) ** this
    # ... in the RTS smoother: 3.3x smaller. Measured 2026-12-22 (see smooth): 5e-5, chosen on the simulator,
    # lost to the causal filter on the real drives (KITTI 0.377 against 0.348 deg offset-removed, RAV4 0.228);
    # 1.5e-4 gives 0.346 and 0.202; 5e-4 (the causal value) 0.334 and 0.202, but it follows the body's pitch
    # over long bumps (simulated urban-bumps max 1.4-1.6 deg, against 1.2-1.3 with 1.5e-4; KITTI 0028's 5 deg
    # pitch swing at 3.5 m/s: 3.3 against 2.8 deg)
    q_slope_per_s_smoother: float = 1.5e-4
    q_curv: float = 1e-10  # slope curvature (d2 sin(slope)/dx2) white noise density, 1/m^3 (rate state only)
    q_slope_floor: float = 1e-9  # slope random-walk density per second (also at standstill), 1/s
    init_rate_var: float = 1e-6  # initial slope-rate variance, 1/s^2
    r_speed: float = 0.012**2  # speed noise variance (0.01 m/s noise + 0.01 km/h quantisation), m^2/s^2
    r_zupt_v: float = 0.01**2  # standstill pseudo-measurements: speed 0, m^2/s^2 ...
    r_zupt_a: float = 0.01**2  # ... and acceleration 0, m^2/s^4 ...
    # ... and slope rate 0 (the road stands still under the car), 1/s^2, per sample: soft in the causal
    # filter, where the information piles up over the stop and the slope rate can still follow the slow
    # settling of the body just after it (with 1e-4, urban-bumps seed 1's standstill error rose from 0.035
    # to 0.050 deg; with 3e-3 0.041, and a slope rate wound up to 0.03 1/s is gone within 0.1 s) ...
    r_zupt_c: float = 3e-3**2
    r_zupt_c_smoother: float = 1e-4**2  # ... and firm in the smoother, which smooths over the whole stop
    r_accel_floor: float = 0.01**2  # accelerometer sensor noise and quantisation, m^2/s^4
    gate: float = 16.0  # chi-square gate of an accelerometer sample, 1 dof (4 sigma)
    v_zero_mps: float = 0.05  # a speed reading below this is "0": below the wheel-speed sensors' threshold
    dropout_mps: float = 2.0 / 3.6  # ... which read 0 below this speed, m/s
    standstill_s: float = 0.3  # speed must read 0 this long before a quiet accelerometer means standstill
    quiet_std_mps2: float = 0.05  # accelerometer std over the quiet window that allows standstill, m/s^2
    quiet_window_s: float = 0.5  # ... that window, s
    gap_s: float = 1.0  # a hole longer than this: speed, acceleration and the road are unknown again, s
    sigma_floor_rad: float = math.radians(0.05)  # model error not in P, added in quadrature to the sigma
    # ... in the smoother, whose two-sided P is far smaller, so the errors it omits (pitch model, dropout)
    # weigh more: with 0.05 deg only 78 % of garage-ramp's errors were within 2 sigma, before the smoother
    # had the causal filter's standstill rule (since then 97-100 % with either: see smooth)
    sigma_floor_smoother_rad: float = math.radians(0.1)

    def for_smoother(self) -> DefaultModel:
        """The model of the offline smoother: the same, with the ``*_smoother`` values."""
        return dataclasses.replace(self, q_slope_per_s=self.q_slope_per_s_smoother,
                                   sigma_floor_rad=self.sigma_floor_smoother_rad,
                                   r_zupt_c=self.r_zupt_c_smoother)

    def h_a(self, pitch_gain_rad_per_mps2: float = 0.0) -> FloatArray:
        """The accelerometer row, ``z_a = (1 + g K) (a + g s)``, with the body's static pitch ``K``.

        The body pitches with the longitudinal load transfer, which the tyres' total force per mass makes:
        ``a + g sin(slope)`` (the inertial force and gravity's component both act at the centre of mass),
        so a static pitch ``theta = K (a + g s)`` reads ``g theta`` more: a gain on the whole specific force
        (on a 7 deg climb, K = 0.26 deg per m/s^2 is 0.3 deg of slope). A pitch mode's dynamic rest is
        taken off the measurement (:mod:`.default`)."""
        gain = 1.0 + G_MPS2 * pitch_gain_rad_per_mps2
        return np.array([0.0, gain, G_MPS2 * gain, 0.0])

    def h_v(self, delay_s: float) -> FloatArray:
        """The speed row for a speed signal ``delay_s`` late: ``z_v = v(t - delay) ~ v - delay * a`` (a
        negative ``delay_s``: an accelerometer ``-delay_s`` late; the state then runs on its time)."""
        return np.array([1.0, -delay_s, 0.0, 0.0])

    def p0(self) -> FloatArray:
        """The covariance at start-up (speed 1 m/s, acceleration 2 m/s^2, slope sine 0.2 std)."""
        return np.diag([1.0, 2.0**2, 0.2**2, self.init_rate_var])

    def fill(self, F: memoryview[float], Q: memoryview[float], dt: float, v: float) -> None:
        """Write the ``dt`` entries of ``F`` and all of ``Q`` for a step ``dt`` (s) at speed ``v`` (m/s).

        ``F`` and ``Q`` are the filter's matrices as flat row-major buffers (``KalmanFilter.Fm``, ``.Qm``:
        ``F[i * DIM_X + j]`` is ``F_ij``). ``F`` must hold the identity elsewhere (only ``F[v, a]`` and
        ``F[s, c]`` depend on ``dt``) and ``Q`` zeros outside the two 2x2 blocks written here."""
        av = v if v > 0.0 else -v
        moving = av / self.v_slope_mps
        shape = moving if moving < 1.0 else moving**-self.slope_speed_power  # per metre at a crawl, then less
        q_s = self.q_slope_per_s * shape + self.q_slope_floor
        qj = self.q_jerk
        dt2 = dt * dt
        F[_VA] = dt  # v(k) = v(k-1) + a(k-1) dt
        Q[_VV] = qj * dt2 * dt / 3.0  # Q = qj [[dt^3/3, dt^2/2], [dt^2/2, dt]] (white jerk) ...
        Q[_VA] = Q[_AV] = qj * dt2 / 2.0
        Q[_AA] = qj * dt
        F[_SC] = dt  # s(k) = s(k-1) + c(k-1) dt
        qc = self.q_curv * av * av * av  # slope-rate noise: white slope curvature per metre, ~ |v|^3 in time
        Q[_SS] = q_s * dt + qc * dt2 * dt / 3.0  # ... + slope random walk q_s dt + integrated rate noise
        Q[_SC] = Q[_CS] = qc * dt2 / 2.0
        Q[_CC] = qc * dt
