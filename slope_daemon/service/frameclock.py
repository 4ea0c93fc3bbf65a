"""Map the process's monotonic clock onto the frames' time base.

SocketCAN stamps frames with wall-clock time (which NTP may step), while the service waits with
``time.monotonic()``. Each received frame gives a sample ``offset = frame_time - monotonic_at_receipt``;
receipt is never earlier than the stamp, so the freshest frames give the largest (truest) samples and a
backlog read after a stall gives too small ones. The offset used is therefore the *maximum* sample of the
last ``window_s`` seconds (monotonic):

- a backlog after a CPU stall does not pull the clock back (the frames before the stall are in the window),
  so old frames are recognised as old and not published;
- a forward clock step is followed at the next frame; a backward step after ``window_s``, or at once when
  the caller says so (:meth:`FrameClock.follow_step`, when the pipeline saw frame time go back).

Before the first frame the offset is ``time.time() - time.monotonic()``, right for SocketCAN and for
python-can's ``virtual`` bus.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable


class FrameClock:
    def __init__(self, window_s: float = 1.0, monotonic: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time) -> None:
        self.window_s = window_s  # how long an offset sample counts, s (monotonic)
        self.monotonic = monotonic
        self.offset_s = wall() - monotonic()  # frame time - monotonic time, s
        self._samples: deque[tuple[float, float]] = deque()  # (monotonic, offset), offsets decreasing

    def now(self) -> float:
        """The present time in the frame time base, s."""
        return self.monotonic() + self.offset_s

    def to_monotonic(self, t_frame_s: float) -> float:
        return t_frame_s - self.offset_s

    def follow_step(self, t_frame_s: float, mono_s: float) -> None:
        """The frame clock stepped (the pipeline saw frame time go back): forget the older samples."""
        self._samples.clear()
        self.offset_s = t_frame_s - mono_s
        self._samples.append((mono_s, self.offset_s))

    def on_frame(self, t_frame_s: float, mono_s: float) -> None:
        """A frame stamped ``t_frame_s`` (frame time base) was received at monotonic ``mono_s``."""
        new = t_frame_s - mono_s
        if not math.isfinite(new):
            return
        samples = self._samples
        while samples and samples[-1][1] <= new:  # keep a decreasing run: the front is the window max
            samples.pop()
        samples.append((mono_s, new))
        while samples[0][0] < mono_s - self.window_s:
            samples.popleft()
        self.offset_s = samples[0][1]
