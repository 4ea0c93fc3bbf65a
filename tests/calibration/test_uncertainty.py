"""calibration.uncertainty: effective samples of correlated series, a least-squares covariance that covers
the scatter of repeated fits, the delta method, and the road's share of a slow residual."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.calibration.uncertainty import (
    SlowResidual,
    autocorr_time,
    correlation_time,
    covariance,
    propagate,
    slow_residual,
)


def _ar1(rng: np.random.Generator, n: int, phi: float) -> np.ndarray:
    """An AR(1) series of unit innovations: tau = (1 + phi) / (1 - phi)."""
    out = np.empty(n)
    acc = 0.0
    for k, e in enumerate(rng.standard_normal(n).tolist()):
        acc = phi * acc + e
        out[k] = acc
    return out


def test_autocorr_time_counts_effective_samples() -> None:
    rng = np.random.default_rng(7)
    assert autocorr_time(rng.standard_normal(20_000)) == pytest.approx(1.0, abs=0.15)
    assert autocorr_time(_ar1(rng, 20_000, 0.9)) == pytest.approx(19.0, rel=0.2)
    assert autocorr_time(np.zeros(10)) == 1.0


def test_correlation_time_is_the_length_of_a_stretch_of_a_slow_series_without_its_mean() -> None:
    """Ten stretches of a constant each (the mean removed): the Sokal window finds no stretch in it, the
    first zero crossing of its autocorrelation about one stretch."""
    rng = np.random.default_rng(3)
    steps = np.repeat(rng.uniform(-1.0, 1.0, 10), 500)
    steps -= steps.mean()
    tau = correlation_time(steps)
    assert 150.0 < tau < 1000.0  # of the order of a stretch of 500 samples
    assert correlation_time(rng.standard_normal(5000)) == pytest.approx(1.0, abs=0.2)
    assert correlation_time(np.zeros(10)) == 1.0


def test_covariance_covers_the_scatter_of_repeated_fits_with_correlated_noise() -> None:
    """Line fits to 300 noisy series (AR(1) noise, tau 19): the reported sigma of the mean level matches the
    spread of the fitted levels (the plain least-squares sigma would be 4.4x too small)."""
    rng = np.random.default_rng(11)
    n = 2000
    x = np.linspace(-1.0, 1.0, n)
    X = np.column_stack((np.ones(n), x))
    levels, sigmas = [], []
    for _ in range(300):
        y = 0.5 + 2.0 * x + 0.1 * _ar1(rng, n, 0.9)
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        resid = y - X @ coef
        levels.append(coef[0])
        sigmas.append(math.sqrt(covariance(-X, resid)[0, 0]))
    assert float(np.median(sigmas)) == pytest.approx(float(np.std(levels)), rel=0.25)
    assert np.all(np.isinf(covariance(-X[:2], np.zeros(2))))  # no more rows than parameters


def test_propagate_carries_a_covariance_through_a_function() -> None:
    theta = np.array([2.0, 3.0])
    cov = np.diag([0.1**2, 0.2**2])
    sigma = propagate(lambda th: np.array([th[0] * th[1], th[0]]), theta, cov, np.array([1e-4, 1e-4]))
    assert sigma[0] == pytest.approx(math.hypot(3.0 * 0.1, 2.0 * 0.2), rel=1e-6)
    assert sigma[1] == pytest.approx(0.1, rel=1e-6)


def test_slow_residual_splits_noise_from_a_road_and_widens_the_offset_by_its_stretches() -> None:
    rng = np.random.default_rng(5)
    window = 400
    noise = 0.05 * rng.standard_normal(40_000)
    use = np.ones(noise.size, dtype=bool)
    quiet = slow_residual(noise, use, window)
    assert quiet.noise_mps2 == pytest.approx(0.05 / math.sqrt(window), rel=0.3)
    assert quiet.road_mps2 < 0.5 * quiet.noise_mps2 and quiet.offset_sigma_mps2 < 0.001
    road = np.repeat(rng.uniform(-0.1, 0.1, 20), 2000)
    road -= road.mean()  # what the offset leaves of it
    bumpy = slow_residual(noise + road, use, window)
    assert bumpy.road_mps2 == pytest.approx(float(np.std(road)), rel=0.1)
    assert 5.0 < bumpy.stretches < 60.0  # 20 stretches of 2000 samples
    assert bumpy.offset_sigma_mps2 == pytest.approx(bumpy.road_mps2 / math.sqrt(bumpy.stretches - 1.0))
    assert math.isinf(SlowResidual(0.1, 0.0, 0.1, 1.0).offset_sigma_mps2)  # one stretch: its mean unknown
    assert SlowResidual(0.1, 0.1, 0.0, 1.0).offset_sigma_mps2 == 0.0
    assert math.isinf(slow_residual(noise, np.zeros(noise.size, dtype=bool), window).rms_mps2)
