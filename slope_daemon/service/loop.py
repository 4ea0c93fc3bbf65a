"""The live daemon: CAN frames in, ROAD_SLOPE frames out, on python-can (SocketCAN by default).

One thread, one loop: ``recv`` waits at most until the pipeline's next publishing deadline (monotonic
deadlines, frame timestamps for the data, see :mod:`.frameclock`); every received data frame goes
to :meth:`Pipeline.on_message`, which says when an update-driven publish is due and when the frames' clock
stepped; the timer publishes otherwise. Error frames go through the bus adapter to ``on_bus_event``.
The pipeline decides *what* is due; this module drives it and keeps the process alive:

- transmit queue full (ENOBUFS): the frame is dropped and counted, never retried or waited for;
- interface down, removed or absent: logged once, reported in the systemd status, retried every second;
  ``READY=1`` goes out after the first attempt to open it, successful or not (a missing interface is then
  reported in ``STATUS=`` rather than failing the start and looping through restarts);
- SIGTERM/SIGINT: ``STOPPING=1``, exit 0, within 0.1 s (the longest wait for a frame), within 0.5 s during a
  bus outage (the longest wait without a bus); SIGHUP: rebuild config and DBC, keep the old ones when the new
  are invalid;
- anything else raised in the loop is a bug: it propagates (:func:`slope_daemon.service.daemon.serve` logs it
  and returns exit code 1).

The present comes from one injected monotonic clock (``Service(clock=...)``), so tests drive time without
sleeping; the only waits are ``bus.recv(timeout)`` and, without a bus, ``idle(timeout)``.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

import can

from slope_daemon.canio.bus import (
    BusFactory,
    BusOptions,
    bus_event,
    input_filters,
    is_link_error,
    is_queue_full,
    open_bus,
)
from slope_daemon.canio.encode import Encoder
from slope_daemon.errors import OutputError, SlopeError
from slope_daemon.pipeline.core import Pipeline, PipelineStats
from slope_daemon.records import Estimate, Fault, csv_row
from slope_daemon.service.frameclock import FrameClock
from slope_daemon.service.sdnotify import SdNotifier
from slope_daemon.service.status import Snapshot, StatusReporter

log = logging.getLogger(__name__)

MAX_WAIT_S = 0.1  # longest single wait for a frame: bounds the stop latency and the housekeeping jitter
OUTAGE_WAIT_S = 5 * MAX_WAIT_S  # longest single wait without a bus (the stop latency of a signal then)
DRAIN_MAX = 256  # frames read before a due timer publish, at most


@dataclass(frozen=True)
class Runtime:
    """Everything a (re)load builds: the pipeline, the encoder and where to talk."""

    pipeline: Pipeline
    encoder: Encoder
    bus: BusOptions


@dataclass
class ServiceStats:
    frames_in: int = 0
    frames_out: int = 0  # sent (or printed with --listen-only)
    tx_dropped: int = 0  # transmit queue full (ENOBUFS)
    tx_errors: int = 0  # other send failures
    bus_opens: int = 0
    bus_losses: int = 0
    reloads: int = 0
    reload_failures: int = 0


class Service:
    """Run with :meth:`run` (blocks); :meth:`stop` and :meth:`request_reload` may be called from other
    threads and from signal handlers. ``build`` is called once at start (its errors propagate) and again on
    each reload. ``on_publish`` sees every published estimate (the demo prints from it).

    ``clock`` is the one monotonic clock (s) of the loop: deadlines, retries, status and watchdog ticks and
    the :class:`FrameClock` all read it. ``idle(timeout_s)`` is how the loop waits while it has no bus
    (default: until :meth:`stop` or the timeout); tests pass a fake clock and an ``idle`` that advances it."""

    def __init__(self, build: Callable[[], Runtime], *, notifier: SdNotifier | None = None,
                 out: TextIO | None = None, bus_factory: BusFactory = open_bus, retry_s: float = 1.0,
                 on_publish: Callable[[Estimate], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 idle: Callable[[float], object] | None = None) -> None:
        self._build = build
        self.notifier = notifier if notifier is not None else SdNotifier({})
        self._out = out
        self._bus_factory = bus_factory
        self.retry_s = retry_s
        self._on_publish = on_publish
        self._stop = threading.Event()
        self._idle = idle if idle is not None else self._stop.wait
        self._reload = threading.Event()
        # set by signal handlers, which must not take the Events' locks (the loop may hold them)
        self._stop_signalled = False
        self._reload_signalled = False
        self.stats = ServiceStats()
        self.clock = FrameClock(monotonic=clock)  # clock.monotonic is the loop's clock
        self.bus: can.BusABC | None = None
        self.runtime: Runtime | None = None
        self.last: Estimate | None = None
        self.bus_problem: str | None = None  # why the bus does not work, during an outage
        self._next_open = 0.0
        self._outage_since: float | None = None  # monotonic start of the current outage
        self._tx_error_logged: set[str] = set()
        self._status = StatusReporter(self.notifier, self._snapshot, self.clock.monotonic())

    def _snapshot(self) -> Snapshot:
        """The loop's counters and state, for the systemd status."""
        s = self.stats
        rt = self.runtime
        ps = rt.pipeline.stats if rt is not None else PipelineStats()
        where = "" if rt is None else f"{rt.bus.channel}{' listen-only' if rt.bus.listen_only else ''}: "
        return Snapshot(where, self.bus_problem, self.last, s.frames_in, s.frames_out, s.tx_dropped,
                        s.tx_errors, ps.error_frames, ps.bus_off, ps.restarts, ps.samples["accel"],
                        ps.samples["speed"])

    def stop(self) -> None:
        self._stop.set()

    def request_reload(self) -> None:
        self._reload.set()

    def signal_stop(self) -> None:
        """:meth:`stop` for a signal handler: a plain flag, no lock (the loop sees it within 0.1 s, 0.5 s
        during a bus outage)."""
        self._stop_signalled = True

    def signal_reload(self) -> None:
        """:meth:`request_reload` for a signal handler."""
        self._reload_signalled = True

    @property
    def stopping(self) -> bool:
        return self._stop_signalled or self._stop.is_set()

    def run(self) -> None:
        self.runtime = self._build()
        self._open_bus(self.clock.monotonic())
        _freeze_heap()
        self.notifier.ready(self._status.text())
        clean = False
        try:
            while not self.stopping:
                now = self.clock.monotonic()
                if self._reload_signalled or self._reload.is_set():
                    self._reload_signalled = False
                    self._do_reload()
                self._status.tick(now)
                if self.bus is None:
                    if now >= self._next_open:
                        self._open_bus(now)
                    if self.bus is None:
                        self._idle(min(OUTAGE_WAIT_S, max(0.0, self._next_open - now)))
                        continue
                self._step(self.bus, self.runtime)
            clean = True
        finally:
            self._close_bus()
            if clean:
                self.notifier.stopping(f"stopped; {self._status.counts()}")
            self.notifier.close()

    # -- one turn of the loop ---------------------------------------------------------------------------

    def _step(self, bus: can.BusABC, rt: Runtime) -> None:
        pipeline = rt.pipeline
        if pipeline.next_deadline() <= self.clock.now():
            # Frames already waiting go first (a backlog after a stall must not look older than the timer
            # slot, and the timer frame should carry the newest data); bounded, so a flood cannot starve it.
            for _ in range(DRAIN_MAX):
                if not self._receive(bus, pipeline, rt, 0.0):
                    break
            if self.bus is not bus:
                return
            est = pipeline.on_timer(self.clock.now()).estimate
            if est is not None:
                self._publish(est, bus, rt)
                if self.bus is not bus:
                    return
        now = self.clock.monotonic()
        wait = min(self.clock.to_monotonic(pipeline.next_deadline()) - now, MAX_WAIT_S,
                   self._status.next_tick - now)
        wait = wait if wait > 0.0 else 0.0  # also for a NaN deadline
        self._receive(bus, pipeline, rt, wait)

    def _receive(self, bus: can.BusABC, pipeline: Pipeline, rt: Runtime, wait_s: float) -> bool:
        """Wait up to ``wait_s`` for one frame and process it; False when none came (or the bus broke)."""
        try:
            msg = bus.recv(wait_s)
        except (can.CanError, OSError) as exc:
            self._lose_bus(f"receive failed: {exc}")
            return False
        if msg is None:
            if rt.bus.listen_only and self._outage_since is not None:
                # nothing is sent that could prove the interface works: a quiet receive does (binding to
                # a downed SocketCAN interface succeeds, only the receive then fails with ENETDOWN)
                self._recovered()
            return False
        received = self.clock.monotonic()
        self.stats.frames_in += 1
        if self._outage_since is not None:
            self._recovered()
        if msg.is_error_frame:
            pipeline.on_bus_event(bus_event(msg))
            return self.bus is bus
        self.clock.on_frame(msg.timestamp, received)
        step = pipeline.on_message(msg, received + self.clock.offset_s)
        if step.clock_step:
            self.clock.follow_step(msg.timestamp, received)
        if step.estimate is not None:
            self._publish(step.estimate, bus, rt)
        return self.bus is bus

    def _publish(self, est: Estimate, bus: can.BusABC, rt: Runtime) -> None:
        self.last = est
        if self._on_publish is not None:
            self._on_publish(est)
        if rt.bus.listen_only:
            out = self._out if self._out is not None else sys.stdout
            try:
                out.write(csv_row(est) + "\n")
                out.flush()
            except BrokenPipeError:  # the reader went away (e.g. `| head`): a normal end, not a bug
                log.info("stdout closed, stopping")
                with contextlib.suppress(OSError, ValueError):  # no second error when Python flushes at exit
                    os.dup2(os.open(os.devnull, os.O_WRONLY), out.fileno())
                self.stop()
                return
            except OSError as exc:  # a full disk, /dev/full: the estimates cannot go anywhere
                with contextlib.suppress(OSError, ValueError):
                    os.dup2(os.open(os.devnull, os.O_WRONLY), out.fileno())
                raise OutputError(f"stdout: cannot write the estimates ({exc.strerror})") from exc
            self.stats.frames_out += 1
            return
        frame = rt.encoder.encode(est)
        try:
            bus.send(frame, timeout=0.0)
        except (can.CanError, OSError) as exc:
            if is_queue_full(exc):
                self.stats.tx_dropped += 1
            elif is_link_error(exc):
                self._lose_bus(f"send failed: {exc}")
            else:
                self.stats.tx_errors += 1
                kind = type(exc).__name__ + str(getattr(exc, "error_code", ""))
                if kind not in self._tx_error_logged:  # once per kind of error
                    self._tx_error_logged.add(kind)
                    log.warning("%s: send failed (counted, further ones not logged): %s",
                                rt.bus.channel, exc)
            return
        self.stats.frames_out += 1
        if self._outage_since is not None:
            self._recovered()

    # -- bus life cycle ---------------------------------------------------------------------------------

    def _open_bus(self, now: float) -> None:
        assert self.runtime is not None
        opts = self.runtime.bus
        try:
            self.bus = self._bus_factory(opts, input_filters(self.runtime.pipeline.input_keys))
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

    def _do_reload(self) -> None:
        self._reload.clear()
        old = self.runtime
        assert old is not None
        self.notifier.reloading()
        if self.notifier.watchdog_interval_s is not None:
            self.notifier.watchdog()  # loading DBC files may take a while
        try:
            new = self._build()
            if new.bus != old.bus:
                self._switch_bus(new)
        except SlopeError as exc:
            self.stats.reload_failures += 1
            log.error("reload failed, keeping the running configuration: %s", exc)
            self.notifier.ready(f"reload failed, running the old configuration: {exc}")
            return
        new.encoder.counter = old.encoder.counter  # consumers must not see the alive counter jump
        if new.bus == old.bus:  # the kernel reports a bus-off once: the new pipeline must know of it
            new.pipeline.set_fault(old.pipeline.fault)
        self.runtime = new
        self.stats.reloads += 1
        if self.bus is not None and new.bus == old.bus:
            self.bus.set_filters(input_filters(new.pipeline.input_keys))  # type: ignore[arg-type]
        log.info("configuration reloaded")
        _freeze_heap()
        self.notifier.ready(self._status.text())

    def _switch_bus(self, new: Runtime) -> None:
        """Open the reloaded configuration's bus. :class:`BusError` (it can never work): the old one stays;
        not available right now: the old one is closed and the new one retried like any outage."""
        bus: can.BusABC | None = None
        problem = ""
        try:
            bus = self._bus_factory(new.bus, input_filters(new.pipeline.input_keys))
        except (can.CanError, OSError) as exc:
            problem = f"{new.bus.channel} not available ({exc})"
        self._close_bus()
        self.bus = bus
        if bus is None:
            self._outage(self.clock.monotonic(), problem)
        else:
            self.stats.bus_opens += 1


def _freeze_heap() -> None:
    """Move everything built so far (DBC databases, numpy, the pipeline) out of the collector's reach: a full
    collection of the start-up heap costs about three output periods, after ``gc.freeze()`` microseconds
    (``slope-daemon bench`` measures both). Per-frame garbage still goes through the young generations."""
    gc.collect()
    gc.freeze()
