"""Signals from the first instruction of ``main`` until the service's own handlers take over.

Start-up (imports, config and DBC loading, opening the bus) takes seconds with a large DBC; Python's
default dispositions would kill the process there by the signal (rc 143 for SIGTERM, 129 for SIGHUP).
:data:`STARTUP` is installed first thing in ``main``: SIGTERM or SIGINT abandons the start-up with exit 0
(``SystemExit``, raised in the main thread wherever it is, also in a blocking ``open``); SIGHUP is
remembered, and the service (:func:`slope_daemon.service.daemon.signals_stop`) reloads once it runs. The
offline commands get the previous handlers back as soon as the command line is parsed.

A ``SystemExit`` raised "wherever the main thread is" can land where Python swallows every exception: in a
weakref callback (importlib's module locks have one), a ``__del__`` or a generator's finaliser, which print
"Exception ignored in ..." and go on. A SIGTERM so lost left the daemon running (systemd would have killed
it after ``TimeoutStopSec``). So a stop is also remembered (``stop_pending``) and raised again every
:data:`REDELIVER_S` until the start-up ends: the process exits, the offline command's
:meth:`StartupSignals.restore` returns it, or the service takes it over (:meth:`StartupSignals.hand_over`)
and stops before its first turn. The redelivery is a ``SIGALRM`` timer (a system call, safe inside a
signal handler, where starting a thread or setting an Event could wait for a lock the interrupted code
holds); SIGALRM and ``ITIMER_REAL`` are taken over only when a stop comes, and the caller's handler and
timer (less the time it was held) are given back by :meth:`StartupSignals.restore`. Python reports a
swallowed exception on stderr ("Exception ignored in ... Traceback ... SystemExit: 0", which the journal
would keep as if something had failed): while installed, :data:`sys.unraisablehook` drops the report of a
swallowed stop of ours (the redelivery follows) and passes every other one on.

Imports only the standard library: it runs before anything heavy is imported.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from types import FrameType
from typing import Any

_Handler = Any  # what signal.signal returns: a callable, SIG_DFL, SIG_IGN or None

REDELIVER_S = 0.05  # a stop that was swallowed is raised again after this long


class StartupSignals:
    def __init__(self) -> None:
        self.hup_pending = False
        self.stop_pending = False  # a SIGTERM/SIGINT came since install (its SystemExit may have been lost)
        self._old: dict[int, _Handler] = {}
        # while a stop is redelivered: the caller's SIGALRM handler, its ITIMER_REAL, since when (monotonic)
        self._alarm: tuple[_Handler, tuple[float, float], float] | None = None
        self._restoring = False  # restore() runs: a stop is only remembered
        self._unraisable: Any = None  # the caller's sys.unraisablehook while installed

    def install(self) -> StartupSignals:
        """Take over SIGTERM, SIGINT and SIGHUP (main thread only; elsewhere a no-op)."""
        if threading.current_thread() is threading.main_thread() and not self._old:
            self.hup_pending = self.stop_pending = False
            self._unraisable, sys.unraisablehook = sys.unraisablehook, self._on_unraisable
            for sig, handler in ((signal.SIGTERM, self._on_stop), (signal.SIGINT, self._on_stop),
                                 (signal.SIGHUP, self._on_hup)):
                self._old[sig] = signal.signal(sig, handler)
        return self

    def restore(self) -> bool:
        """Give the handlers that were there before :meth:`install` back, and SIGALRM with its timer if a
        stop took them. Returns whether a stop came (and forgets it, and a SIGHUP): the caller's to act on.
        A signal while it runs is only remembered; a second call finishes what a first one left."""
        self._restoring = True
        try:
            self._give_alarm_back()
            for sig in list(self._old):
                signal.signal(sig, self._old[sig])
                del self._old[sig]
            if self._unraisable is not None:
                sys.unraisablehook, self._unraisable = self._unraisable, None
        finally:
            self._restoring = False
        stop, self.stop_pending, self.hup_pending = self.stop_pending, False, False
        return stop

    def hand_over(self) -> tuple[bool, bool]:
        """For the service, once its own handlers are in: ``(stop, hup)`` that came during the start-up (and
        forget them); a stop is not redelivered any more. ``(False, False)`` when not installed."""
        if not self._old:
            return False, False
        self._restoring = True
        try:
            self._give_alarm_back()
        finally:
            self._restoring = False
        stop, self.stop_pending = self.stop_pending, False
        return stop, self.take_hup()

    def take_hup(self) -> bool:
        """Whether a SIGHUP came since :meth:`install` (and forget it)."""
        pending, self.hup_pending = self.hup_pending, False
        return pending

    def _on_stop(self, signum: int, frame: FrameType | None) -> None:
        self.stop_pending = True
        if self._restoring:
            return
        if self._alarm is None:  # SIGALRM and its timer are ours until restore()/hand_over()
            handler = signal.signal(signal.SIGALRM, self._on_redeliver)
            self._alarm = (handler, signal.setitimer(signal.ITIMER_REAL, REDELIVER_S), time.monotonic())
        else:
            signal.setitimer(signal.ITIMER_REAL, REDELIVER_S)
        raise SystemExit(0)  # again after REDELIVER_S, should it be swallowed

    def _on_unraisable(self, unraisable: Any) -> None:
        """``sys.unraisablehook``: not a word about a stop of ours that Python swallowed (it comes again)."""
        if not (isinstance(unraisable.exc_value, SystemExit) and self.stop_pending):
            (self._unraisable or sys.__unraisablehook__)(unraisable)

    def _on_redeliver(self, signum: int, frame: FrameType | None) -> None:
        if self.stop_pending and not self._restoring:
            self._on_stop(signum, frame)

    def _on_hup(self, signum: int, frame: FrameType | None) -> None:
        self.hup_pending = True

    def _give_alarm_back(self) -> None:
        """The caller's SIGALRM handler and timer, if a stop took them (call with ``_restoring`` set)."""
        if self._alarm is None:
            return
        handler, (delay_s, interval_s), since = self._alarm
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        _run_pending_handlers()  # a redelivery already under way: ours, a no-op while restoring
        signal.signal(signal.SIGALRM, handler)
        self._alarm = None
        if delay_s > 0.0:  # the caller's timer went on meanwhile
            left = delay_s - (time.monotonic() - since)
            signal.setitimer(signal.ITIMER_REAL, left if left > 0.0 else 1e-6, interval_s)


def _run_pending_handlers() -> None:
    """Nothing: Python runs the handlers of the signals that came meanwhile when a Python function is
    entered, i.e. here."""


STARTUP = StartupSignals()  # the process's one: ``main`` installs it, the service takes a stop or SIGHUP over
