"""When to publish: right after an accelerometer update, or on a timer that keeps the period.

When accelerometer samples arrive at about the output period (at most 1.1 periods apart), each update
is published at once, so the frame carries the freshest data. A token bucket (one token per period, at
most :data:`BURST` saved up) and a minimum spacing of :data:`MIN_SPACING_PERIODS` keep the output rate
at one frame per period on average however the updates jitter, and a flood of accelerometer frames cannot
raise it. If no update arrives within :data:`UPDATE_WAIT_PERIODS` of the last frame, the timer publishes
and keeps the period until updates return. Slower inputs are published on the timer alone. Missed timer
slots (a stalled process) are skipped, never sent in a burst. Pure: time comes in as arguments (frame time
base).
"""

from __future__ import annotations

import math

BURST = 3.0  # tokens: how much jitter (in periods) the update-driven publishing absorbs
UPDATE_DRIVEN_MAX = 1.1  # accelerometer periods up to this many output periods are published on update
# The spacings below are in output periods (multiples of ``period_s``), not seconds: they scale with the
# configured period.
MIN_SPACING_PERIODS = 0.3  # no update-driven frame closer than this to the last frame: a late update and
# the on-time one after it are not sent back to back, while an update up to 0.7 periods early goes out at once
UPDATE_WAIT_PERIODS = 1.5  # after an update-driven frame the timer waits this long for the next update:
# half a period of lateness is jitter; a lost accelerometer frame delays the output by half a period, not one
TIMER_PERIODS = 1.0  # in timer mode a frame every period


class PublishSchedule:
    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.last_pub = -math.inf
        self._tokens = BURST
        self._t_tokens = -math.inf  # when the bucket was last filled up to
        self._timer_mode = True

    def _refill(self, t: float) -> None:
        if t > self._t_tokens:
            self._tokens = min(BURST, self._tokens + (t - self._t_tokens) / self.period_s)
            self._t_tokens = t

    def on_update(self, t: float, accel_period_s: float) -> bool:
        """An accelerometer update happened at ``t``: publish it now?"""
        p = self.period_s
        if accel_period_s > UPDATE_DRIVEN_MAX * p or t - self.last_pub < MIN_SPACING_PERIODS * p:
            return False
        self._refill(t)
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        self.last_pub = t
        self._timer_mode = False
        return True

    def next_deadline(self) -> float:
        """Time of the next timer publish; ``-inf`` before the first one (due at once)."""
        return self.last_pub + (TIMER_PERIODS if self._timer_mode else UPDATE_WAIT_PERIODS) * self.period_s

    def on_timer(self, t: float) -> bool:
        """Timer tick at ``t``: publish now? (skips missed slots after a stall)"""
        deadline = self.next_deadline()
        if not t >= deadline:  # also False for a NaN t
            return False
        self._refill(t)
        self._tokens = max(0.0, self._tokens - 1.0)
        self.last_pub = deadline if t - deadline < self.period_s else t  # -inf: first tick
        self._timer_mode = True
        return True

    def rebase(self, delta_s: float) -> None:
        self.last_pub += delta_s
        self._t_tokens += delta_s
