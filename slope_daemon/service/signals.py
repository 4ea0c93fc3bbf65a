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
it after ``TimeoutStopSec``). So a stop is also remembered (``stop_pending``) and delivered again every
:data:`REDELIVER_S` (``SIGALRM``) until the start-up ends: the process exits, the offline command's
:meth:`StartupSignals.restore` sees it, or the service takes it over (:meth:`StartupSignals.hand_over`) and
stops at once.

Imports only the standard library: it runs before anything heavy is imported.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType
from typing import Any

_Handler = Any  # what signal.signal returns: a callable, SIG_DFL, SIG_IGN or None

REDELIVER_S = 0.05  # a stop that was swallowed is raised again after this (s)


class StartupSignals:
    def __init__(self) -> None:
        self.hup_pending = False
        self.stop_pending = False  # a SIGTERM/SIGINT came since install (its SystemExit may have been lost)
        self._old: dict[int, _Handler] = {}

    def install(self) -> StartupSignals:
        """Take over SIGTERM, SIGINT, SIGHUP and (for the redelivery) SIGALRM (main thread only; elsewhere a
        no-op)."""
        if threading.current_thread() is threading.main_thread() and not self._old:
            self.hup_pending = self.stop_pending = False
            for sig, handler in ((signal.SIGTERM, self._on_stop), (signal.SIGINT, self._on_stop),
                                 (signal.SIGHUP, self._on_hup), (signal.SIGALRM, self._on_redeliver)):
                self._old[sig] = signal.signal(sig, handler)
        return self

    def restore(self) -> None:
        """Give the handlers that were there before :meth:`install` back (a pending redelivery is
        cancelled; ``stop_pending`` stays for the caller to see)."""
        old, self._old = self._old, {}
        if old:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
        for sig, handler in old.items():
            signal.signal(sig, handler)

    def hand_over(self) -> tuple[bool, bool]:
        """For the service, once its own handlers are in: ``(stop, hup)`` that came during the start-up (and
        forget them); no stop is redelivered any more."""
        if self._old:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
        stop, self.stop_pending = self.stop_pending, False
        return stop, self.take_hup()

    def take_hup(self) -> bool:
        """Whether a SIGHUP came since :meth:`install` (and forget it)."""
        pending, self.hup_pending = self.hup_pending, False
        return pending

    def _on_stop(self, signum: int, frame: FrameType | None) -> None:
        self.stop_pending = True
        signal.setitimer(signal.ITIMER_REAL, REDELIVER_S)  # again, should this SystemExit be swallowed
        raise SystemExit(0)

    def _on_redeliver(self, signum: int, frame: FrameType | None) -> None:
        if self.stop_pending:
            self._on_stop(signum, frame)

    def _on_hup(self, signum: int, frame: FrameType | None) -> None:
        self.hup_pending = True


STARTUP = StartupSignals()  # the process's one: ``main`` installs it, the service takes its SIGHUP over
