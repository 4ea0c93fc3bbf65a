"""standstill: a speed that reads 0 for long enough and a quiet accelerometer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.estimation.standstill import A_STILL_MPS2, Standstill


def feed(still: Standstill, t0: float, n: int, z: np.ndarray | float, a: float = 0.0,
         period_s: float = 0.01) -> list[bool]:
    zs = np.broadcast_to(np.asarray(z, dtype=float), (n,))
    return [still.push(t0 + k * period_s, float(zs[k]), a) for k in range(n)]


def test_standing_needs_the_zero_reading_for_its_time_and_a_quiet_accelerometer() -> None:
    rng = np.random.default_rng(1)
    still = Standstill(window_s=0.5, quiet_var=0.02**2, min_s=0.3, period_s=0.01)
    assert feed(still, 0.0, 100, rng.normal(0.5, 0.005, 100)) == [False] * 100  # the speed reads more than 0
    still.reads_zero(1.0)
    still.reads_zero(1.2)  # the first zero reading counts
    got = feed(still, 1.0, 100, rng.normal(0.5, 0.005, 100))
    assert got.index(True) == 30 and all(got[30:])  # 0.3 s after the speed first read 0
    assert not still.push(2.0, 0.5, A_STILL_MPS2 * 1.01)  # the car pulls away: the estimate accelerates
    assert not still.push(2.0, 0.5, -A_STILL_MPS2 * 1.01)  # ... or it still brakes, smoothly
    assert still.push(2.0, 0.5, -A_STILL_MPS2 * 0.99)
    still.moving()
    assert math.isnan(still.t_zero) and still.quiet.count == 0 and not still.push(2.01, 0.5, 0.0)


def test_a_creeping_car_vibrates_and_does_not_stand_still() -> None:
    rng = np.random.default_rng(2)
    still = Standstill(window_s=0.5, quiet_var=0.02**2, min_s=0.3, period_s=0.01)
    still.reads_zero(0.0)
    assert not any(feed(still, 0.0, 300, rng.normal(0.5, 0.1, 300)))


@pytest.mark.parametrize("period_s", [0.01, 0.1])
def test_the_quiet_window_is_seconds_of_the_period(period_s: float) -> None:
    still = Standstill(window_s=0.5, quiet_var=0.02**2, min_s=0.3, period_s=0.01)
    still.resize(period_s)
    assert still.quiet.n == round(0.5 / period_s)


def test_off_is_never_standing() -> None:
    still = Standstill(window_s=0.5, quiet_var=-math.inf, min_s=0.3, period_s=0.01)
    still.reads_zero(0.0)
    assert not any(feed(still, 0.0, 200, 0.5))


def test_reset_forgets_the_stop() -> None:
    still = Standstill(window_s=0.5, quiet_var=0.02**2, min_s=0.3, period_s=0.01)
    still.reads_zero(0.0)
    assert feed(still, 0.0, 100, 0.5)[-1]  # standing
    still.reset()
    assert math.isnan(still.t_zero) and not still.standing and still.quiet.count == 0
    assert not still.push(1.01, 0.5, 0.0)  # the speed has not read 0 since
