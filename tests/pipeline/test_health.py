"""Input periods, timeouts and stuck detection."""

from __future__ import annotations

import numpy as np
import pytest

from slope_daemon.pipeline.health import (
    ACCEL_STUCK_S,
    NOMINAL_SPEED_PERIOD_S,
    SPEED_STUCK_S,
    InputMonitor,
    StuckDetector,
    repeats_for,
)
from slope_daemon.records import Kind


def test_period_is_learned_despite_jitter_and_lost_frames() -> None:
    rng = np.random.default_rng(3)
    mon = InputMonitor(Kind.ACCEL, None, 10)
    t = 100.0
    for _ in range(2000):
        t += 0.02 * (2 if rng.random() < 0.05 else 1) + rng.normal(0, 0.001)
        mon.on_sample(t, 0.0)
    assert abs(mon.period_s - 0.02) < 0.002


def test_timeout_frame_leaves_within_ten_periods() -> None:
    mon = InputMonitor(Kind.ACCEL, 0.01, 10)
    mon.on_sample(1.0, 0.0)
    assert not mon.timed_out(1.0 + 0.085, 0.01)
    assert mon.timed_out(1.0 + 0.0905, 0.01)  # the frame after this one would be later than 100 ms


def test_accel_stuck_while_speed_changes() -> None:
    det = StuckDetector()
    for k in range(100):
        det.on_speed(10.0 + 0.05 * k, 0.01)
        det.on_accel(k * 0.01, 0.42, 0.0, 0.01)
    assert det.accel_stuck


def test_constant_accel_at_standstill_is_not_stuck() -> None:
    det = StuckDetector()
    for k in range(300):
        det.on_speed(0.0, 0.01)
        det.on_accel(k * 0.01, 0.69, 0.69, 0.01)
    assert not det.accel_stuck and not det.speed_stuck


def test_speed_stuck_while_accelerating() -> None:
    det = StuckDetector()
    for k in range(400):
        if k % 2 == 0:
            det.on_speed(12.5, 0.02)
        det.on_accel(k * 0.01, 1.0, 0.0, 0.01)
    assert det.speed_stuck


def test_an_output_slower_than_the_inputs_does_not_time_them_out() -> None:
    mon = InputMonitor(Kind.ACCEL, 0.01, 10)
    mon.on_sample(1.0, 0.0)
    assert not mon.timed_out(1.005, 0.2)  # [output] period_ms = 200 against 10 ms frames
    assert mon.timed_out(1.0 + 0.095, 0.2)


def test_stuck_durations_are_the_tuned_repeats_at_the_example_vehicles_rates() -> None:
    assert repeats_for(ACCEL_STUCK_S, 0.01) == 50  # 100 Hz accelerometer
    assert repeats_for(SPEED_STUCK_S, NOMINAL_SPEED_PERIOD_S) == 10  # 50 Hz speed


@pytest.mark.parametrize("period_s", [0.01, 0.1])
def test_accel_stuck_takes_the_same_time_at_another_rate(period_s: float) -> None:
    det = StuckDetector()
    n = round(ACCEL_STUCK_S / period_s)
    for k in range(n + 1):  # the first sample and n repeats of it
        det.on_speed(10.0 + 5.0 * k / n, 0.02)
        det.on_accel(k * period_s, 0.42, 0.0, period_s)
        assert det.accel_stuck == (k == n), k


@pytest.mark.parametrize("period_s", [0.02, 0.1])
def test_speed_stuck_takes_the_same_time_at_another_rate(period_s: float) -> None:
    det = StuckDetector()
    n = round(SPEED_STUCK_S / period_s)
    det.on_accel(0.0, 20.0, 0.0, 0.01)
    for k in range(n + 1):
        det.on_speed(12.5, period_s)
        det.on_accel((k + 1) * period_s, 20.0, 0.0, 0.01)  # 20 m/s^2 integrates past dv_mps within one period
        assert det.speed_stuck == (k == n), k
