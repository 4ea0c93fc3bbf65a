"""prefilter: eq. 5 low-pass, the O(1) rolling variance against np.var, the pitch model, the measured
resolution of a quantised input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.estimation.prefilter import (
    FramePeriod,
    LowPass,
    PitchModel,
    Resolution,
    RollingVariance,
    SamplePeriod,
    samples_in,
)


def test_lowpass_is_eq5() -> None:
    lp = LowPass(0.2)
    xs = [1.0, 3.0, -2.0, 5.0]
    y = xs[0]
    assert lp.step(xs[0]) == y  # the first sample initialises
    for x in xs[1:]:
        y = 0.2 * x + 0.8 * y  # a_k = alpha a_raw + (1 - alpha) a_{k-1}
        assert lp.step(x) == pytest.approx(y, abs=1e-15)


def test_lowpass_holds_on_nonfinite_and_rejects_bad_alpha() -> None:
    lp = LowPass(0.5)
    lp.step(2.0)
    assert lp.step(math.nan) == 2.0
    assert lp.step(math.inf) == 2.0
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="alpha"):
            LowPass(bad)


@pytest.mark.parametrize("n", [1, 2, 7, 100])
def test_rolling_variance_matches_np_var_growing_then_sliding(n: int) -> None:
    rng = np.random.default_rng(1)
    xs = rng.normal(0.0, 1.0, 5 * n + 3)
    rv = RollingVariance(n)
    for k, x in enumerate(xs):
        got = rv.push(float(x))
        window = xs[max(0, k + 1 - n): k + 1]  # all samples while k <= n, the last n after
        assert got == pytest.approx(float(np.var(window)), abs=1e-9)


def test_rolling_variance_long_run_with_large_offset() -> None:
    """1e6 samples of 30 m/s +- 1 cm/s with slow drifts and a step: the error stays far below 1e-9."""
    rng = np.random.default_rng(2)
    n = 100
    m = 1_000_000
    xs = 30.0 + 0.01 * rng.standard_normal(m) + 0.5 * np.sin(np.arange(m) / 5000.0)
    xs[m // 2:] += 1000.0  # a large jump half-way
    rv = RollingVariance(n)
    worst = 0.0
    push = rv.push
    check = set(range(n, m, 997)) | {m - 1}
    for k, x in enumerate(xs.tolist()):
        v = push(x)
        if k in check:
            worst = max(worst, abs(v - float(np.var(xs[k + 1 - n: k + 1]))))
    assert worst < 1e-9


def test_rolling_variance_ignores_nonfinite_and_constant_is_zero() -> None:
    rv = RollingVariance(10)
    for _ in range(50):
        assert rv.push(12.34) == pytest.approx(0.0, abs=1e-18)
    assert rv.push(math.nan) == pytest.approx(0.0, abs=1e-18)
    assert rv.count == 10
    with pytest.raises(ValueError, match="window"):
        RollingVariance(0)


def test_pitch_model_settles_at_gain_times_accel() -> None:
    pm = PitchModel(0.005, 1.5, 0.35)
    for _ in range(1000):  # 10 s at 100 Hz of 2 m/s^2
        th = pm.step(0.01, 2.0)
    assert th == pytest.approx(0.01, rel=1e-6)
    static = PitchModel(0.005, 0.0, 0.0)
    assert static.step(0.01, -3.0) == pytest.approx(-0.015)


def test_pitch_model_rings_like_a_damped_oscillator() -> None:
    """Step response overshoot of a 2nd-order system: exp(-pi zeta / sqrt(1 - zeta^2))."""
    zeta = 0.3
    pm = PitchModel(1.0, 1.5, zeta)
    ys = [pm.step(0.001, 1.0) for _ in range(5000)]
    expected = math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta))
    assert max(ys) - 1.0 == pytest.approx(expected, abs=0.01)
    pm.step(10.0, 1.0)  # a huge dt is clamped, stays finite
    assert math.isfinite(pm.theta)


def test_pitch_model_step_is_semi_implicit_euler_with_a_clamped_step() -> None:
    pm = PitchModel(0.004, 1.3, 0.45)
    theta = rate = 0.0
    w = 2.0 * math.pi * 1.3
    for k in range(200):
        a, dt = math.sin(0.1 * k), 0.01 + 0.002 * math.cos(k)
        rate += dt * (w * w * (0.004 * a - theta) - 2.0 * 0.45 * w * rate)  # rate first ...
        theta += dt * rate  # ... then the pitch with the new rate
        assert pm.step(dt, a) == pytest.approx(theta, rel=1e-12, abs=1e-18)
    long, clamped = PitchModel(1.0, 1.5, 0.3), PitchModel(1.0, 1.5, 0.3)
    assert long.step(10.0, 1.0) == clamped.step(0.05, 1.0)  # a gap is one 50 ms step
    assert long.step(-1.0, 5.0) == long.theta == clamped.theta  # time going back: no step


def test_rolling_variance_resize_keeps_or_empties_the_window() -> None:
    rv = RollingVariance(4)
    for x in (1.0, 2.0, 3.0, 4.0):
        rv.push(x)
    rv.resize(4)  # same length: kept
    assert rv.count == 4 and rv.var == pytest.approx(1.25)
    rv.resize(2)  # new length: empty, then a 2-sample window
    assert rv.count == 0 and rv.n == 2
    for x in (10.0, 1.0, 3.0):
        rv.push(x)
    assert rv.var == pytest.approx(1.0)
    with pytest.raises(ValueError, match="window"):
        rv.resize(0)


def test_sample_period_is_the_blocks_mean_interval_and_odd_blocks_move_it_little() -> None:
    sp = SamplePeriod(0.01, 1.0, memory=10)
    assert sp.period_s == 0.01  # nominal until the first block
    assert sp.push_block(2.0, 20) == pytest.approx(0.1)  # the first block sets it
    assert sp.push_block(-0.5, 20) == pytest.approx(0.1)  # time went back: ignored
    assert sp.push_block(40.0, 20) == pytest.approx(0.1)  # a mean interval beyond 1 s: a gap, ignored
    assert sp.push_block(0.4, 20) == pytest.approx(0.1 - 0.05 / 2)  # 5x off: moves it by half/n at most
    for _ in range(200):  # a real change of rate is followed
        sp.push_block(0.4, 20)
    assert sp.period_s == pytest.approx(0.02, rel=1e-6)
    sp.reset()
    assert sp.period_s == 0.01


def test_sample_period_starts_over_at_a_new_rate_after_three_far_blocks() -> None:
    sp = SamplePeriod(0.01, 1.0)
    for _ in range(30):
        sp.push_block(0.2, 20)  # 100 Hz, well established
    sp.push_block(1.0, 20)
    sp.push_block(1.0, 20)  # two blocks at 20 Hz: odd blocks, moved a little ...
    assert 0.01 < sp.period_s < 0.012
    sp.push_block(0.2, 20)  # ... and one back at the rate: the count starts again
    sp.push_block(1.0, 20)
    sp.push_block(1.0, 20)
    assert sp.period_s < 0.012
    sp.push_block(1.0, 20)  # the third in a row: a new rate, taken at once
    assert sp.period_s == pytest.approx(0.05)
    sp.push_block(0.1, 20)
    sp.push_block(10.0, 20)  # far on both sides: no new rate (the young estimate moves, but not to 5 ms)
    sp.push_block(0.1, 20)
    assert sp.period_s > 0.03


@pytest.mark.parametrize("step_kmh", [0.01, 1.0 / 32.0, 0.5])
def test_resolution_is_the_smallest_step_of_a_quantised_signal(step_kmh: float) -> None:
    step = step_kmh / 3.6
    rng = np.random.default_rng(2)
    v = np.round((10.0 + np.cumsum(rng.normal(0.0, 0.02, 2000))) / step) * step  # a wandering speed, m/s
    res = Resolution()
    assert res.push(float(v[0])) == 0.0  # nothing seen yet: no quantisation known
    for x in v[1:]:
        var = res.push(float(x))
    assert res.step == pytest.approx(step, rel=1e-6)
    assert var == pytest.approx(step**2 / 12.0, rel=1e-5)


def test_resolution_of_a_continuous_signal_is_about_nothing_and_equal_readings_are_no_step() -> None:
    res = Resolution()
    for x in (5.0, 5.0, 5.0, 5.3, 5.3):
        res.push(x)
    assert res.step == pytest.approx(0.3)
    for x in np.linspace(5.0, 6.0, 1001) + 1e-7 * np.sin(np.arange(1001)):
        var = res.push(float(x))
    assert var < 1e-6 / 12.0


def test_frame_period_counts_each_frame_once_per_block() -> None:
    fp = FramePeriod(SamplePeriod(0.5, 1.0), 4)
    ended = [fp.frame(0.1 * k, float(k)) for k in range(9)]  # the first frame starts the first block
    assert ended == [False, False, False, False, True, False, False, False, True]
    assert fp.period.period_s == pytest.approx(0.1)
    fp.reset()
    assert fp.period.period_s == 0.5
    for k in range(40):  # every frame twice (same stamp, same value): the same frame, not half the period
        fp.frame(0.02 * k, 1.0)
        fp.frame(0.02 * k, 1.0)
    assert fp.period.period_s == pytest.approx(0.02)
    fp.reset()
    for k in range(40):  # stamped in pairs with their own values (intervals 0 and 2T): they give T
        t = 0.01 * (k - k % 2)
        fp.frame(t, float(k))
    assert fp.period.period_s == pytest.approx(0.01, rel=0.05)
    fp.reset()
    for k in range(40):  # flagged frames (no value) count: they are frames of the stream
        fp.frame(0.01 * k)
    assert fp.period.period_s == pytest.approx(0.01)


@pytest.mark.parametrize(("window_s", "period_s", "n"),
                         [(0.5, 0.01, 50), (0.5, 0.1, 5), (0.3, 0.02, 15), (0.03, 0.1, 1), (0.0, 0.01, 1),
                          (0.025, 0.01, 3), (0.015, 0.01, 2)])
def test_a_window_in_seconds_is_a_count_of_samples_rounded_half_up(window_s: float, period_s: float,
                                                                   n: int) -> None:
    assert samples_in(window_s, period_s) == n
