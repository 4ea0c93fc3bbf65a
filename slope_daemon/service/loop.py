"""The live daemon: CAN frames in, ROAD_SLOPE frames out, on python-can (SocketCAN by default).

One thread, one loop: ``recv`` waits at most until the pipeline's next publishing deadline (monotonic
deadlines, frame timestamps for the data, see :mod:`.frameclock`); every received data frame goes
to :meth:`Pipeline.on_message`, which says when an update-driven publish is due and when the frames' clock
stepped; the timer publishes otherwise. Error frames go through the bus adapter to ``on_bus_event``. A data
frame on our own output ID is another node's (ours are not looped back to us): counted, logged and shown in
the status (:class:`~slope_daemon.service.status.ForeignSender`), never decoded.
The pipeline decides *what* is due; this module drives it and keeps the process alive:

- transmit queue full (ENOBUFS): the frame is dropped and counted, never retried or waited for;
- no frame sent for ``[output] tx_fail_s`` (a send path that fails for good, :mod:`.txhealth`): logged at
  ERROR, counted, shown in the systemd status, and the bus reopened every ``retry_s`` until one goes out;
  the watchdog keeps being pinged (a restart does not repair a bus);
- interface down, removed or absent (:mod:`.link`): logged once, reported in the systemd status, retried
  every second; ``READY=1`` goes out after the first attempt to open it, successful or not (a missing
  interface is then reported in ``STATUS=`` rather than failing the start and looping through restarts);
- SIGTERM/SIGINT: ``STOPPING=1``, exit 0, within 0.1 s (the longest wait for a frame), within 0.5 s during a
  bus outage (the longest wait without a bus); SIGHUP: config and DBC are rebuilt off the publishing path
  (:mod:`.reload`) and swapped in between two turns when complete; any failure keeps the old ones;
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
    StateWatch,
    bus_event,
    is_link_error,
    is_queue_full,
    open_bus,
)
from slope_daemon.config import OutputConfig
from slope_daemon.errors import OutputError
from slope_daemon.pipeline.core import Pipeline, PipelineStats
from slope_daemon.records import Estimate, csv_row
from slope_daemon.service.frameclock import FrameClock
from slope_daemon.service.link import BusLink
from slope_daemon.service.reload import RELOAD_TIMEOUT_S, Reloader, Runtime, Spawn, carry_over, daemon_thread
from slope_daemon.service.sdnotify import SdNotifier
from slope_daemon.service.status import ForeignSender, Snapshot, StatusReporter
from slope_daemon.service.txhealth import TX_FAIL_PERIODS, TxHealth

log = logging.getLogger(__name__)

MAX_WAIT_S = 0.1  # longest single wait for a frame: bounds the stop latency and the housekeeping jitter
STATE_POLL_S = 0.1  # how often the controller's state is read where error frames do not say bus-off, s
OUTAGE_WAIT_S = 5 * MAX_WAIT_S  # longest single wait without a bus (the stop latency of a signal then)
DRAIN_MAX = 256  # frames read before a due timer publish, at most


@dataclass
class ServiceStats:
    frames_in: int = 0
    frames_out: int = 0  # sent (or printed with --listen-only)
    tx_dropped: int = 0  # transmit queue full (ENOBUFS)
    tx_errors: int = 0  # other send failures
    tx_fail: int = 0  # times no frame went out for [output] tx_fail_s (the output failing for good)
    bus_opens: int = 0
    bus_losses: int = 0
    reloads: int = 0
    reload_failures: int = 0


class Service(BusLink):
    """Run with :meth:`run` (blocks); :meth:`stop` and :meth:`request_reload` may be called from other
    threads and from signal handlers. ``build`` is called once at start (its errors propagate) and again on
    each reload, off the loop's thread (``spawn``: a daemon thread; a build still running after
    ``reload_timeout_s`` is abandoned). ``on_publish`` sees every published estimate (the demo prints them).

    ``clock`` is the one monotonic clock (s) of the loop: deadlines, retries, status and watchdog ticks and
    the :class:`FrameClock` all read it. ``idle(timeout_s)`` is how the loop waits while it has no bus
    (default: until :meth:`stop` or the timeout); tests pass a fake clock and an ``idle`` that advances it."""

    stats: ServiceStats

    def __init__(self, build: Callable[[], Runtime], *, notifier: SdNotifier | None = None,
                 out: TextIO | None = None, bus_factory: BusFactory = open_bus, retry_s: float = 1.0,
                 on_publish: Callable[[Estimate], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 idle: Callable[[float], object] | None = None,
                 reload_timeout_s: float = RELOAD_TIMEOUT_S, spawn: Spawn = daemon_thread,
                 reload_what: str = "the configuration") -> None:
        self._build = build
        self.notifier = notifier if notifier is not None else SdNotifier({})
        self._reloader = Reloader(build, self.notifier, reload_timeout_s, spawn, reload_what)
        self._out = out
        self._bus_factory = bus_factory
        self.retry_s = retry_s
        self._on_publish = on_publish
        self._stop = threading.Event()
        self._idle = idle if idle is not None else self._stop.wait
        self._stop_signalled = False  # set by a signal handler, which must not take the Event's lock
        self.stats = ServiceStats()
        self.clock = FrameClock(monotonic=clock)  # clock.monotonic is the loop's clock
        self.bus: can.BusABC | None = None
        self.runtime: Runtime | None = None
        self.last: Estimate | None = None
        self.bus_problem: str | None = None  # why the bus does not work, during an outage
        self._next_open = 0.0
        self._outage_since: float | None = None  # monotonic start of the current outage
        self._tx_error_logged: set[str] = set()
        self.foreign = ForeignSender()  # another node's frames on our output ID
        self.tx = TxHealth()  # whether our frames still go out
        self._state = StateWatch()  # bus-off from the controller's state (interfaces without SocketCAN's)
        self._state_bus: can.BusABC | None = None  # the bus it watches
        self._next_state_poll = 0.0
        self._status = StatusReporter(self.notifier, self._snapshot, self.clock.monotonic())

    def _swap(self, built: Runtime) -> None:
        old = self.runtime
        assert old is not None
        if built.bus != old.bus:
            self._switch_bus(built)
        new = carry_over(old, built)
        self.runtime = new
        self.tx.where = f"{new.bus.channel}: "
        if self.bus is not None and new.bus == old.bus and new.pipeline is not old.pipeline:
            self.bus.set_filters(new.filters())  # type: ignore[arg-type]

    def _watch_state(self, now: float) -> None:
        """Where error frames do not carry SocketCAN's classes, read the controller's state every
        :data:`STATE_POLL_S` (a new bus starts a new watch: reopening ends a bus-off)."""
        bus, rt = self.bus, self.runtime
        if bus is None or rt is None or rt.bus.reads_error_classes or now < self._next_state_poll:
            return
        self._next_state_poll = now + STATE_POLL_S
        if bus is not self._state_bus:
            self._state, self._state_bus = StateWatch(), bus
        event = self._state.poll(bus)
        if event is not None:
            rt.pipeline.on_bus_event(event)
            what = "bus off (controller state)" if event.bus_off else "bus on again"
            log.log(logging.ERROR if event.bus_off else logging.INFO, "%s: %s", rt.bus.channel, what)

    def _snapshot(self) -> Snapshot:
        """The loop's counters and state, for the systemd status."""
        s = self.stats
        rt = self.runtime
        ps = rt.pipeline.stats if rt is not None else PipelineStats()
        where = "" if rt is None else f"{rt.bus.channel}{' listen-only' if rt.bus.listen_only else ''}: "
        now = self.clock.monotonic()
        return Snapshot(where, self.bus_problem, self.last, s.frames_in, s.frames_out, s.tx_dropped,
                        s.tx_errors, ps.error_frames, ps.bus_off, ps.restarts, ps.samples["accel"],
                        ps.samples["speed"], self.foreign.count, self.foreign.recent(now), s.tx_fail,
                        self.tx.state(now))

    def stop(self) -> None:
        self._stop.set()

    def request_reload(self) -> None:
        self._reloader.request()

    def signal_stop(self) -> None:
        """:meth:`stop` for a signal handler: a plain flag, no lock (the loop sees it within 0.1 s, 0.5 s
        during a bus outage)."""
        self._stop_signalled = True

    def signal_reload(self) -> None:
        """:meth:`request_reload` for a signal handler."""
        self._reloader.signal()

    @property
    def stopping(self) -> bool:
        return self._stop_signalled or self._stop.is_set()

    def _check_tx(self, now: float) -> None:
        """The output failing for good (see :mod:`.txhealth`): reported, and the bus reopened when due."""
        rt = self.runtime
        assert rt is not None
        out = rt.config.output if rt.config is not None else OutputConfig()
        # at least TX_FAIL_PERIODS output periods: with a slow output (period_ms up to 1000) one routine
        # drop (a full queue, ENOBUFS once) would otherwise be "failing for good"
        limit = max(out.tx_fail_s, TX_FAIL_PERIODS * out.period_ms / 1000.0)
        reopen = self.tx.check(now, limit, self.retry_s)
        if self.tx.episodes != self.stats.tx_fail:
            self.stats.tx_fail = self.tx.episodes
            self._status.next_tick = 0.0  # report at once
        if reopen and self.bus is not None:
            self._close_bus()
            self._open_bus(now)

    def run(self) -> None:
        self.runtime = self._build()
        self.tx.where = f"{self.runtime.bus.channel}: "
        self._open_bus(self.clock.monotonic())
        _freeze_heap()
        self.notifier.ready(self._status.text())
        clean = False
        try:
            while not self.stopping:
                now = self.clock.monotonic()
                reloaded = self._reloader.turn(now, self._swap, self._status.text)
                if reloaded is not None:
                    self.stats.reloads += reloaded
                    self.stats.reload_failures += not reloaded
                self._status.tick(now)
                self.foreign.flush(now)
                self._watch_state(now)
                self._check_tx(now)
                if self.bus is None:
                    if now >= self._next_open:
                        self._open_bus(now)
                    if self.bus is None:
                        self._idle(min(OUTAGE_WAIT_S, max(0.0, self._next_open - now)))
                        continue
                self._step(self.bus, self.runtime)
            clean = True
        finally:
            self._reloader.close()
            self._close_bus()
            self.foreign.flush(self.clock.monotonic(), final=True)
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
            pipeline.on_bus_event(bus_event(msg, rt.bus.reads_error_classes))
            return self.bus is bus
        if (msg.arbitration_id, msg.is_extended_id) == rt.foreign_key and not msg.is_remote_frame:
            # not ours, not an input: counted and reported, never decoded (nor a sample of the frame clock)
            where = f"{rt.bus.channel}{' listen-only' if rt.bus.listen_only else ''}: "
            self.foreign.on_frame(msg, received, where, f"0x{rt.encoder.frame_id:X}")
            return True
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
            self.tx.failed(self.clock.monotonic(), f"{type(exc).__name__}: {exc}")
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
        if self.tx.sent(self.clock.monotonic()):
            self._status.next_tick = 0.0  # report the end at once
        if self._outage_since is not None:
            self._recovered()


def _freeze_heap() -> None:
    """Move everything built so far (DBC databases, numpy, the pipeline) out of the collector's reach: a full
    collection of the start-up heap costs about three output periods, after ``gc.freeze()`` microseconds
    (``slope-daemon bench`` measures both). Per-frame garbage still goes through the young generations."""
    gc.collect()
    gc.freeze()
