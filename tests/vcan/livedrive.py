"""Helpers for driving the real `slope-daemon` process on a vcan interface with real can-utils peers.

Used by the vcan tests and by bench_latency.py. Everything here goes through processes and sockets the way a
user would: the installed `slope-daemon` CLI, `canplayer`, `candump`, `cangen`, `ip`.
"""

from __future__ import annotations

import importlib.resources
import itertools
import math
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

OUT_ID = 0x3F0  # ROAD_SLOPE in dbc/slope_daemon.dbc
SPEED_ID, ACCEL_ID = 0x1A4, 0x130  # WheelSpeeds, Accelerometer in dbc/example_vehicle.dbc
PERIOD_S = 0.010  # GenMsgCycleTime of ROAD_SLOPE
INIT, VALID, DEGRADED, INPUT_TIMEOUT, FAULT = range(5)
# Real-time bounds. Natively the numbers. In the user-mode Linux guest on these (Firecracker, AMX)
# hosts every guest syscall costs ~20 us and every page fault ~150 us on one CPU: canplayer's own frames show
# gaps of ~50 ms and the daemon's output pauses for 40-310 ms now and then (CI runs, 2026-12). There the
# bounds only catch a daemon that stops publishing or never times out; the measured values are printed.
IN_GUEST = os.environ.get("SLOPE_GUEST") == "uml"
MAX_GAP_S = 1.0 if IN_GUEST else 3 * PERIOD_S  # longest output gap while healthy
TIMEOUT_BY_S = 0.250 if IN_GUEST else 0.100  # input timeout shown this soon after the last frame
SETTLE_IN_S = 0.5 if IN_GUEST else 0.1  # a leftover input-timeout status may last this long
MIN_VALID_SHARE = 0.9  # of healthy frames VALID (the rest DEGRADED), both natively and in the guest
MEASURED: list[str] = []  # printed at the end of the run by conftest.py


def report(line: str) -> None:
    """Record a measured value for the run's summary (shown whether the test passes or fails)."""
    MEASURED.append(line)
    print(line)


_LINE = re.compile(r"^\((\d+\.\d+)\)\s+(\S+)\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)\s*$")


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


@dataclass(frozen=True)
class Frame:
    """One frame of a candump -L log: kernel receive timestamp (s), interface, id, payload."""

    t: float
    iface: str
    can_id: int
    data: bytes


def read_candump(path: Path, iface: str | None = None) -> list[Frame]:
    frames = []
    for line in path.read_text().splitlines():
        m = _LINE.match(line)
        if m is None:
            continue
        f = Frame(float(m[1]), m[2], int(m[3], 16), bytes.fromhex(m[4]))
        if iface is None or f.iface == iface:
            frames.append(f)
    return frames


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850 computed bit by bit (poly 0x1D, init 0xFF, xor-out 0xFF), independent of encode.py."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def output_db() -> Any:
    """The ROAD_SLOPE DBC as installed with the package (package data, not the repo's copy)."""
    res = importlib.resources.files("slope_daemon") / "dbc" / "slope_daemon.dbc"
    return cantools.database.load_string(res.read_text(), database_format="dbc")


@dataclass(frozen=True)
class Output:
    """A decoded ROAD_SLOPE frame."""

    t: float
    slope_deg: float
    status: int
    counter: int
    crc_ok: bool


def decode_outputs(frames: Sequence[Frame]) -> list[Output]:
    msg = output_db().get_message_by_frame_id(OUT_ID)
    out = []
    for f in frames:
        if f.can_id != OUT_ID:
            continue
        sig = msg.decode(f.data, decode_choices=False, scaling=True)
        out.append(
            Output(
                f.t,
                float(sig["SlopeAngle"]),
                int(sig["SlopeStatus"]),
                int(sig["SlopeCounter"]),
                crc8_j1850(f.data[:7]) == f.data[7],
            )
        )
    return out


def simulate(workdir: Path, scenario: str, seed: int, first_s: float | None = None) -> tuple[Path, Path]:
    """`slope-daemon simulate` a drive; optionally keep only its first `first_s` seconds of frames."""
    log, truth = workdir / f"{scenario}-{seed}.log", workdir / f"{scenario}-{seed}.truth.csv"
    subprocess.run(
        [
            "slope-daemon",
            "simulate",
            "--scenario",
            scenario,
            "--seed",
            str(seed),
            "--log",
            str(log),
            "--truth",
            str(truth),
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    if first_s is not None:
        frames = log.read_text().splitlines()
        t0 = float(frames[0][1:].split(")")[0])
        kept = [ln for ln in frames if float(ln[1:].split(")")[0]) - t0 < first_s]
        log.write_text("\n".join(kept) + "\n")
    return log, truth


def replay(log: Path, out: Path) -> np.ndarray:
    """`slope-daemon replay` the log; returns a structured array t, slope_deg, status (word)."""
    subprocess.run(
        ["slope-daemon", "replay", str(log), "--out", str(out)], check=True, capture_output=True, timeout=120
    )
    return np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding="utf-8")


def truth_slope(truth: Path) -> tuple[np.ndarray, np.ndarray]:
    a = np.genfromtxt(truth, delimiter=",", names=True)
    return a["t"], a["slope_deg"]


def log_start(log: Path) -> float:
    return float(log.read_text(encoding="utf-8")[1:].split(")")[0])


@dataclass
class Daemon:
    proc: subprocess.Popen[bytes]
    stderr: Path

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 5.0) -> tuple[int | None, float]:
        """Send `sig`; return (exit code or None if still running after timeout_s, seconds to exit)."""
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc: int | None = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            rc = None
        return rc, time.monotonic() - t0

    def log_text(self) -> str:
        return self.stderr.read_text(errors="replace") if self.stderr.exists() else ""


@contextmanager
def daemon(workdir: Path, iface: str = "vcan0", *extra: str) -> Iterator[Daemon]:
    """The real daemon: `slope-daemon --iface IFACE`; waits until its first ROAD_SLOPE frame is on the bus."""
    err = workdir / f"daemon-{iface}-{time.monotonic_ns()}.stderr"
    with can.Bus(
        interface="socketcan",
        channel=iface,
        can_filters=[{"can_id": OUT_ID, "can_mask": 0x7FF, "extended": False}],
    ) as probe:
        with err.open("wb") as ef:
            proc = subprocess.Popen(
                ["slope-daemon", "--iface", iface, *extra], stdout=subprocess.DEVNULL, stderr=ef
            )
        d = Daemon(proc, err)
        try:
            deadline = time.monotonic() + 30.0
            while probe.recv(timeout=0.2) is None:
                if not d.alive() or time.monotonic() > deadline:
                    raise RuntimeError(f"daemon did not start publishing (rc={proc.poll()}):\n{d.log_text()}")
            yield d
        finally:
            if d.alive():
                d.stop(signal.SIGKILL)


@contextmanager
def capture(workdir: Path, name: str = "capture") -> Iterator[Path]:
    """`candump -L any` (kernel timestamps) into a file; `any` survives deleting and re-creating vcan0."""
    path = workdir / f"{name}.log"
    with path.open("wb") as f:
        proc = subprocess.Popen(["candump", "-L", "any"], stdout=f, stderr=subprocess.DEVNULL)
    time.sleep(0.3)
    try:
        yield path
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def canplayer(log: Path, iface: str = "vcan0") -> None:
    subprocess.run(["canplayer", "-I", str(log), f"{iface}=can0"], check=True, timeout=600)


class Player(threading.Thread):
    """A real-time player on a raw CAN socket that keeps going when sends fail (link down, interface gone)."""

    def __init__(self, log: Path, iface: str = "vcan0") -> None:
        super().__init__(daemon=True)
        self.log, self.iface = log, iface
        self.sent = self.failed = 0

    def run(self) -> None:
        frames = read_candump(self.log)
        sock: socket.socket | None = None
        t0, w0 = frames[0].t, time.monotonic()
        try:
            for f in frames:
                delay = (f.t - t0) - (time.monotonic() - w0)
                if delay > 0:
                    time.sleep(delay)
                try:
                    if sock is None:
                        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
                        sock.bind((self.iface,))
                    can_id = f.can_id | (0x80000000 if f.can_id > 0x7FF else 0)
                    sock.send(struct.pack("=IB3x8s", can_id, len(f.data), f.data.ljust(8, b"\0")))
                    self.sent += 1
                except OSError:
                    self.failed += 1
                    if sock is not None:
                        sock.close()
                        sock = None
        finally:
            if sock is not None:
                sock.close()


def keep(*paths: Path, tag: str) -> None:
    """Copy files to $SLOPE_ARTIFACTS/<tag>/ (the guest's results folder) for a look after the run."""
    dest = os.environ.get("SLOPE_ARTIFACTS")
    if not dest:
        return
    d = Path(dest) / tag
    d.mkdir(parents=True, exist_ok=True)
    for p in paths:
        if p.exists():
            shutil.copy2(p, d / p.name)


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, timeout=10)


def starved(frames: Sequence[Frame], iface: str = "vcan0", gap_s: float = 0.08) -> list[tuple[float, float]]:
    """Intervals in which the input frames on iface paused for more than gap_s (a starved player)."""
    t = [f.t for f in frames if f.iface == iface and f.can_id != OUT_ID]
    return [(a, b) for a, b in itertools.pairwise(t) if b - a > gap_s]


def not_starved(outs: Sequence[Output], frames: Sequence[Frame], slack_s: float = 0.5) -> list[Output]:
    """The outputs outside (and slack_s after) the intervals where the player paused: there an input timeout
    is the right answer, not a fault of the daemon."""
    gaps = starved(frames)
    return [o for o in outs if not any(a < o.t <= b + slack_s for a, b in gaps)]


def periods(outs: Sequence[Output]) -> np.ndarray:
    return np.diff(np.array([o.t for o in outs]))


def rmse_vs_truth(t_log: np.ndarray, slope: np.ndarray, truth: Path, t_from: float) -> float:
    tt, ts = truth_slope(truth)
    keep = t_log >= t_from
    err = slope[keep] - np.interp(t_log[keep], tt, ts)
    return math.sqrt(float(np.mean(err**2)))
