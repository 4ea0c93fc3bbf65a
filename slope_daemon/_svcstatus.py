"""systemd status for :mod:`slope_daemon.service`: ``STATUS=`` text and the watchdog ping."""

from __future__ import annotations

from typing import TYPE_CHECKING

from slope_daemon.pipeline.core import PipelineStats

STATUS_EVERY_S = 1.0  # systemd STATUS= refresh, s

if TYPE_CHECKING:
    from slope_daemon.service import Service


class StatusReporter:
    """``STATUS=`` text every second, ``WATCHDOG=1`` at half the watchdog interval, from the loop itself."""

    def __init__(self, svc: Service) -> None:
        self.svc = svc
        self.next_tick = 0.0
        self._next_ping = 0.0
        self._last_counts = (0, 0, 0, 0, 0)
        self._last_t = svc.clock.monotonic()

    def counts(self) -> str:
        s = self.svc.stats
        ps = self.svc.runtime.pipeline.stats if self.svc.runtime is not None else PipelineStats()
        return (f"in {s.frames_in} out {s.frames_out} tx-dropped {s.tx_dropped} tx-errors {s.tx_errors} "
                f"error-frames {ps.error_frames} bus-off {ps.bus_off} restarts {ps.restarts}")

    def text(self, rates: str = "") -> str:
        svc = self.svc
        rt = svc.runtime
        where = "" if rt is None else f"{rt.bus.channel}{' listen-only' if rt.bus.listen_only else ''}: "
        if svc.bus_problem is not None:
            state = svc.bus_problem
        elif svc.last is None:
            state = f"{where}running, nothing published yet"
        else:
            state = f"{where}{svc.last.status.word}" + (f" ({svc.last.reason})" if svc.last.reason else "")
        return "; ".join(x for x in (state, rates, self.counts()) if x)

    def tick(self, now: float) -> None:
        n = self.svc.notifier
        interval = n.watchdog_interval_s
        if interval is not None and now >= self._next_ping:
            n.watchdog()
            self._next_ping = now + interval
        if now < self.next_tick:
            return
        self.next_tick = now + STATUS_EVERY_S
        if not n.enabled:
            return
        s = self.svc.stats
        ps = self.svc.runtime.pipeline.stats if self.svc.runtime is not None else PipelineStats()
        counts = (s.frames_in, ps.samples["accel"], ps.samples["speed"], s.frames_out, s.tx_dropped)
        dt = max(now - self._last_t, 1e-3)
        r = [(a - b) / dt for a, b in zip(counts, self._last_counts, strict=True)]
        self._last_counts, self._last_t = counts, now
        n.status(self.text(f"accel {r[1]:.0f}/s speed {r[2]:.0f}/s out {r[3]:.0f}/s"))
