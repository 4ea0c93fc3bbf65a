"""The systemd notification protocol, by hand: one datagram per state change to ``$NOTIFY_SOCKET``.

``NOTIFY_SOCKET`` is an AF_UNIX datagram socket path, or an abstract-namespace name when it starts with ``@``.
Without it (not started by systemd as ``Type=notify``) every call is a no-op. The watchdog is enabled when
``WATCHDOG_USEC`` is set and ``WATCHDOG_PID`` is unset or our PID; we ping at half the interval.
Notifications must come from the main process (systemd rejects others unless ``NotifyAccess=all``).
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

log = logging.getLogger(__name__)


def _address(value: str) -> str | bytes:
    if value.startswith("@"):
        return b"\0" + value[1:].encode()  # abstract namespace
    return value


def watchdog_interval_s(environ: Mapping[str, str], pid: int) -> float | None:
    """How often to send ``WATCHDOG=1`` (half of ``WATCHDOG_USEC``), or None when the watchdog is off."""
    usec = environ.get("WATCHDOG_USEC", "")
    wd_pid = environ.get("WATCHDOG_PID", "")
    if wd_pid and wd_pid != str(pid):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 2e6 if value > 0 else None


class SdNotifier:
    """Sends ``READY=1``, ``STATUS=...``, ``WATCHDOG=1``, ``RELOADING=1``, ``STOPPING=1``; a no-op without
    ``NOTIFY_SOCKET``.

    A failing send is logged once (until one succeeds again) and never raises: losing a notification must not
    take the daemon down; a missed watchdog ping is what systemd itself watches for.
    """

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        path = env.get("NOTIFY_SOCKET", "")
        self._addr: str | bytes | None = _address(path) if path and path != "@" else None
        self.socket_name = path
        self.watchdog_interval_s: float | None = (
            watchdog_interval_s(env, os.getpid()) if self._addr is not None else None)
        self._sock: socket.socket | None = None
        self._failing = False
        self.sent = 0
        self.failed = 0

    @property
    def enabled(self) -> bool:
        return self._addr is not None

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=value`` lines as one datagram; True when sent (False when disabled or failed)."""
        if self._addr is None:
            return False
        data = "\n".join(assignments).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(data, self._addr)
        except OSError as exc:
            self.failed += 1
            if not self._failing:
                log.warning("sd_notify to %s failed: %s", self.socket_name, exc)
                self._failing = True
            return False
        self._failing = False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *((f"STATUS={status}",) if status is not None else ()))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *((f"STATUS={status}",) if status is not None else ()))

    def reloading(self) -> bool:
        """``RELOADING=1`` with the ``MONOTONIC_USEC`` systemd requires (``Type=notify-reload``): the real
        ``CLOCK_MONOTONIC``, whatever clock the caller runs on."""
        return self.notify("RELOADING=1", f"MONOTONIC_USEC={time.monotonic_ns() // 1000}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> SdNotifier:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
