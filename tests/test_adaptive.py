"""adaptive: the paper's R(k) rule (eq. 8-9), covariance matching and the CUSUM manoeuvre detector."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.adaptive import InnovationNoise, ManeuverDetector, PaperAdaptiveR


def test_paper_rule_is_windowed_variance_times_gain() -> None:
    """R(k) = diag(D(v), D(a)) * p; D over all samples while k <= N, over the last N after (N=100, p=1e4)."""
    rng = np.random.default_rng(3)
    v = 20.0 + np.cumsum(rng.normal(0.0, 0.05, 350))
    a = rng.normal(0.3, 0.4, 350)
    rule = PaperAdaptiveR()
    assert rule.gain == 1e4
    assert rule.v_var.n == rule.a_var.n == 100
    for k in range(350):
        r_v, r_a = rule.push(float(v[k]), float(a[k]))
        lo = max(0, k + 1 - 100)
        assert r_v == pytest.approx(1e4 * float(np.var(v[lo: k + 1])), abs=1e-9 * 1e4)
        assert r_a == pytest.approx(1e4 * float(np.var(a[lo: k + 1])), abs=1e-9 * 1e4)


def test_paper_rule_inflates_during_acceleration() -> None:
    """The flaw the default profile avoids: a speed ramp alone (no noise) makes R_vv large."""
    rule = PaperAdaptiveR()
    r_v = 0.0
    for k in range(100):
        r_v, _ = rule.push(10.0 + 2.0 * 0.01 * k, 0.0)  # 2 m/s^2 for 1 s
    assert r_v == pytest.approx(1e4 * (2.0 * 0.01) ** 2 * (100**2 - 1) / 12.0, rel=1e-9)


def test_covariance_matching_finds_the_noise_variance() -> None:
    rng = np.random.default_rng(4)
    noise = InnovationNoise(r0=0.01, r_min=1e-4, r_max=10.0, beta=0.005)
    hpht = 0.002
    est = []
    for _ in range(20000):
        y = rng.normal(0.0, math.sqrt(0.09 + hpht))  # true r = 0.09
        est.append(noise.push(float(y), hpht))
    assert np.mean(est[5000:]) == pytest.approx(0.09, rel=0.05)
    assert noise.push(math.nan, hpht) == noise.r_min  # NaN never escapes
    noise.push(1e6, 0.0)
    assert noise.r <= noise.r_max
    noise.reset()
    assert noise.r == 0.01
    with pytest.raises(ValueError):
        InnovationNoise(r0=1.0, r_min=2.0, r_max=3.0, beta=0.1)


def test_cusum_trips_on_biased_innovations_only() -> None:
    rng = np.random.default_rng(5)
    det = ManeuverDetector(drift=0.5, threshold=8.0)
    white = [det.push(float(e)) for e in rng.standard_normal(10000)]
    assert sum(white) <= 2  # essentially never on white, unit-variance innovations
    det.reset()
    biased = [det.push(float(e) - 1.5) for e in rng.standard_normal(50)]
    assert any(biased[:15])  # a 1.5-sigma bias trips within a few samples
    assert not det.push(math.nan)
