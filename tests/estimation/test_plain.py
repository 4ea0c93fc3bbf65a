"""plain-kf: the comparison baseline converges on a steady grade at 10 and 83 Hz (time in seconds), follows a
grade change, keeps its sigma honest on white noise of the size it assumes, and resets after a gap."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.config import CalibrationConfig, FilterConfig
from slope_daemon.estimation.factory import make_estimator
from slope_daemon.estimation.plain import ACCEL_SIGMA_MPS2, MAX_GAP_S, PlainKalmanEstimator
from slope_daemon.records import Estimate, Status
from slope_daemon.units import G_MPS2


def _drive(est: PlainKalmanEstimator, rate_hz: float, duration_s: float, slope_deg: float | None = None,
           seed: int = 1, t0: float = 0.0, noise: float = ACCEL_SIGMA_MPS2) -> list[tuple[float, Estimate]]:
    """Speed 10 + 0.3 sin(t) m/s and the accelerometer at ``rate_hz``; (true slope deg, estimate) per
    sample. ``slope_deg`` None: a grade that ramps from 0 to 5 deg between 10 and 15 s."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(duration_s * rate_hz)):
        t = k / rate_hz
        true = slope_deg if slope_deg is not None else float(np.clip(t - 10.0, 0.0, 5.0))
        est.on_speed(t0 + t, 10.0 + 0.3 * math.sin(t) + 0.05 * float(rng.standard_normal()))
        f = 0.3 * math.cos(t) + G_MPS2 * math.sin(math.radians(true)) + noise * float(rng.standard_normal())
        if est.on_accel(t0 + t, f):
            out.append((true, est.estimate(t0 + t)))
    return out


def test_the_factory_builds_it() -> None:
    est = make_estimator(FilterConfig(profile="plain-kf"), CalibrationConfig(accel_offset_mps2=1.0))
    assert isinstance(est, PlainKalmanEstimator) and est.profile == "plain-kf"


@pytest.mark.parametrize("rate_hz", [10.0, 83.0])
def test_steady_grade_at_either_rate(rate_hz: float) -> None:
    rows = _drive(PlainKalmanEstimator(), rate_hz, 60.0, slope_deg=3.0)
    late = [e for _true, e in rows[len(rows) // 4:]]
    assert all(e.status is Status.VALID for e in late)
    assert np.mean([e.slope_deg for e in late]) == pytest.approx(3.0, abs=0.3)
    assert 0.2 < late[-1].sigma_deg < 1.5


def test_converged_sigma_follows_the_rate_as_the_model_says() -> None:
    """Constants per second: a random-walk slope seen in white noise settles at P ~ sqrt(q_s dt r), so the
    sigma scales with dt^(1/4): 83 Hz against 10 Hz is 8.3^0.25 = 1.7 times smaller (not 8.3 or 1)."""
    s10 = _drive(PlainKalmanEstimator(), 10.0, 30.0, 0.0)[-1][1].sigma_deg
    s83 = _drive(PlainKalmanEstimator(), 83.0, 30.0, 0.0)[-1][1].sigma_deg
    assert 1.2 < s10 / s83 < 2.2


def test_follows_a_grade_change_with_an_honest_sigma() -> None:
    rows = _drive(PlainKalmanEstimator(), 50.0, 30.0)
    settled = [(true, e) for true, e in rows if e.t > 3.0]
    assert settled[-1][1].slope_deg == pytest.approx(5.0, abs=0.3)
    inside = np.mean([abs(e.slope_deg - true) <= 2 * e.sigma_deg for true, e in settled])
    assert inside > 0.9


def test_no_speed_no_estimate_and_a_gap_resets() -> None:
    est = PlainKalmanEstimator()
    assert not est.on_accel(0.0, 0.1)
    assert est.estimate(0.0).status is Status.INIT
    rows = _drive(est, 10.0, 10.0, 2.0)
    assert rows[-1][1].status is Status.VALID
    t_last = rows[-1][1].t
    after = _drive(est, 10.0, 0.5, 2.0, t0=t_last + MAX_GAP_S + 0.5)
    assert after[0][1].status is Status.INIT and after[0][1].reason == "converging"
    assert after[0][1].sigma_deg > 1.0


def test_absurd_input_never_gives_a_non_finite_estimate() -> None:
    est = PlainKalmanEstimator()
    est.on_speed(0.0, 5.0)
    for k, f in enumerate([1e308, -59.0, 59.0, math.nan, math.inf, 0.0, 59.0, -59.0] * 20):
        est.on_accel(0.01 * k, f)
        est.on_speed(0.01 * k, 140.0 if k % 2 else 0.0)
        e = est.estimate(0.01 * k)
        assert math.isfinite(e.slope_rad) and math.isfinite(e.sigma_rad)
        assert abs(e.slope_deg) <= 45.0
