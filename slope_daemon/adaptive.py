"""Adaptive noise rules: the paper's R(k) (eq. 8-9) and the innovation-based adaptation of ``default``.

The paper's rule scales the *raw-signal* variance over the last ``N`` samples::

    R(k) = diag(D(v(k)), D(a_senx(k))) * p        (N = 100, p = 1e4)

The raw variance of speed grows with every acceleration (a ramp in v has a variance ~ (a*N*T)^2/12), so the
rule makes the filter slow exactly when something happens. ``default`` instead adapts on the innovation
sequence, which is white and of variance ``S`` when the model fits and grows when it does not:

* :class:`InnovationNoise`: a covariance-matching estimate of one measurement channel's noise variance,
  ``r = E[y^2] - H P H^T`` (Sage-Husa style exponential average), clamped to a physical range;
* :class:`ManeuverDetector`: a two-sided CUSUM on the normalised innovations that tells when they stop
  being zero-mean (a slope step the random-walk model is too slow for), so that the caller inflates P.
"""

from __future__ import annotations

import math

from slope_daemon.prefilter import RollingVariance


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


class InnovationNoise:
    """Covariance matching for one scalar measurement channel: ``r_hat = E[y^2 - H P H^T]``, clamped.

    ``beta`` is the forgetting weight per sample (time constant ~ 1/beta samples). Feed it the innovation
    ``y`` and its *prior* variance part ``HPHt`` (= ``S - r`` of the update that produced ``y``).
    """

    __slots__ = ("_r0", "beta", "r", "r_max", "r_min")

    def __init__(self, r0: float, r_min: float, r_max: float, beta: float) -> None:
        if not 0.0 < r_min <= r0 <= r_max:
            raise ValueError(f"need 0 < r_min <= r0 <= r_max, got {r_min!r}, {r0!r}, {r_max!r}")
        self._r0 = r0
        self.r = r0
        self.r_min = r_min
        self.r_max = r_max
        self.beta = beta

    def push(self, y: float, HPHt: float) -> float:
        """Add one innovation; return the updated noise variance."""
        sample = y * y - HPHt  # one-sample estimate of r: E[y^2] = H P H^T + r
        r = self.r + self.beta * (sample - self.r)  # exponential average
        self.r = self.r_min if not r >= self.r_min else min(r, self.r_max)  # clamp (NaN -> r_min)
        return self.r

    def reset(self) -> None:
        self.r = self._r0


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
