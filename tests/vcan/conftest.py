"""Fixtures for the vcan tier: real SocketCAN interfaces (native, or in the user-mode Linux guest).

Outside the tier (a plain `pytest` on a host without vcan0) the vcan tests skip. Inside it (tests/run sets
SLOPE_VCAN_TIER=1) a missing interface is a failure: the tier exists to run them.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import can
import pytest
from livedrive import CAN_UTILS, MEASURED, need_iface, need_tools


@pytest.fixture
def vcan0() -> str:
    need_iface("vcan0")
    return "vcan0"


@pytest.fixture
def vcan1() -> str:
    need_iface("vcan1")
    return "vcan1"


@pytest.fixture
def can_utils() -> None:
    need_tools(*CAN_UTILS)


@pytest.fixture
def bus0(vcan0: str) -> Iterator[can.BusABC]:
    """A python-can socketcan bus on vcan0 (own frames not received)."""
    with can.Bus(interface="socketcan", channel=vcan0, receive_own_messages=False) as bus:
        yield bus


@pytest.fixture
def root() -> None:
    if os.geteuid() != 0:
        pytest.skip("needs root to change interfaces (the UML guest runs as root)")


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if MEASURED:
        where = "user-mode Linux guest" if os.environ.get("SLOPE_GUEST") == "uml" else "native"
        terminalreporter.section(f"vcan measurements ({where})")
        for line in MEASURED:
            terminalreporter.write_line(line)
