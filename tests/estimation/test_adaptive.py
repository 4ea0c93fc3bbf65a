"""adaptive: the paper's R(k) rule (eq. 8-9), the vibration-level R, the CUSUM manoeuvre detector and the
bump ringing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.estimation.adaptive import BumpRinging, ManeuverDetector, PaperAdaptiveR, VibrationNoise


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


def test_vibration_noise_follows_the_noise_level_and_ignores_kicks() -> None:
    rng = np.random.default_rng(4)
    vib = VibrationNoise(var0=0.03**2, beta=0.01, scale=3.0, floor=1e-4)
    t = np.arange(3000) * 0.01
    signal = 9.81 * 0.05 + 0.5 * np.sin(t)  # smooth: slope plus driving
    for sigma in (0.02, 0.15):
        rs = [vib.push(float(z)) for z in signal + sigma * rng.standard_normal(len(t))]
        assert np.mean(rs[-1000:]) == pytest.approx(3.0 * sigma**2 + 1e-4, rel=0.1)
    before = vib.r
    vib.push(vib._prev + 8.0)  # a kick is not vibration
    assert vib.r == before
    vib.push(0.0, hold=True)
    assert vib.r == before
    vib.reset()
    assert vib.r == pytest.approx(3.0 * 0.03**2 + 1e-4)


def test_cusum_trips_on_biased_innovations_only() -> None:
    rng = np.random.default_rng(5)
    det = ManeuverDetector(drift=0.5, threshold=8.0)
    white = [det.push(float(e)) for e in rng.standard_normal(10000)]
    assert sum(white) <= 2  # essentially never on white, unit-variance innovations
    det.reset()
    biased = [det.push(float(e) - 1.5) for e in rng.standard_normal(50)]
    assert any(biased[:15])  # a 1.5-sigma bias trips within a few samples
    assert not det.push(math.nan)


def test_bump_ringing_decays_from_the_kick_and_holds_for_its_time() -> None:
    bumps = BumpRinging(hold_s=1.5, tau_s=1.0, reopen_s=0.3, degraded_s=0.03, period_s=0.01)
    assert not bumps.holding(0.0) and not bumps.degraded(0.0)
    bumps.kicked(10.0, kick_var=4.0, ring=0.0)
    assert bumps.holding(10.0) and bumps.holding(11.49) and not bumps.holding(11.5)
    assert bumps.ring(10.0) == 4.0
    assert bumps.ring(11.0) == pytest.approx(4.0 * math.exp(-1.0))
    bumps.passed(outlier=False)  # the next sample fits: the count restarts, the hold goes on
    assert bumps.rejects == 0 and bumps.degraded(11.0) and not bumps.degraded(11.6)
    # a smaller kick within the ringing keeps the ringing's variance, and the hold restarts from it
    bumps.kicked(11.0, kick_var=0.5, ring=bumps.ring(11.0))
    assert bumps.kick_var == pytest.approx(4.0 * math.exp(-1.0)) and bumps.t_bump == 11.0
    bumps.kicked(11.01, kick_var=9.0, ring=bumps.ring(11.01))  # a bigger one: a new kick
    assert bumps.kick_var == 9.0


@pytest.mark.parametrize(("period_s", "max_rejects", "degraded"), [(0.01, 30, 3), (0.1, 3, 1), (0.02, 15, 2)])
def test_bump_ringing_re_opens_after_its_time_in_samples_of_the_period(period_s: float, max_rejects: int,
                                                                       degraded: int) -> None:
    """Rejections or outliers in a row for longer than reopen_s re-open the gate once, whatever the rate."""
    bumps = BumpRinging(hold_s=1.5, tau_s=1.0, reopen_s=0.3, degraded_s=0.03, period_s=period_s)
    assert (bumps.max_rejects, bumps.rejects_degraded) == (max_rejects, degraded)
    t, opened = 0.0, []
    for k in range(2 * max_rejects + 2):
        t = k * period_s
        if k % 2:
            bumps.kicked(t, 1.0, bumps.ring(t) if bumps.holding(t) else 0.0)
        else:
            bumps.passed(outlier=True)  # passed only thanks to the ringing: still an outlier
        if k + 1 >= degraded:
            assert bumps.degraded(t)
        if bumps.reopen():
            opened.append(k)
    assert opened == [max_rejects, 2 * max_rejects + 1]
    bumps.reset()
    assert (bumps.rejects, bumps.t_bump, bumps.kick_var) == (0, -math.inf, 0.0) and not bumps.degraded(t)


def test_outliers_alone_make_it_degraded_from_their_count_on() -> None:
    """Outliers in a row (no kick, so no hold) are DEGRADED "accel rejected" from rejects_degraded on."""
    bumps = BumpRinging(hold_s=1.5, tau_s=1.0, reopen_s=0.3, degraded_s=0.03, period_s=0.01)
    assert bumps.rejects_degraded == 3
    states = []
    for _ in range(4):
        bumps.passed(outlier=True)
        states.append(bumps.degraded(0.0))
    assert states == [False, False, True, True]
    bumps.passed(outlier=False)
    assert not bumps.degraded(0.0)
