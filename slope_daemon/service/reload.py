"""A reload (SIGHUP) prepared off the publishing path, and what it keeps of the running runtime.

:class:`Reloader` runs the build (read, parse, validate: config, DBC files, decoder, estimator, encoder) in
a daemon thread while the loop keeps publishing on the old runtime; the loop polls it between two turns
and swaps the new runtime in only when it is complete. Whatever the build raises (a :class:`SlopeError`, a
``RecursionError`` from a config nested too deep, a ``MemoryError`` from a device read as a file, ...) is
handed to the loop, which keeps the old runtime. A build that blocks (a FIFO in place of the config or a
DBC file) is abandoned after ``timeout_s``: its thread is left to the process's end, its result discarded,
and the next reload starts afresh. :func:`carry_over` keeps the estimator's state (or the whole pipeline)
when the reload did not change what it depends on.
"""

from __future__ import annotations

import gc
import logging
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from slope_daemon.canio.bus import BusOptions, input_filters
from slope_daemon.canio.encode import Encoder
from slope_daemon.config import Config
from slope_daemon.errors import SlopeError
from slope_daemon.pipeline.core import Pipeline
from slope_daemon.service.sdnotify import SdNotifier

log = logging.getLogger(__name__)

RELOAD_TIMEOUT_S = 60.0  # a build still running after this long is abandoned (blocked in a read)
BUILD_SWITCH_S = 0.0005  # the GIL switch interval while a build runs: the loop waits at most this for it


@dataclass(frozen=True)
class Runtime:
    """Everything a (re)load builds: the pipeline, the encoder and where to talk; ``config``, when given,
    lets a reload keep what it did not change."""

    pipeline: Pipeline
    encoder: Encoder
    bus: BusOptions
    config: Config | None = None

    @cached_property
    def foreign_key(self) -> tuple[int, bool] | None:
        """Our output (arbitration id, is_extended): a data frame with it is another node's (ours are not
        looped back to us). None when it is also an input (a collision allowed with --allow-id-collision):
        such frames are decoded as the input they are."""
        key = (self.encoder.frame_id, self.encoder.is_extended_id)
        return None if key in self.pipeline.input_keys else key

    def filters(self) -> list[dict[str, Any]]:
        """The bus filters: the input IDs and our output ID (to see another node on it)."""
        return input_filters(self.pipeline.input_keys, (self.encoder.frame_id, self.encoder.is_extended_id))


Outcome = Runtime | BaseException


Spawn = Callable[[Callable[[], None]], object]  # runs a function off the loop's thread


def daemon_thread(target: Callable[[], None]) -> None:
    """The default :data:`Spawn`: a daemon thread, never joined (a build blocked in ``open`` must not keep
    the process from exiting)."""
    threading.Thread(target=target, name="slope-reload", daemon=True).start()


class _Build:
    """One build, spawned off the loop's thread; ``outcome`` is set (once) when it ends."""

    def __init__(self, build: Callable[[], Runtime], started_s: float, spawn: Spawn) -> None:
        self.started_s = started_s
        self.outcome: Outcome | None = None
        self._build = build
        spawn(self._run)

    def _run(self) -> None:
        try:
            self.outcome = self._build()
        except BaseException as exc:  # the top of the thread: every failure goes to the loop, which logs it
            self.outcome = exc


class Reloader:
    """At most one build at a time. :meth:`request` (any thread) and :meth:`signal` (a signal handler: a
    plain flag, no lock) ask for a reload; the loop calls :meth:`turn` between two turns: it starts the
    build (or, while one runs, another after it: the files may have changed after it read them), and when
    one ended or was abandoned installs its runtime or logs why not, with the systemd notifications."""

    def __init__(self, build: Callable[[], Runtime], notifier: SdNotifier,
                 timeout_s: float = RELOAD_TIMEOUT_S, spawn: Spawn = daemon_thread,
                 what: str = "the configuration") -> None:
        self._build = build
        self.what = what  # what a reload reads, for the message when one is abandoned
        self._spawn = spawn
        self._notifier = notifier
        self.timeout_s = timeout_s
        self._running: _Build | None = None
        self._again = False
        self._requested = threading.Event()
        self._signalled = False
        self._restore: tuple[bool, float] | None = None  # while building: gc enabled, switch interval

    def request(self) -> None:
        self._requested.set()

    def signal(self) -> None:
        self._signalled = True

    def turn(self, now_s: float, install: Callable[[Runtime], None],
             status: Callable[[], str]) -> bool | None:
        """One look between two loop turns: True when a reload was installed, False when one failed (the
        running runtime stays), None when none ended. ``install`` may raise (opening a new bus): a failure
        too. ``status`` is the systemd status text after a reload."""
        if self._signalled or self._requested.is_set():
            self._signalled = False
            self._requested.clear()
            if self._start(now_s):
                self._notifier.reloading()
        outcome = self._poll(now_s)
        if outcome is None:
            return None
        if isinstance(outcome, Runtime):
            try:
                install(outcome)
            except Exception as exc:  # opening its bus: BusError, or whatever a python-can driver raises
                outcome = exc
            else:
                gc.freeze()  # the new runtime out of the collector's reach, as at start (see _start)
        self._end_quiet()
        ok = not isinstance(outcome, BaseException)
        if isinstance(outcome, BaseException):
            why = str(outcome) if isinstance(outcome, SlopeError) else f"{type(outcome).__name__}: {outcome}"
            log.error("reload failed, keeping the running configuration: %s", why)
            if not isinstance(outcome, SlopeError):
                log.debug("the reload's failure", exc_info=outcome)
            self._notifier.ready(f"reload failed, running the old configuration: {why}")
        else:
            log.info("configuration reloaded")
            self._notifier.ready(status())
        if self._running is not None:  # another reload was asked for meanwhile: its build has started
            self._notifier.reloading()
        return ok

    def close(self) -> None:
        """The loop ends: a build still running is abandoned (its daemon thread is never joined), the
        collector and the switch interval are as before."""
        self._running = None
        self._again = False
        self._end_quiet()

    def _start(self, now_s: float) -> bool:
        """Start a build now (True), or after the running one (False). While it runs, the collector runs
        only when asked: a full collection over a large DBC's objects holds the GIL for several output
        periods (the swap freezes them instead, see :func:`gc.freeze`); and the GIL switch interval is
        :data:`BUILD_SWITCH_S`, so that the loop gets the GIL back at once when its frame or deadline
        comes."""
        if self._running is not None:
            self._again = True
            return False
        if self._restore is None:
            self._restore = (gc.isenabled(), sys.getswitchinterval())
            gc.disable()
            sys.setswitchinterval(BUILD_SWITCH_S)
        self._running = _Build(self._build, now_s, self._spawn)
        return True

    def _end_quiet(self) -> None:
        if self._running is None and self._restore is not None:
            enabled, switch_s = self._restore
            self._restore = None
            sys.setswitchinterval(switch_s)
            if enabled:
                gc.enable()

    def _poll(self, now_s: float) -> Outcome | None:
        """The outcome of the running build when it is over (or abandoned: a TimeoutError), else None."""
        job = self._running
        if job is None:
            return None
        outcome = job.outcome
        if outcome is None:
            if now_s - job.started_s < self.timeout_s:
                return None
            outcome = TimeoutError(f"{self.what}: not read after {self.timeout_s:g} s (a FIFO or a device in "
                                   f"place of a file?); abandoned")
        self._running = None
        if self._again:
            self._again = False
            self._start(now_s)
        return outcome


def _decode_key(pipeline: Pipeline, cfg: Config) -> tuple[object, ...]:
    """What the decoder makes of a frame: two pipelines with equal keys give the same samples."""
    return (cfg.bus.fd, *((d.kind, d.message.frame_id, bool(d.message.is_extended_frame),
                           d.message.length, bool(d.message.is_fd), d.fields, d.gain, d.valid_field,
                           d.valid_equals, d.invalid_raw, d.sna, d.lo, d.hi, d.dbc_period_s)
                          for d in pipeline.decoder.inputs))


def carry_over(old: Runtime, new: Runtime) -> Runtime:
    """``new`` with what it must not lose of ``old``: the encoder's alive counter (consumers must not see it
    jump); the estimator's state when the filter, calibration and decoding are unchanged, and the whole
    pipeline (input health, schedule, counters) when its timing is unchanged too; a bus-off the kernel
    reported once, when the bus is the same."""
    new.encoder.counter = old.encoder.counter
    same_bus = new.bus == old.bus
    pipeline = new.pipeline
    if old.config is not None and new.config is not None:
        a, b = old.config, new.config
        if (a.filter, a.calibration) == (b.filter, b.calibration) and \
                _decode_key(old.pipeline, a) == _decode_key(new.pipeline, b):
            if (a.output.period_ms, a.speed.timeout_periods, a.accel.timeout_periods) == \
                    (b.output.period_ms, b.speed.timeout_periods, b.accel.timeout_periods):
                pipeline = old.pipeline
            else:
                pipeline.estimator = old.pipeline.estimator
    pipeline.set_fault(old.pipeline.fault if same_bus else None)
    pipeline.valid_sigma_rad = new.pipeline.valid_sigma_rad  # [output] valid_sigma_deg, also when kept
    return Runtime(pipeline, new.encoder, new.bus, new.config)
