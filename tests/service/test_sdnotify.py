"""sdnotify.py against a real AF_UNIX datagram socket (path and abstract names)."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from slope_daemon.service.sdnotify import SdNotifier, watchdog_interval_s


@pytest.fixture
def receiver(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield sock, str(path)
    sock.close()


def test_messages_arrive(receiver: tuple[socket.socket, str]) -> None:
    sock, path = receiver
    n = SdNotifier({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("running")
    assert sock.recv(4096) == b"READY=1\nSTATUS=running"
    assert n.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert n.status("rates 100/s")
    assert sock.recv(4096) == b"STATUS=rates 100/s"
    before_us = time.monotonic_ns() // 1000
    assert n.reloading()
    key, stamp = sock.recv(4096).decode().split("\n")
    assert key == "RELOADING=1" and stamp.startswith("MONOTONIC_USEC=")
    assert before_us <= int(stamp.removeprefix("MONOTONIC_USEC=")) <= time.monotonic_ns() // 1000
    assert n.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    assert n.sent == 5
    n.close()


def test_abstract_socket() -> None:
    name = f"slope-daemon-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(2.0)
    try:
        with SdNotifier({"NOTIFY_SOCKET": "@" + name}) as n:
            assert n.ready()
            assert sock.recv(4096) == b"READY=1"
    finally:
        sock.close()


def test_noop_without_socket() -> None:
    n = SdNotifier({})
    assert not n.enabled
    assert not n.ready() and not n.watchdog() and not n.stopping()
    assert n.watchdog_interval_s is None


def test_failure_is_counted_not_raised(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with SdNotifier({"NOTIFY_SOCKET": str(tmp_path / "absent")}) as n:
        assert not n.ready()
        assert not n.watchdog()
    assert n.failed == 2
    assert sum("sd_notify" in r.getMessage() for r in caplog.records) == 1  # logged once


def test_watchdog_interval() -> None:
    pid = os.getpid()
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000"}, pid) == 1.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(pid)}, pid) == 1.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(pid + 1)}, pid) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}, pid) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "x"}, pid) is None
    assert watchdog_interval_s({}, pid) is None
    n = SdNotifier({"NOTIFY_SOCKET": "/nonexistent", "WATCHDOG_USEC": "500000"})
    assert n.watchdog_interval_s == 0.25
