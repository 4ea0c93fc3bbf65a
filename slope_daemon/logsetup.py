"""Logging set-up, called once by the CLI entry point (never at import).

Under systemd (``JOURNAL_STREAM`` names our stderr) journald adds timestamps itself, so lines carry none;
they start with a ``<N>`` syslog priority prefix instead, which journald turns into the entry's priority
(``journalctl -p warning`` then works). On a terminal, lines carry timestamps.
"""

from __future__ import annotations

import logging
import os
import sys

_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


class _JournalFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        prio = _PRIORITY.get(record.levelno, 6)
        return f"<{prio}>" + super().format(record)


def stderr_is_journal(environ: dict[str, str] | None = None) -> bool:
    """True when ``JOURNAL_STREAM`` (``device:inode``) is the stream stderr is connected to."""
    value = (os.environ if environ is None else environ).get("JOURNAL_STREAM", "")
    try:
        dev, ino = (int(x) for x in value.split(":"))
        st = os.fstat(sys.stderr.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


def setup_logging(level: str = "INFO") -> None:
    handler = logging.StreamHandler(sys.stderr)
    if stderr_is_journal():
        handler.setFormatter(_JournalFormatter("%(name)s: %(message)s"))
    elif os.environ.get("JOURNAL_STREAM"):  # under systemd but stderr redirected elsewhere
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
