"""Adaptive noise rules: the paper's R(k) (eq. 8-9) and the innovation-based adaptation of ``default``.

The paper's rule scales the *raw-signal* variance over the last ``N`` samples::

    R(k) = diag(D(v(k)), D(a_senx(k))) * p        (N = 100, p = 1e4)

The raw variance of speed grows with every acceleration (a ramp in v has a variance ~ (a*N*T)^2/12), so the
rule makes the filter slow exactly when something happens. ``default`` instead adapts R to the measured
vibration level and Q on the innovation sequence, which is white and of variance ``S`` when the model fits:

* :class:`VibrationNoise`: the accelerometer's noise variance (vibration grows with speed) from its
  sample-to-sample differences, so that R follows the vibration level;
* :class:`ManeuverDetector`: a two-sided CUSUM on the normalised innovations that tells when they stop
  being zero-mean (a slope step the random-walk model is too slow for), so that the caller inflates P;
* :class:`BumpRinging`: after a gated-out accelerometer sample (a bump kick) the body rings; the ringing's
  decaying variance is added to R for a while, and outliers that last re-open the gate.
"""

from __future__ import annotations

import math

from slope_daemon.estimation.prefilter import RollingVariance, samples_in


class PaperAdaptiveR:
    """The paper's eq. 8-9: ``R(k) = diag(D(v), D(a)) * p``, ``D`` = rolling variance over ``n`` samples."""

    __slots__ = ("a_var", "gain", "v_var")

    def __init__(self, n: int = 100, gain: float = 1e4) -> None:
        self.gain = gain  # the paper's p
        self.v_var = RollingVariance(n)  # D(v(k))
        self.a_var = RollingVariance(n)  # D(a_senx(k))

    def push(self, v: float, a: float) -> tuple[float, float]:
        """Add the k-th speed and accelerometer samples; return ``(R_vv, R_aa)`` = diagonal of ``R(k)``."""
        return self.v_var.push(v) * self.gain, self.a_var.push(a) * self.gain  # R(k) = diag(D(v), D(a)) p

    def reset(self) -> None:
        self.v_var.reset()
        self.a_var.reset()


class VibrationNoise:
    """Accelerometer noise variance (sensor noise + vibration) from the sample-to-sample differences.

    The slope and the vehicle acceleration change little in 10 ms, so ``(z_k - z_{k-1})^2 / 2`` is a
    one-sample estimate of the white-equivalent noise variance; it is averaged exponentially (weight ``beta``
    per sample). Vibration is coloured (low-passed by the mounting and the sensor's anti-alias filter), so its
    low-frequency PSD, which is what limits the slope, is larger than the difference suggests: the returned
    ``R = scale * var + floor`` (``floor`` = sensor noise and quantisation). Outlying differences (a bump
    kick) and samples the caller marks with ``hold`` do not update it.

    This replaced covariance matching on the innovations (``E[y^2] - H P H^T``), which cannot tell measurement
    noise from the vehicle's jerk process noise and stuck at its lower clamp in every scenario.
    """

    __slots__ = ("_prev", "_var0", "beta", "floor", "r", "scale", "var")

    def __init__(self, var0: float, beta: float, scale: float, floor: float) -> None:
        self._var0 = var0
        self.beta = beta
        self.scale = scale
        self.floor = floor
        self.var = var0  # white-equivalent noise variance, m^2/s^4
        self._prev = 0.0
        self.r = scale * var0 + floor

    def push(self, z: float, hold: bool = False) -> float:
        """Add one accelerometer sample (m/s^2); return ``R`` (m^2/s^4)."""
        d = z - self._prev
        self._prev = z
        var = self.var
        if not hold and d * d < 16.0 * var + 0.01:  # not a kick
            var += self.beta * (0.5 * d * d - var)  # var = E[(z_k - z_{k-1})^2] / 2
            self.var = var
            self.r = self.scale * var + self.floor  # R = scale * var + floor
        return self.r

    def reset(self) -> None:
        self.var = self._var0
        self._prev = 0.0
        self.r = self.scale * self._var0 + self.floor


class ManeuverDetector:
    """Two-sided CUSUM on normalised innovations ``e = y / sqrt(S)``: tells when they stop being zero-mean.

    ``g+ = max(0, g+ + e - drift)``, ``g- = max(0, g- - e - drift)``. When either exceeds ``threshold`` the
    state is lagging a real change the random-walk model is too slow for (a grade step): :meth:`push` returns
    True once and both sums restart, so one step gives one trip. The caller then inflates the covariance.
    """

    __slots__ = ("_gm", "_gp", "drift", "threshold")

    def __init__(self, drift: float, threshold: float) -> None:
        self.drift = drift
        self.threshold = threshold
        self._gp = 0.0
        self._gm = 0.0

    def push(self, e: float) -> bool:
        """Add one normalised innovation; True when the CUSUM trips."""
        if not math.isfinite(e):
            return False
        gp = self._gp + e - self.drift
        gm = self._gm - e - self.drift
        self._gp = gp if gp > 0.0 else 0.0  # g+ = max(0, g+ + e - drift)
        self._gm = gm if gm > 0.0 else 0.0  # g- = max(0, g- - e - drift)
        if self._gp > self.threshold or self._gm > self.threshold:
            self._gp = self._gm = 0.0
            return True
        return False

    def reset(self) -> None:
        self._gp = 0.0
        self._gm = 0.0


class BumpRinging:
    """A bump kick and the body's ringing after it, for the accelerometer's gated update.

    A sample the gate rejects is a kick (:meth:`kicked`). For the next ``hold_s`` the body rings with a
    variance that starts at the kick's (its squared innovation) and decays with the time constant ``tau_s``
    (:meth:`ring`); the caller adds it to R, so a strong bump is ignored for a while and a mild kick less and
    less. Measured: the simulator's speed bumps need ``tau_s`` >= 1 s (urban-bumps max error 1.77 deg at
    0.15 s, 1.35 at 1 s, 0.98 ignored for the whole 1.5 s); the real RAV4's three mild kicks move its RMSE
    by +-0.02 deg whichever; a fixed 1e4x de-weighting for 1.5 s (before) froze the slope after every real
    kick.

    Samples judged outliers by the sensor's own noise count as rejections too, also when they passed only
    because the ringing inflated R (:meth:`passed`). Rejections in a row for longer than ``reopen_s`` are
    not a bump any more: the model is off and :meth:`reopen` tells the caller to re-open the gate. Before,
    every sample of a hold passed and reset the count, and a disagreement that lasts (the slope wrong, not a
    bump) never re-opened the gate: the slope stayed wrong and DEGRADED for as long as it lasted (12 s for
    a 12 deg error in the tests). Windows are in seconds, counted in samples by :meth:`resize`.
    """

    __slots__ = ("degraded_s", "hold_s", "kick_var", "max_rejects", "rejects", "rejects_degraded",
                 "reopen_s", "t_bump", "tau_s")

    def __init__(self, hold_s: float, tau_s: float, reopen_s: float, degraded_s: float,
                 period_s: float) -> None:
        self.hold_s = hold_s  # the body rings at most this long after a kick, s
        self.tau_s = tau_s  # time constant of the ringing's variance, s
        self.reopen_s = reopen_s  # rejections in a row for longer than this re-open the gate, s ...
        self.degraded_s = degraded_s  # ... and for this long make the status DEGRADED "accel rejected", s
        self.resize(period_s)
        self.reset()

    def resize(self, period_s: float) -> None:
        """Count the windows in samples of the accelerometer period ``period_s``."""
        self.max_rejects = samples_in(self.reopen_s, period_s)
        self.rejects_degraded = samples_in(self.degraded_s, period_s)

    def reset(self) -> None:
        self.rejects = 0  # rejected (or outlying) samples in a row
        self.t_bump = -math.inf  # the last kick, s ...
        self.kick_var = 0.0  # ... and the variance of its ringing then, m^2/s^4

    def holding(self, t_s: float) -> bool:
        """Whether the body may still ring at ``t_s``."""
        return t_s - self.t_bump < self.hold_s

    def ring(self, t_s: float) -> float:
        """The ringing's variance at ``t_s`` within a hold, m^2/s^4."""
        return self.kick_var * math.exp((self.t_bump - t_s) / self.tau_s)

    def passed(self, outlier: bool) -> None:
        """A sample the gate let through; ``outlier``: it is one by the sensor's own noise."""
        self.rejects = self.rejects + 1 if outlier else 0

    def kicked(self, t_s: float, kick_var: float, ring: float) -> None:
        """A sample the gate rejected at ``t_s`` with the squared innovation ``kick_var`` while the ringing's
        variance was ``ring``: a new kick, or the ringing of the last one."""
        self.rejects += 1
        self.kick_var = kick_var if kick_var > ring else ring
        self.t_bump = t_s

    def reopen(self) -> bool:
        """True (once, and the count restarts) when the rejections have lasted too long for a bump."""
        if self.rejects > self.max_rejects:
            self.rejects = 0
            return True
        return False

    def degraded(self, t_s: float) -> bool:
        """Whether the status at ``t_s`` is DEGRADED "accel rejected": rejections now, or within a hold."""
        return self.rejects >= self.rejects_degraded or t_s - self.t_bump < self.hold_s
