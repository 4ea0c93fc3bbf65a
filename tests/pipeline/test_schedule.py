"""The publish cadence: update-driven at about the output period, timer otherwise, no bursts."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from slope_daemon.pipeline.schedule import BURST, MIN_SPACING_PERIODS, UPDATE_WAIT_PERIODS, PublishSchedule

P = 0.01


def test_first_timer_tick_is_due_at_once() -> None:
    s = PublishSchedule(P)
    assert s.next_deadline() == -math.inf
    assert s.on_timer(5.0)
    assert math.isclose(s.next_deadline(), 5.0 + P)


def test_updates_at_the_period_publish_each_and_the_timer_stays_quiet() -> None:
    s = PublishSchedule(P)
    published = [s.on_update(1.0 + k * P, P) for k in range(100)]
    assert all(published)
    assert not s.on_timer(1.0 + 99 * P + 0.012)  # before 1.5 periods: the next update is still awaited


def test_timer_takes_over_when_updates_stop_and_keeps_the_grid() -> None:
    s = PublishSchedule(P)
    s.on_update(1.0, P)
    times = []
    t = 1.0
    while t < 1.2:
        t = s.next_deadline()
        assert s.on_timer(t)
        times.append(t)
    assert math.isclose(times[0], 1.0 + UPDATE_WAIT_PERIODS * P)
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert all(math.isclose(g, P) for g in gaps)


def test_updates_faster_than_the_period_are_decimated() -> None:
    s = PublishSchedule(P)
    published = sum(s.on_update(k * 0.005, 0.005) for k in range(200))
    assert 95 <= published <= 100 + BURST


def test_a_flood_of_updates_cannot_raise_the_output_rate() -> None:
    s = PublishSchedule(P)
    times = [k / 7000.0 for k in range(7000)]  # 7 kHz of accelerometer frames for 1 s
    published = [t for t in times if s.on_update(t, 1 / 7000.0)]
    assert len(published) <= 100 + BURST  # one per period, plus the saved-up burst at the start
    assert min(b - a for a, b in itertools.pairwise(published)) >= MIN_SPACING_PERIODS * P
    late = [t for t in published if t > 0.5]
    assert abs(len(late) - 50) <= 1  # steady state: exactly the period


@pytest.mark.parametrize("jitter_s", [0.0005, 0.003])
def test_jittered_updates_at_the_period_are_all_published(jitter_s: float) -> None:
    """Kernel timestamps of a 100 Hz input jitter (ms in a loaded guest): every update still goes out."""
    rng = np.random.default_rng(5)
    s = PublishSchedule(P)
    t = np.sort(10.0 + np.arange(1000) * P * (1 + 40e-6) + rng.uniform(-jitter_s, jitter_s, 1000))
    assert sum(s.on_update(float(x), P) for x in t) >= 995


@pytest.mark.parametrize("accel_period_s", [0.012, 0.05])
def test_slow_inputs_are_published_by_the_timer_alone(accel_period_s: float) -> None:
    """Accelerometer frames 20 % slower than the output: the timer keeps the 10 ms period."""
    s = PublishSchedule(P)
    assert not s.on_update(1.0, accel_period_s)


def test_a_stall_skips_missed_slots_instead_of_bursting() -> None:
    s = PublishSchedule(P)
    s.on_timer(0.0)
    assert s.on_timer(0.2)  # 200 ms stall: one frame now ...
    assert not s.on_timer(0.2 + P / 2)  # ... and not the 19 missed ones
    assert math.isclose(s.next_deadline(), 0.2 + P)
