"""The calibration's uncertainties: effective samples of a correlated residual (:func:`autocorr_time`), the
covariance of a least-squares fit from its Jacobian carried to derived parameters (:func:`covariance`,
:func:`propagate`), and the road's share of the residual's slow part with what it leaves in the offset
(:func:`slow_residual`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from slope_daemon.calibration.signal import FloatArray, moving_mean

TAU_WINDOW_C = 5.0  # integrated autocorrelation time summed up to the first lag M >= this * tau(M) (Sokal)


def _autocorrelation(r: FloatArray) -> FloatArray | None:
    """The linear (not circular) autocorrelation of ``r`` about its mean at lags 1 .. n-1 (None: fewer than
    4 samples, or no variance)."""
    n = len(r)
    if n < 4:
        return None
    x = r - r.mean()
    f = np.fft.rfft(x, 2 * n)  # zero-padded
    acov = np.fft.irfft(f * np.conj(f))[:n]
    return np.asarray(acov[1:] / acov[0], dtype=np.float64) if acov[0] > 0.0 else None


def autocorr_time(r: FloatArray) -> float:
    """Integrated autocorrelation time of ``r`` in samples, ``tau = 1 + 2 sum_k rho_k`` (>= 1), summed up to
    the first lag ``M >= TAU_WINDOW_C * tau(M)``: ``n / tau`` samples are as good as independent ones."""
    rho = _autocorrelation(r)
    if rho is None:
        return 1.0
    taus = 1.0 + 2.0 * np.cumsum(rho)  # tau(M) for M = 1 .. n-1
    ok = np.flatnonzero(np.arange(1, len(r)) >= TAU_WINDOW_C * taus)
    tau = float(taus[ok[0]]) if ok.size else float(taus[-1])
    return max(tau, 1.0)


def correlation_time(r: FloatArray) -> float:
    """``1 + 2 sum_k rho_k`` up to the first lag where ``rho`` is no longer positive, in samples (>= 1).

    For a slow signal whose mean was removed (a road's slope after the offset took its mean) the Sokal
    window of :func:`autocorr_time` stops too early or nowhere (the full sum of such a series' sample
    autocorrelation is 0); its first zero crossing is the length of one of its independent stretches."""
    rho = _autocorrelation(r)
    if rho is None:
        return 1.0
    stop = np.flatnonzero(rho <= 0.0)
    return max(1.0 + 2.0 * float(np.sum(rho[: stop[0] if stop.size else len(rho)])), 1.0)


def covariance(jac: FloatArray, resid: FloatArray, removed: int = 0) -> FloatArray:
    """The parameters' covariance of a least-squares fit with Jacobian ``jac`` (rows x parameters) at its
    optimum, residual ``resid``: ``s^2 tau (J^T J)^-1``, ``s^2 = RSS / (n - p)`` (``p`` counting ``removed``
    columns projected out beforehand), inflated by the residual's :func:`autocorr_time` (``n / tau``
    effective samples). Infinite when there are no more rows than parameters."""
    n, p = jac.shape
    p += removed
    if n <= p:
        return np.full((jac.shape[1], jac.shape[1]), math.inf)
    s2 = float(resid @ resid) / (n - p)
    return np.asarray(s2 * autocorr_time(resid) * np.linalg.pinv(jac.T @ jac), dtype=np.float64)


def propagate(derive: Callable[[FloatArray], FloatArray], theta: FloatArray, cov: FloatArray,
              steps: FloatArray) -> FloatArray:
    """The 1-sigma of ``derive(theta)`` (a vector) by the delta method, the gradient by central differences
    of ``steps``; NaN where the variance is not a finite non-negative number."""
    base = derive(theta)
    grad = np.empty((len(base), len(theta)))
    for j, h in enumerate(steps.tolist()):
        hi, lo = theta.copy(), theta.copy()
        hi[j] += h
        lo[j] -= h
        grad[:, j] = (derive(hi) - derive(lo)) / (2.0 * h)
    with np.errstate(invalid="ignore", over="ignore"):
        var = np.einsum("ij,jk,ik->i", grad, cov, grad)
    return np.where(np.isfinite(var) & (var >= 0.0), np.sqrt(np.abs(var)), math.nan)


@dataclass(frozen=True)
class SlowResidual:
    """The acceleration-domain residual's slow part (a moving mean) and what it is made of, m/s^2."""

    rms_mps2: float  # RMS of the slow part
    noise_mps2: float  # what the residual's fast part (noise, vibration) leaves in a mean of that window
    road_mps2: float  # the rest, sqrt(rms^2 - noise^2): the road (or the reference's error) the fit misses
    stretches: float  # independent stretches of it in the fit: samples / its correlation time (>= 1)

    @property
    def offset_sigma_mps2(self) -> float:
        """What the road leaves in the offset, which takes the drive's mean slope: the standard error of the
        mean of ``stretches`` independent stretches of a slope that varies by ``road_mps2`` about their
        mean, ``road / sqrt(stretches - 1)`` (one stretch: unknown, infinite)."""
        if self.road_mps2 == 0.0:
            return 0.0
        return self.road_mps2 / math.sqrt(self.stretches - 1.0) if self.stretches > 1.0 else math.inf


def slow_residual(resid: FloatArray, use: np.ndarray, window: int) -> SlowResidual:
    """:class:`SlowResidual` of ``resid`` on the samples ``use`` (a boolean mask), slow part = the weighted
    moving mean over ``window`` samples, judged where at least half the window is fitted."""
    slow, weight = moving_mean(resid, use, window)
    judged = use & (weight > 0.5)
    if not judged.any():
        return SlowResidual(math.inf, 0.0, math.inf, 1.0)
    part = slow[judged]
    fast = (resid - slow)[judged]
    rms = float(np.sqrt(np.mean(part**2)))
    noise = math.sqrt(float(np.var(fast)) * autocorr_time(fast) / window)
    road = math.sqrt(max(rms * rms - noise * noise, 0.0))
    return SlowResidual(rms, noise, road, max(part.size / correlation_time(part), 1.0))
