"""The one rule that cuts a log's time into segments, shared by ``replay`` and every offline tool.

A log's clock is not one line: SocketCAN stamps are wall-clock, so an NTP step (at boot, from the RTC's
time to the network's) moves it by anything from a second to years, back or forward, and a logger can
pause. Frame times are seen in the log's own order; a frame starts a new segment when its time is

* more than :data:`BACKWARD_JUMP_S` before the latest time of the current segment (a clock step back:
  less is jitter, kept in the segment and put in order there), or
* more than :data:`MAX_GAP_S` after it (a clock step forward or a silence: the estimator's own gap,
  after which speed, acceleration and the road under the car are unknown again).

Inside a segment the times are continuous (no hole longer than :data:`MAX_GAP_S`), so a tool that builds a
uniform grid per segment needs memory in proportion to the drive's real duration, the sum of the
segments' durations, and never to the span of the timestamps. The live pipeline
(:meth:`.core.Pipeline._see_time`) and ``replay`` step back at the same :data:`BACKWARD_JUMP_S`.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

BACKWARD_JUMP_S = 0.2  # frame time going back more than this is a clock jump, not jitter
MAX_GAP_S = 1.0  # frame time going forward more than this starts a new segment (estimation.model gap_s)


class ClockSegments:
    """The rule, one frame time at a time (constant work per frame): :meth:`see` says which segment a
    time belongs to; ``first_s`` and ``last_s`` hold each segment's earliest and latest time."""

    __slots__ = ("first_s", "index", "last_s", "latest_s", "steps_back")

    def __init__(self) -> None:
        self.index = -1  # the current segment (-1: no time seen yet)
        self.steps_back = 0  # segments started by a step back (the others: by a step forward or a silence)
        self.latest_s = -math.inf  # the latest time of the current segment
        self.first_s: array[float] = array("d")
        self.last_s: array[float] = array("d")

    def see(self, t: float) -> int:
        """The segment of a frame at ``t`` (a non-finite time belongs to the current one, or the first)."""
        if not math.isfinite(t):
            return max(self.index, 0)
        latest = self.latest_s
        if t > latest:
            if t - latest > MAX_GAP_S:  # also the very first time (latest = -inf)
                self._start(t)
            else:
                self.latest_s = self.last_s[self.index] = t
        elif t < latest - BACKWARD_JUMP_S:
            self.steps_back += 1
            self._start(t)
        elif t < self.first_s[self.index]:  # jitter back before the segment's first frame
            self.first_s[self.index] = t
        return max(self.index, 0)

    def _start(self, t: float) -> None:
        self.index += 1
        self.latest_s = t
        self.first_s.append(t)
        self.last_s.append(t)

    @property
    def durations_s(self) -> NDArray[np.float64]:
        """Each segment's duration (latest minus earliest time), s."""
        return np.asarray(self.last_s, dtype=np.float64) - np.asarray(self.first_s, dtype=np.float64)


def segment_ids(times_s: Iterable[float]) -> NDArray[np.int64]:
    """The segment of every time in ``times_s`` (in the log's order) by :class:`ClockSegments`."""
    seg = ClockSegments()
    return np.fromiter((seg.see(t) for t in times_s), dtype=np.int64)
