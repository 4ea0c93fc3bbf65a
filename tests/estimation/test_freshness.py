"""freshness: one input's measured period and when it is stale."""

from __future__ import annotations

import math

import pytest

from slope_daemon.estimation.freshness import InputClock


def clock(nominal_s: float = 0.1, block: int = 4) -> InputClock:
    return InputClock(nominal_s, gap_s=1.0, memory=25, block=block, stale_min_s=0.1, stale_periods=2.5)


def test_stale_after_its_periods_of_the_last_good_sample_at_least_the_minimum() -> None:
    c = clock(0.1)
    assert c.stale_s == pytest.approx(0.25) and c.stale(0.0)  # nothing good yet
    c.t_good = 10.0
    assert not c.stale(10.25) and c.stale(10.2501)
    c.restale(0.01)  # a fast input: the minimum
    assert c.stale_s == 0.1 and c.stale(10.11)


def test_a_missing_sample_counts_only_when_newer_than_the_good_one_and_not_in_the_future() -> None:
    c = clock(0.1)
    c.t_good = 10.0
    c.t_missing = 10.05
    assert not c.stale(10.04) and c.stale(10.05)
    c.t_good = 10.1  # a good sample since
    assert not c.stale(10.1)
    c.t_missing = 3600.0  # stamped in another time base (a clock step): not in the future of now
    assert not c.stale(10.2)
    c.forget()
    assert c.t_good == c.t_missing == -math.inf and c.stale(10.2)


def test_the_period_is_measured_from_the_frames() -> None:
    c = clock(0.1, block=4)
    measured = [c.frames.frame(0.02 * k, float(k)) for k in range(41)]
    assert sum(measured) == 10 and c.period.period_s == pytest.approx(0.02, rel=0.05)
    c.restale(c.period.period_s)
    assert c.stale_s == 0.1
