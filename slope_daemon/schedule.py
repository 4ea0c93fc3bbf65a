"""When to publish: right after an accelerometer update, or on a timer that keeps the period.

When accelerometer samples arrive at about the output period (at most 1.25 periods apart), each update
is published at once, so the frame carries the freshest data, but never ahead of a nominal slot grid one
period apart (an update up to a quarter period early takes the slot): a flood of accelerometer frames
cannot raise the output rate above one frame per period. If no update arrives within 1.5 periods of the
last frame, the timer publishes and keeps the period until updates return. Slower inputs are published on
the timer alone. Missed timer slots (a stalled process) are skipped, never sent in a burst.
Pure: time comes in as arguments (frame time base).
"""

from __future__ import annotations

import math


class PublishSchedule:
    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.last_pub = -math.inf
        self._slot = -math.inf  # the next nominal publish time of the update-driven grid
        self._timer_mode = True

    def on_update(self, t: float, accel_period_s: float) -> bool:
        """An accelerometer update happened at ``t``: publish it now?"""
        p = self.period_s
        if accel_period_s > 1.25 * p or t < self._slot - 0.25 * p:
            return False
        self._slot = t + p if self._slot == -math.inf else max(self._slot + p, t + 0.75 * p)
        self.last_pub = t
        self._timer_mode = False
        return True

    def next_deadline(self) -> float:
        """Time of the next timer publish; ``-inf`` before the first one (due at once)."""
        return self.last_pub + (1.0 if self._timer_mode else 1.5) * self.period_s

    def on_timer(self, t: float) -> bool:
        """Timer tick at ``t``: publish now? (skips missed slots after a stall)"""
        deadline = self.next_deadline()
        if t < deadline:
            return False
        self.last_pub = deadline if t - deadline < self.period_s else t  # -inf: first tick
        self._slot = self.last_pub + self.period_s
        self._timer_mode = True
        return True

    def rebase(self, delta_s: float) -> None:
        self.last_pub += delta_s
        self._slot += delta_s
