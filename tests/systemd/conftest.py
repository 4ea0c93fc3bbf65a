"""The systemd tier (tests/run runs it after the vcan tier, with SLOPE_SYSTEMD_TIER=1).

Anywhere else (the unit tier's plain `pytest tests`) its tests are skipped: they boot a user-mode Linux
guest with systemd 252 as PID 1 and replace the /opt/slope-daemon venv, which only the tier should do.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

IN_TIER = os.environ.get("SLOPE_SYSTEMD_TIER") == "1"
HERE = Path(__file__).resolve().parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if IN_TIER:
        return
    skip = pytest.mark.skip(reason="systemd tier: run by tests/run (SLOPE_SYSTEMD_TIER=1)")
    for item in items:
        if Path(item.path).resolve().is_relative_to(HERE):
            item.add_marker(skip)


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if not IN_TIER:
        return
    import systemd_harness

    if systemd_harness.MEASURED:
        terminalreporter.section("systemd tier: measured")
        for line in systemd_harness.MEASURED:
            terminalreporter.write_line(line)
