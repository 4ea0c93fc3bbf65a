"""Body pitch: a damped second-order suspension mode driven by acceleration and by bumps under the axles.

    phi'' + 2 zeta w phi' + w^2 phi = w^2 u(t),    u = K * a(t) + (z_front(t) - z_rear(t)) / L

with w = 2 pi f. ``K`` (rad per m/s^2) is the steady-state squat/dive: nose up (phi > 0) while accelerating,
nose down while braking. The second input is the geometric pitch the wheels impose when they roll over a
bump (``z`` is the bump height under each axle, ``L`` the wheelbase). It is integrated exactly for an input
held over each step (zero-order hold on the 100 Hz grid, matrix exponential of the 2x2 system).

This is the simulator's own physics on purpose, not
:meth:`slope_daemon.estimation.prefilter.PitchModel.step` (the one discretisation the estimator and the
calibration share): the truth must not share the estimator's code, or an error in that code would be in
the truth too and no test could see it. The two differ in exactly two
ways: here the exact zero-order-hold discretisation (matrix exponential), there semi-implicit Euler with
the step clamped to 50 ms; and here a second input, the wheels' geometric pitch over bumps, which the
estimator does not model.

With ``CarParams.grade_load_factor = 1`` (the default) the first input is the tyres' total force per mass,
``a + g sin(slope)``: standing on a slope transfers load like accelerating does (the estimator's model too,
:meth:`slope_daemon.estimation.model.DefaultModel.h_a`). With 0 the pitch follows dv/dt alone.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _expm(m: FloatArray) -> FloatArray:
    """Matrix exponential by scaling and squaring with a Taylor series (small matrices, well-conditioned)."""
    norm = float(np.max(np.sum(np.abs(m), axis=1)))
    squarings = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    a = m / (2.0**squarings)
    out = np.eye(len(m))
    term = np.eye(len(m))
    for k in range(1, 18):
        term = term @ a / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def discretise(freq_hz: float, damping: float, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH discretisation: ``x[k+1] = Ad @ x[k] + Bd * u[k]`` with ``x = [phi, phi']``."""
    w = 2.0 * math.pi * freq_hz
    a = np.array([[0.0, 1.0], [-w * w, -2.0 * damping * w]])
    b = np.array([0.0, w * w])
    # Augmented exponential: expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, 1]]
    aug = np.zeros((3, 3))
    aug[:2, :2] = a
    aug[:2, 2] = b
    e = _expm(aug * dt_s)
    return e[:2, :2], e[:2, 2]


def pitch(u_rad: FloatArray, freq_hz: float, damping: float, dt_s: float) -> FloatArray:
    """Body pitch (rad) driven by the pitch demand ``u_rad`` on a grid of step ``dt_s``, starting at rest
    in equilibrium with ``u_rad[0]``."""
    if freq_hz <= 0.0:
        return np.array(u_rad, dtype=np.float64)
    ad, bd = discretise(freq_hz, damping, dt_s)
    a00, a01, a10, a11 = (float(x) for x in ad.ravel())
    b0, b1 = float(bd[0]), float(bd[1])
    out = np.empty(len(u_rad))
    x0, x1 = float(u_rad[0]) if len(u_rad) else 0.0, 0.0
    for k, u in enumerate(u_rad.tolist()):
        out[k] = x0
        x0, x1 = a00 * x0 + a01 * x1 + b0 * u, a10 * x0 + a11 * x1 + b1 * u
    return out
