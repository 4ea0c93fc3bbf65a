"""The live daemon's bus life cycle: open, lose, retry, recover, switch on a reload.

A base of :class:`~slope_daemon.service.loop.Service`, which owns the state it declares: an interface
down, removed or absent is logged once per outage, reported in the systemd status and retried every
``retry_s``; a reload's bus that can never work (:class:`BusError`) keeps the old one.
"""

from __future__ import annotations

import logging
from typing import Protocol

import can

from slope_daemon.canio.bus import BusFactory
from slope_daemon.records import Fault
from slope_daemon.service.frameclock import FrameClock
from slope_daemon.service.reload import Runtime
from slope_daemon.service.status import StatusReporter
from slope_daemon.service.txhealth import TxHealth

log = logging.getLogger(__name__)


class BusCounts(Protocol):
    bus_opens: int
    bus_losses: int


class BusLink:
    bus: can.BusABC | None
    bus_problem: str | None  # why the bus does not work, during an outage
    runtime: Runtime | None
    stats: BusCounts
    clock: FrameClock
    retry_s: float
    _bus_factory: BusFactory
    _next_open: float
    _outage_since: float | None  # monotonic start of the current outage
    _status: StatusReporter
    tx: TxHealth

    def _open_bus(self, now: float) -> None:
        assert self.runtime is not None
        opts = self.runtime.bus
        try:
            self.bus = self._bus_factory(opts, self.runtime.filters())
        except (can.CanError, OSError) as exc:
            self._outage(now, f"{opts.channel} not available ({exc})")
            return
        self.stats.bus_opens += 1
        if self.runtime.pipeline.fault is Fault.BUS_OFF:
            # reopened after an outage (e.g. `ip link set can0 down/up`, which restarts the controller
            # without a restart error frame when restart-ms is not set): the bus-off is over
            self.runtime.pipeline.set_fault(None)

    def _lose_bus(self, why: str) -> None:
        channel = self.runtime.bus.channel if self.runtime is not None else "?"
        self.stats.bus_losses += 1
        self._close_bus()
        self._outage(self.clock.monotonic(), f"{channel} lost ({why})")

    def _outage(self, now: float, problem: str) -> None:
        """The bus cannot be used: retry in ``retry_s``; log and report once per outage."""
        self._next_open = now + self.retry_s
        self.bus_problem = f"{problem}; retrying every {self.retry_s:g} s"
        if self.runtime is not None and not self.runtime.bus.listen_only:
            self.tx.failed(now, problem, frame=False)  # nothing can be sent meanwhile
        if self._outage_since is None:
            self._outage_since = now
            log.warning("%s", self.bus_problem)
            self._status.next_tick = 0.0  # report at once

    def _recovered(self) -> None:
        """The bus works again (a frame came or went): end the outage."""
        if self._outage_since is not None:
            assert self.runtime is not None
            log.info("%s: bus working again after %.1f s", self.runtime.bus.channel,
                     self.clock.monotonic() - self._outage_since)
            self._outage_since = None
            self._status.next_tick = 0.0
        self.bus_problem = None

    def _close_bus(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError) as exc:
                log.warning("closing the bus failed: %s", exc)

    def _switch_bus(self, new: Runtime) -> None:
        """Open the reloaded configuration's bus. :class:`BusError` (it can never work): the old one stays;
        not available right now: the old one is closed and the new one retried like any outage."""
        bus: can.BusABC | None = None
        problem = ""
        try:
            bus = self._bus_factory(new.bus, new.filters())
        except (can.CanError, OSError) as exc:
            problem = f"{new.bus.channel} not available ({exc})"
        self._close_bus()
        self.bus = bus
        if bus is None:
            self._outage(self.clock.monotonic(), problem)
        else:
            self.stats.bus_opens += 1
