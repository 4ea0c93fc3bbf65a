"""Fixtures for the vcan tier: real SocketCAN interfaces (native, or in the user-mode Linux guest).

Outside the tier (a plain `pytest` on a host without vcan0) the vcan tests skip. Inside it (tests/run sets
SLOPE_VCAN_TIER=1) a missing interface is a failure: the tier exists to run them.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

IN_TIER = os.environ.get("SLOPE_VCAN_TIER") == "1"
CAN_UTILS = ("cansend", "candump", "canplayer", "cangen")


def iface_exists(name: str) -> bool:
    return Path("/sys/class/net", name).exists()


def need_iface(name: str) -> None:
    if iface_exists(name):
        return
    msg = f"no {name} interface (tests/run provides it: natively or in a user-mode Linux guest)"
    if IN_TIER:
        pytest.fail(msg)
    pytest.skip(msg)


def need_tools(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        msg = f"missing {' '.join(missing)} (apt-get install can-utils)"
        if IN_TIER:
            pytest.fail(msg)
        pytest.skip(msg)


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
