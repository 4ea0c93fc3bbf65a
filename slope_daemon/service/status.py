"""systemd status of the live daemon: the ``STATUS=`` text once a second and the watchdog ping.

The reporter reads the loop through one callable that returns a :class:`Snapshot` when a status is due: it
needs nothing of the loop's class (the loop imports this module, not the other way round).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from slope_daemon.records import Estimate
from slope_daemon.service.sdnotify import SdNotifier

STATUS_EVERY_S = 1.0  # systemd STATUS= refresh, s
MIN_RATE_SPAN_S = 1e-3  # rates are counted over at least this span, s


@dataclass(frozen=True, slots=True)
class Snapshot:
    """What the status shows, read from the loop at one moment."""

    where: str  # "can0: ", "can0 listen-only: ", or "" before the first build
    problem: str | None  # why the bus does not work, during an outage
    last: Estimate | None  # the latest published estimate
    frames_in: int
    frames_out: int
    tx_dropped: int
    tx_errors: int
    error_frames: int
    bus_off: int
    restarts: int
    accel_samples: int
    speed_samples: int


class StatusReporter:
    """``STATUS=`` text every :data:`STATUS_EVERY_S`, ``WATCHDOG=1`` at the notifier's watchdog interval,
    both from the loop itself (so a stuck loop stops the pings). Times are the loop's monotonic clock, s."""

    def __init__(self, notifier: SdNotifier, snapshot: Callable[[], Snapshot], now_s: float) -> None:
        self.notifier = notifier
        self.snapshot = snapshot
        self.next_tick = 0.0
        self._next_ping = 0.0
        self._last_counts = (0, 0, 0, 0)
        self._last_t = now_s

    def counts(self, snap: Snapshot | None = None) -> str:
        s = self.snapshot() if snap is None else snap
        return (f"in {s.frames_in} out {s.frames_out} tx-dropped {s.tx_dropped} tx-errors {s.tx_errors} "
                f"error-frames {s.error_frames} bus-off {s.bus_off} restarts {s.restarts}")

    def text(self, rates: str = "", snap: Snapshot | None = None) -> str:
        s = self.snapshot() if snap is None else snap
        if s.problem is not None:
            state = s.problem
        elif s.last is None:
            state = f"{s.where}running, nothing published yet"
        else:
            state = f"{s.where}{s.last.status.word}" + (f" ({s.last.reason})" if s.last.reason else "")
        return "; ".join(x for x in (state, rates, self.counts(s)) if x)

    def tick(self, now: float) -> None:
        n = self.notifier
        interval = n.watchdog_interval_s
        if interval is not None and now >= self._next_ping:
            n.watchdog()
            self._next_ping = now + interval
        if now < self.next_tick:
            return
        self.next_tick = now + STATUS_EVERY_S
        if not n.enabled:
            return
        s = self.snapshot()
        counts = (s.frames_in, s.accel_samples, s.speed_samples, s.frames_out)
        dt = max(now - self._last_t, MIN_RATE_SPAN_S)
        r = [(a - b) / dt for a, b in zip(counts, self._last_counts, strict=True)]
        self._last_counts, self._last_t = counts, now
        n.status(self.text(f"accel {r[1]:.0f}/s speed {r[2]:.0f}/s out {r[3]:.0f}/s", s))
