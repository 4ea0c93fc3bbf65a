"""Signals from the first instruction of ``main`` until the service's own handlers take over.

Start-up (imports, config and DBC loading, opening the bus) takes seconds with a large DBC; Python's
default dispositions would kill the process there by the signal (rc 143 for SIGTERM, 129 for SIGHUP).
:data:`STARTUP` is installed first thing in ``main``: SIGTERM or SIGINT abandons the start-up with exit 0
(``SystemExit``, raised in the main thread wherever it is, also in a blocking ``open``); SIGHUP is
remembered, and the service (:func:`slope_daemon.service.daemon.signals_stop`) reloads once it runs. The
offline commands get the previous handlers back as soon as the command line is parsed.

Imports only the standard library: it runs before anything heavy is imported.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType
from typing import Any

_Handler = Any  # what signal.signal returns: a callable, SIG_DFL, SIG_IGN or None


class StartupSignals:
    def __init__(self) -> None:
        self.hup_pending = False
        self._old: dict[int, _Handler] = {}

    def install(self) -> StartupSignals:
        """Take over SIGTERM, SIGINT and SIGHUP (main thread only; elsewhere a no-op)."""
        if threading.current_thread() is threading.main_thread() and not self._old:
            self.hup_pending = False
            for sig, handler in ((signal.SIGTERM, self._on_stop), (signal.SIGINT, self._on_stop),
                                 (signal.SIGHUP, self._on_hup)):
                self._old[sig] = signal.signal(sig, handler)
        return self

    def restore(self) -> None:
        """Give the handlers that were there before :meth:`install` back."""
        old, self._old = self._old, {}
        for sig, handler in old.items():
            signal.signal(sig, handler)

    def take_hup(self) -> bool:
        """Whether a SIGHUP came since :meth:`install` (and forget it)."""
        pending, self.hup_pending = self.hup_pending, False
        return pending

    @staticmethod
    def _on_stop(signum: int, frame: FrameType | None) -> None:
        raise SystemExit(0)

    def _on_hup(self, signum: int, frame: FrameType | None) -> None:
        self.hup_pending = True


STARTUP = StartupSignals()  # the process's one: ``main`` installs it, the service takes its SIGHUP over
