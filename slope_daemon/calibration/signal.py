"""Signal helpers of the calibration fit (also used by ``smooth`` and ``tune``): Gaussian kernels,
resampling with hole detection, mask erosion, a weighted moving mean, the unit-gain pitch mode (the
estimator's discretisation) and a segment-restarted first-order high-pass. Arrays are float64 on a uniform
grid of step ``dt_s`` (s)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from slope_daemon.estimation.prefilter import PitchModel

FloatArray = NDArray[np.float64]

GAP_S = 0.2  # a hole in either input longer than this is not interpolated over


def gaussian(sigma_s: float, dt_s: float, derivative: bool = False) -> FloatArray:
    """A sampled unit-area Gaussian (or its time derivative, 1/s) over +-4 sigma."""
    n = max(1, math.ceil(4.0 * sigma_s / dt_s))
    t = np.arange(-n, n + 1) * dt_s
    g = np.exp(-0.5 * (t / sigma_s) ** 2)
    g /= g.sum()
    if derivative:  # scaled so that a ramp's slope comes out exactly (the truncated tails lose 0.2 %)
        return np.asarray(-t * g / float(np.sum(t * t * g)), dtype=np.float64)
    return np.asarray(g, dtype=np.float64)


def resample(t_grid: FloatArray, t_s: FloatArray, x: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Linear interpolation onto ``t_grid``, and where it is trustworthy (no hole longer than GAP_S)."""
    y = np.interp(t_grid, t_s, x)
    i = np.clip(np.searchsorted(t_s, t_grid), 1, len(t_s) - 1)
    ok = (t_s[i] - t_s[i - 1] <= GAP_S) & (t_grid >= t_s[0]) & (t_grid <= t_s[-1])
    return y, ok


def erode(mask: NDArray[np.bool_], n: int) -> NDArray[np.bool_]:
    """``mask`` true only where it is true over +-n samples."""
    if n <= 0:
        return mask
    bad = np.convolve((~mask).astype(np.float64), np.ones(2 * n + 1), mode="same") > 0.5
    return np.asarray(~bad)


def moving_mean(x: FloatArray, w: NDArray[np.bool_], n: int) -> tuple[FloatArray, FloatArray]:
    """Weighted centred moving mean of ``x`` over ``n`` samples (weights ``w``) and the weight in it."""
    k = np.ones(n)
    num = np.convolve(np.where(w, x, 0.0), k, mode="same")
    den = np.convolve(w.astype(np.float64), k, mode="same")
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0), den / n


def pitch_mode(u: FloatArray, freq_hz: float, damping: float, dt_s: float) -> FloatArray:
    """The unit-gain 2nd-order mode ``p'' + 2 zeta w p' + w^2 p = w^2 u`` on the grid, from rest at ``u[0]``:
    ``out[k]`` is the mode before the step driven by ``u[k]``. Each step is
    :meth:`.prefilter.PitchModel.step`, the discretisation the estimator runs, so the calibration fits the
    mode the estimator then uses."""
    mode = PitchModel(1.0, freq_hz, damping)
    mode.reset(float(u[0]) if len(u) else 0.0)
    out = np.empty(len(u))
    for k, uk in enumerate(u.tolist()):
        out[k] = mode.theta
        mode.step(dt_s, uk)
    return out


def highpass(x: FloatArray, seg: NDArray[np.int64], corner_hz: float, dt_s: float) -> FloatArray:
    """First-order high-pass ``y' = x' - w y``, restarted (from 0) at every segment start."""
    b = 1.0 / (1.0 + 2.0 * math.pi * corner_hz * dt_s)
    out = np.empty(len(x))
    y, prev, seg_prev = 0.0, 0.0, -1
    for k, (xk, sk) in enumerate(zip(x.tolist(), seg.tolist(), strict=True)):
        y = 0.0 if sk != seg_prev else b * (y + xk - prev)  # y_k = b (y_{k-1} + x_k - x_{k-1})
        out[k] = y
        prev, seg_prev = xk, sk
    return out
