"""One input's frames and freshness for the ``default`` estimator (:class:`InputClock`).

Each input (speed, accelerometer) has its frames counted into a measured period
(:class:`.prefilter.FramePeriod`), and its last good sample and last missing one (a flagged or implausible
frame) remembered. The input is
stale after ``stale_periods`` of its period, at least ``stale_min_s`` (a 10 Hz input is 0.1 s old at each
frame): the estimator's status is then DEGRADED "speed missing" or "accel missing".
"""

from __future__ import annotations

import math

from slope_daemon.estimation.prefilter import FramePeriod, SamplePeriod


class InputClock:
    """One input's measured period (:attr:`period`) and freshness; see the module docstring."""

    __slots__ = ("frames", "period", "stale_min_s", "stale_periods", "stale_s", "t_good", "t_missing")

    def __init__(self, nominal_s: float, gap_s: float, memory: int, block: int, stale_min_s: float,
                 stale_periods: float) -> None:
        self.frames = FramePeriod(SamplePeriod(nominal_s, gap_s, memory), block)
        self.period = self.frames.period  # the measured period (the nominal one until measured)
        self.stale_min_s = stale_min_s
        self.stale_periods = stale_periods
        self.restale(nominal_s)
        self.forget()

    def restale(self, period_s: float) -> None:
        """The input is stale after ``stale_periods`` of ``period_s`` (at least ``stale_min_s``)."""
        self.stale_s = max(self.stale_min_s, self.stale_periods * period_s)

    def forget(self) -> None:
        """No good and no missing sample yet (start-up, a reset)."""
        self.t_good = -math.inf  # the last good sample, s
        self.t_missing = -math.inf  # the last missing one, s

    def stale(self, t_s: float) -> bool:
        """Whether the input is stale at ``t_s``: its last good sample too old, or a missing one newer than it
        and not in the future (after a clock step back, a flag stamped in the old time base must not hold
        the status for an hour)."""
        return t_s - self.t_good > self.stale_s or self.t_good < self.t_missing <= t_s
