"""The live service on python-can's ``virtual`` bus (and on bus doubles), driving the real Service.

Timing is noisy on shared machines: the assertions count frames and statuses with generous bounds.
"""

from __future__ import annotations

import contextlib
import errno
import io
import itertools
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from slope_daemon import _resources
from slope_daemon._busio import BusOptions, Filters, open_bus
from slope_daemon._frameclock import FrameClock
from slope_daemon.config import Config, load_config
from slope_daemon.encode import FrameChecker, SlopeFrame, shipped_dbc_path
from slope_daemon.errors import ConfigError, IdCollisionError
from slope_daemon.records import Status
from slope_daemon.sdnotify import SdNotifier
from slope_daemon.service import Runtime, Service, build_runtime, serve

SLOPE_DEG = 3.0
G = 9.80665


def virtual_cfg(channel: str, **output: Any) -> Config:
    over: dict[str, dict[str, Any]] = {"bus": {"interface": "virtual", "channel": channel}}
    if output:
        over["output"] = output
    return load_config(overrides=over)


@pytest.fixture
def channel() -> str:
    return f"test-{uuid.uuid4().hex[:8]}"


class Feeder:
    """Sends the example vehicle's frames in real time: accel every 10 ms, speed every 20 ms."""

    def __init__(self, channel: str, stamp: Callable[[], float] | None = None) -> None:
        db = cantools.database.load_file(str(_resources.dbc_path(_resources.EXAMPLE_DBC)))
        self.acc = db.get_message_by_name("Accelerometer")
        self.spd = db.get_message_by_name("WheelSpeeds")
        self.stamp = stamp  # frame timestamps (the "kernel" clock) when given; else the send time
        self.bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=stamp is not None)
        self.running = threading.Event()
        self.running.set()
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.sent = 0

    def _frames(self, n: int) -> list[can.Message]:
        a = G * math.sin(math.radians(SLOPE_DEG))
        out = [can.Message(arbitration_id=self.acc.frame_id, is_extended_id=False, data=self.acc.encode(
            {"LongAccel": a, "LatAccel": 0, "YawRate": 0, "LongAccelValid": 1, "LatAccelValid": 1,
             "YawRateValid": 1, "AccelCounter": n % 16}))]
        if n % 2 == 0:
            data = self.spd.encode({"VehicleSpeed": 36.0, "WheelSpeedFL": 36, "WheelSpeedFR": 36,
                                    "WheelSpeedRL": 36, "WheelSpeedRR": 36, "WheelSpeedCounter": n % 16})
            out.append(can.Message(arbitration_id=self.spd.frame_id, is_extended_id=False, data=data))
        return out

    def _run(self) -> None:
        t0 = time.monotonic()
        n = 0
        while not self._quit.is_set():
            if self.running.is_set():
                for m in self._frames(n):
                    if self.stamp is not None:
                        m.timestamp = self.stamp()
                    self.bus.send(m)
                    self.sent += 1
            n += 1
            time.sleep(max(0.0, t0 + n * 0.01 - time.monotonic()))

    def __enter__(self) -> Feeder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._quit.set()
        self._thread.join(5)
        self.bus.shutdown()


@dataclass
class Listener:
    """Collects ROAD_SLOPE frames from the bus: (receive time, raw bytes, checked frame)."""

    channel: str
    frames: list[tuple[float, bytes, SlopeFrame]] = field(default_factory=list)
    others: int = 0

    def __post_init__(self) -> None:
        self.checker = FrameChecker()
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._quit.is_set():
            m = self.bus.recv(0.05)
            if m is None:
                continue
            if m.arbitration_id == 0x3F0:
                data = bytes(m.data)
                self.frames.append((m.timestamp, data, self.checker.check(data)))
            else:
                self.others += 1

    def statuses(self) -> list[int]:
        """The status sequence with repeats collapsed."""
        out: list[int] = []
        for _t, _d, f in self.frames:
            if not out or out[-1] != f.status:
                out.append(f.status)
        return out

    def close(self) -> None:
        self._quit.set()
        self._thread.join(5)
        self.bus.shutdown()


@contextlib.contextmanager
def running(svc: Service) -> Iterator[threading.Thread]:
    """Run ``svc`` in a thread; stop it on exit and re-raise what the loop raised."""
    errors: list[BaseException] = []

    def target() -> None:
        try:
            svc.run()
        except BaseException as exc:
            errors.append(exc)

    th = threading.Thread(target=target, daemon=True)
    th.start()
    try:
        yield th
    finally:
        svc.stop()
        th.join(5)
        assert not th.is_alive(), "service did not stop within 5 s"
    if errors:
        raise errors[0]


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


# -- the whole loop on the virtual bus -------------------------------------------------------------------


def test_frames_counter_crc_cadence_and_status_cycle(channel: str) -> None:
    cfg = virtual_cfg(channel)
    svc = Service(lambda: build_runtime(cfg))
    listener = Listener(channel)
    db = cantools.database.load_file(str(shipped_dbc_path()), strict=True)
    try:
        with running(svc), Feeder(channel) as feeder:
            assert wait_for(lambda: any(f.status == Status.VALID for _t, _d, f in listener.frames))
            time.sleep(1.0)
            n_feeding = len(listener.frames)
            feeder.running.clear()  # inputs stop
            t_stop = time.time()
            assert wait_for(lambda: listener.frames[-1][2].status == Status.INPUT_TIMEOUT)
            time.sleep(0.5)  # the timer keeps the period with no input at all
            n_gap = len(listener.frames)
            gap_frames = [x for x in listener.frames if x[0] > t_stop + 0.2]
            feeder.running.set()  # inputs return
            assert wait_for(lambda: listener.frames[-1][2].status == Status.VALID)
    finally:
        listener.close()
    seq = listener.statuses()
    assert seq[0] == Status.INIT
    assert seq.index(Status.VALID) < seq.index(Status.INPUT_TIMEOUT)
    assert seq[-1] == Status.VALID and Status.FAULT not in seq
    # every frame decodes with the shipped DBC; CRC right, counter in sequence (the virtual bus loses none)
    for _t, data, f in listener.frames:
        d = db.decode_message(0x3F0, data, decode_choices=False)
        assert d["SlopeCounter"] == f.counter and d["SlopeStatus"] == f.status
    assert listener.checker.crc_errors == 0 and listener.checker.lost_frames == 0
    assert listener.checker.repeated == 0
    valid = [f for _t, _d, f in listener.frames if f.status == Status.VALID]
    assert abs(valid[-1].slope_deg - SLOPE_DEG) < 0.5
    # cadence: about 100 frames/s while fed and while inputs are missing (generous bounds)
    span = listener.frames[n_feeding - 1][0] - listener.frames[0][0]
    assert 0.6 * span / 0.01 < n_feeding < 1.3 * span / 0.01 + 5
    if len(gap_frames) > 2:
        gap_span = gap_frames[-1][0] - gap_frames[0][0]
        assert 0.6 * gap_span / 0.01 < len(gap_frames) < 1.3 * gap_span / 0.01 + 5
    assert n_gap > n_feeding
    assert svc.stats.frames_out == len(listener.frames)
    assert svc.stats.tx_dropped == 0 and svc.stats.bus_losses == 0


@pytest.mark.parametrize("step_s", [3600.0, -3600.0, -0.4])
def test_wall_clock_steps_keep_the_cadence(channel: str, step_s: float) -> None:
    """The frames' clock (SocketCAN: wall clock) steps while running: no crash, no burst, no stall."""
    shift = [0.0]
    cfg = virtual_cfg(channel)
    svc = Service(lambda: build_runtime(cfg))
    listener = Listener(channel)
    try:
        with running(svc), Feeder(channel, stamp=lambda: time.time() + shift[0]):
            assert wait_for(lambda: any(f.status == Status.VALID for _t, _d, f in listener.frames))
            time.sleep(0.3)
            n0 = len(listener.frames)
            shift[0] = step_s
            time.sleep(2.0)
            n1 = len(listener.frames)
            assert wait_for(lambda: listener.frames[-1][2].status == Status.VALID)
    finally:
        listener.close()
    times = [t for t, _d, _f in listener.frames]  # the listener's clock did not step
    assert 120 < n1 - n0 < 260  # about 100/s through the step
    burst = max(sum(1 for u in times[i:i + 12] if u - t < 0.03) for i, t in enumerate(times))
    assert burst <= 6, f"{burst} frames within 30 ms"
    assert max(b - a for a, b in itertools.pairwise(times[n0:])) < 0.2  # never silent
    assert listener.checker.lost_frames == 0


def test_listen_only_prints_csv_and_never_transmits(channel: str) -> None:
    cfg = virtual_cfg(channel)
    out = io.StringIO()
    rt = build_runtime(cfg, listen_only=True)
    svc = Service(lambda: rt, out=out)
    listener = Listener(channel)
    try:
        with running(svc), Feeder(channel):
            assert wait_for(lambda: out.getvalue().count("\n") > 50)
    finally:
        listener.close()
    assert listener.frames == []
    lines = out.getvalue().splitlines()
    assert all(len(line.split(",")) == 7 for line in lines)
    assert lines[0].split(",")[4] == "init"


def test_listen_only_stops_cleanly_when_stdout_closes(channel: str) -> None:
    r, w = os.pipe()
    os.close(r)
    with open(w, "w", encoding="utf-8") as out:
        svc = Service(lambda: build_runtime(virtual_cfg(channel), listen_only=True), out=out)
        th = threading.Thread(target=svc.run, daemon=True)
        th.start()
        th.join(5)
        assert not th.is_alive() and svc.stopping


def test_stall_does_not_burst(channel: str) -> None:
    """The loop stalls 250 ms once: afterwards no burst of stale frames, the period resumes."""
    cfg = virtual_cfg(channel)
    stalled = threading.Event()

    def stall(_e: object) -> None:
        if svc.stats.frames_out == 150 and not stalled.is_set():
            stalled.set()
            time.sleep(0.25)

    svc = Service(lambda: build_runtime(cfg), on_publish=stall)
    listener = Listener(channel)
    try:
        with running(svc), Feeder(channel):
            assert wait_for(stalled.is_set)
            time.sleep(0.6)
    finally:
        listener.close()
    times = [t for t, _d, _f in listener.frames]
    burst = max(sum(1 for u in times[i:i + 12] if u - t < 0.03) for i, t in enumerate(times))
    assert burst <= 6, f"{burst} frames within 30 ms"
    assert svc.runtime is not None and svc.runtime.pipeline.stats.stale_unpublished > 0
    assert any(b - a > 0.2 for a, b in itertools.pairwise(times))  # the stall is visible


def test_id_collision_refused_unless_allowed(channel: str) -> None:
    with pytest.raises(IdCollisionError, match="Accelerometer"):
        build_runtime(virtual_cfg(channel, frame_id=0x130))
    rt = build_runtime(virtual_cfg(channel, frame_id=0x130), allow_id_collision=True)
    assert rt.encoder.frame_id == 0x130
    assert build_runtime(virtual_cfg(channel, frame_id=0x3F1)).encoder.frame_id == 0x3F1


# -- a bus that misbehaves ----------------------------------------------------------------------------


class FlakyBus(can.BusABC):
    """A bus double: recv gives scripted frames or raises; send raises ENOBUFS and others on a schedule."""

    def __init__(self, script: list[Any], send_errors: Callable[[int], BaseException | None]) -> None:
        super().__init__(channel="flaky")
        self.script = script
        self.send_errors = send_errors
        self.sends = 0
        self.sent: list[can.Message] = []
        self.closed = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        item = self.script.pop(0) if self.script else None
        if isinstance(item, BaseException):
            raise item
        if item is not None:
            return item  # type: ignore[no-any-return]
        time.sleep(min(timeout or 0.0, 0.01))
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sends += 1
        exc = self.send_errors(self.sends)
        if exc is not None:
            raise exc
        self.sent.append(msg)

    def shutdown(self) -> None:
        self.closed = True
        super().shutdown()


def test_flaky_bus_does_not_kill_the_service(channel: str) -> None:
    cfg = virtual_cfg(channel)
    opened: list[FlakyBus] = []
    attempts = [0]
    now = time.time()
    err = can.Message(arbitration_id=0x040, is_error_frame=True, timestamp=now, data=bytes(8))

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        attempts[0] += 1
        if attempts[0] == 2:
            raise OSError(errno.ENODEV, "No such device")  # absent at the first retry
        script: list[Any] = ([err, *[None] * 30,
                              can.CanOperationError("Failed to receive: Network is down", errno.ENETDOWN)]
                             if not opened else [])

        def send_errors(n: int) -> BaseException | None:
            if n % 3 == 0:
                return can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
            if n % 7 == 0:
                return can.CanOperationError("Transmit buffer full")
            if n % 11 == 0:
                return can.CanOperationError("Failed to transmit: Invalid argument", errno.EINVAL)
            return None

        bus = FlakyBus(script, send_errors)
        opened.append(bus)
        return bus

    notes: list[str] = []
    svc = Service(lambda: build_runtime(cfg), bus_factory=factory, retry_s=0.05)
    svc.notifier = _RecordingNotifier(notes)
    with running(svc):
        assert wait_for(lambda: len(opened) >= 2 and len(opened[-1].sent) > 30)
    assert svc.stats.bus_losses == 1 and svc.stats.bus_opens == 2
    assert svc.stats.tx_dropped > 5 and svc.stats.tx_errors > 0
    assert all(b.closed for b in opened)
    assert svc.runtime is not None and svc.runtime.pipeline.stats.bus_off == 1
    first = [FrameChecker().check(bytes(m.data)) for m in opened[0].sent]
    assert Status.FAULT in {f.status for f in first}  # bus-off error frame -> FAULT
    last = [FrameChecker().check(bytes(m.data)) for m in opened[-1].sent]
    assert Status.FAULT not in {f.status for f in last}  # reopening the interface ended the bus-off
    assert any("not available" in n for n in notes) or any("lost" in n for n in notes)


class _RecordingNotifier(SdNotifier):
    def __init__(self, notes: list[str]) -> None:
        super().__init__({})
        self.notes = notes

    @property
    def enabled(self) -> bool:
        return True

    def notify(self, *assignments: str) -> bool:
        self.notes.extend(assignments)
        return True


def test_absent_interface_is_retried_and_reported(channel: str) -> None:
    cfg = virtual_cfg(channel)
    attempts: list[float] = []

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        attempts.append(time.monotonic())
        if len(attempts) < 3:
            raise OSError(errno.ENODEV, "No such device")
        return open_bus(opts, filters)

    notes: list[str] = []
    svc = Service(lambda: build_runtime(cfg), bus_factory=factory, retry_s=0.2)
    svc.notifier = _RecordingNotifier(notes)
    listener = Listener(channel)
    try:
        with running(svc):
            assert wait_for(lambda: len(listener.frames) > 10)
    finally:
        listener.close()
    assert len(attempts) == 3
    assert all(b - a >= 0.15 for a, b in itertools.pairwise(attempts))  # no busy loop
    assert notes[0] == "READY=1" and "not available" in notes[1]
    assert svc.bus_problem is None


def test_interface_down_logs_once_and_resumes(channel: str, caplog: pytest.LogCaptureFixture) -> None:
    """Down, not gone: the socket opens but every send fails with ENETDOWN, for three retries."""
    caplog.set_level(logging.INFO)
    cfg = virtual_cfg(channel)
    opened: list[FlakyBus] = []

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        down = len(opened) < 3
        bus = FlakyBus([], lambda n: can.CanOperationError("Failed to transmit: Network is down",
                                                           errno.ENETDOWN) if down else None)
        opened.append(bus)
        return bus

    svc = Service(lambda: build_runtime(cfg), bus_factory=factory, retry_s=0.05)
    with running(svc):
        assert wait_for(lambda: len(opened) == 4 and len(opened[-1].sent) > 10)
    assert svc.stats.bus_losses == 3 and svc.bus_problem is None
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1 and "lost" in warnings[0], warnings
    assert any("working again" in r.getMessage() for r in caplog.records)


def test_reload_keeps_old_on_error_and_counter_continues(channel: str) -> None:
    cfg = virtual_cfg(channel)
    results: list[Runtime | Exception] = []

    def build() -> Runtime:
        if len(results) == 1:
            results.append(ConfigError("x.toml: [output] period_ms: must be >= 1"))
        else:
            results.append(build_runtime(cfg))
        r = results[-1]
        if isinstance(r, Exception):
            raise r
        return r

    svc = Service(build)
    listener = Listener(channel)
    try:
        with running(svc):
            assert wait_for(lambda: len(listener.frames) > 20)
            svc.request_reload()
            assert wait_for(lambda: svc.stats.reload_failures == 1)
            first = svc.runtime
            svc.request_reload()
            assert wait_for(lambda: svc.stats.reloads == 1)
            assert svc.runtime is not first
            n = len(listener.frames)
            assert wait_for(lambda: len(listener.frames) > n + 20)
    finally:
        listener.close()
    assert listener.checker.lost_frames == 0 and listener.checker.repeated == 0


def test_reload_bad_bus_type_keeps_running_and_channel_switch_moves(channel: str) -> None:
    other = channel + "-b"
    cfgs = [virtual_cfg(channel), load_config(overrides={"bus": {"interface": "bogus", "channel": channel}}),
            virtual_cfg(other)]
    builds = [0]

    def build() -> Runtime:
        builds[0] += 1
        return build_runtime(cfgs[min(builds[0], 3) - 1])

    svc = Service(build)
    first, second = Listener(channel), Listener(other)
    try:
        with running(svc):
            assert wait_for(lambda: len(first.frames) > 10)
            svc.request_reload()  # interface type "bogus": refused, the old bus stays
            assert wait_for(lambda: svc.stats.reload_failures == 1)
            n = len(first.frames)
            assert wait_for(lambda: len(first.frames) > n + 10)
            svc.request_reload()  # another channel: the service moves there
            assert wait_for(lambda: len(second.frames) > 10)
    finally:
        first.close()
        second.close()
    assert svc.stats.reloads == 1 and svc.stats.bus_opens == 2


def test_bug_in_the_loop_ends_non_zero(channel: str, caplog: pytest.LogCaptureFixture) -> None:
    cfg = virtual_cfg(channel)
    rt = build_runtime(cfg)

    def boom(t_s: float) -> None:
        raise ZeroDivisionError("boom")

    rt.pipeline.on_timer = boom  # type: ignore[method-assign]
    assert serve(Service(lambda: rt)) == 1
    assert any("internal error" in r.getMessage() and "boom" in r.getMessage() for r in caplog.records)


# -- sd_notify on a real socket -------------------------------------------------------------------------


def test_sd_notify_messages_arrive(channel: str, tmp_path: Path) -> None:
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(5.0)
    cfg = virtual_cfg(channel)
    svc = Service(lambda: build_runtime(cfg),
                  notifier=SdNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "200000"}))
    got: list[str] = []
    try:
        with running(svc), Feeder(channel):
            end = time.monotonic() + 5.0
            while time.monotonic() < end and not (sum(g == "WATCHDOG=1" for g in got) >= 3
                                                  and any(g.startswith("STATUS=") for g in got[1:])):
                got.append(sock.recv(4096).decode())
        while True:
            got.append(sock.recv(4096).decode())
            if got[-1].startswith("STOPPING=1"):
                break
    finally:
        sock.close()
    assert got[0].startswith("READY=1")
    assert sum(g == "WATCHDOG=1" for g in got) >= 3
    status = [g for g in got if g.startswith("STATUS=")]
    assert any("accel" in s and "/s" in s and "tx-dropped" in s for s in status)
    assert got[-1].startswith("STOPPING=1")


# -- the frame clock ------------------------------------------------------------------------------------


def test_frame_clock_backlog_and_steps() -> None:
    mono = [100.0]
    clock = FrameClock(window_s=1.0, monotonic=lambda: mono[0], wall=lambda: 5000.0)
    assert clock.now() == 5000.0
    for i in range(100):  # fresh frames, 10 ms apart, 0.3 ms receive latency
        mono[0] = 100.0 + i * 0.01
        clock.on_frame(5000.0 + i * 0.01 - 0.0003, mono[0])
    assert clock.offset_s == pytest.approx(4900.0 - 0.0003)
    mono[0] += 0.25  # a stall: 25 frames read at once, all late
    for j in range(25):
        clock.on_frame(5000.0 + (100 + j) * 0.01, mono[0] + j * 1e-5)
    assert clock.now() == pytest.approx(mono[0] + 4900.0, abs=0.002)  # not pulled back by the backlog
    clock.on_frame(clock.now() + 3600.0, mono[0])  # a forward step is followed at once
    assert clock.offset_s == pytest.approx(4900.0 + 3600.0, abs=0.01)
    for _ in range(150):  # a backward step (the clock goes back 1 h) within the window
        mono[0] += 0.01
        clock.on_frame(mono[0] + 4900.0, mono[0])
    assert clock.offset_s == pytest.approx(4900.0, abs=0.01)
    clock.on_frame(math.nan, mono[0])
    assert math.isfinite(clock.offset_s)


# -- the real process ---------------------------------------------------------------------------------


def test_process_sighup_reloads_and_sigterm_exits_zero_quickly(channel: str, tmp_path: Path) -> None:
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(20.0)
    env = {**os.environ, "NOTIFY_SOCKET": str(path)}  # the installed package, as systemd would run it
    env.pop("WATCHDOG_USEC", None)
    proc = subprocess.Popen([sys.executable, "-m", "slope_daemon.cli", "run", "--bustype", "virtual",
                             "--iface", channel], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    got: list[str] = []
    try:
        got.append(sock.recv(4096).decode())
        assert got[0].startswith("READY=1"), got
        proc.send_signal(signal.SIGHUP)
        while not any(g.startswith("RELOADING=1") for g in got):
            got.append(sock.recv(4096).decode())
        got.append(sock.recv(4096).decode())
        assert got[-1].startswith("READY=1") or got[-1].startswith("STATUS="), got
        assert proc.poll() is None
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(10)
        elapsed = time.monotonic() - t0
        sock.settimeout(0.5)
        with contextlib.suppress(TimeoutError):
            while True:
                got.append(sock.recv(4096).decode())
    finally:
        if proc.poll() is None:
            proc.kill()
        _out, err = proc.communicate(timeout=10)
        sock.close()
    assert code == 0, err.decode()
    assert elapsed < 1.0, f"took {elapsed:.2f} s to stop"
    assert any("configuration reloaded" in line for line in err.decode().splitlines()), err.decode()
    assert got[-1].startswith("STOPPING=1"), got


# -- slope-daemon demo ----------------------------------------------------------------------------------


def test_demo_runs_the_service_and_prints_lines_and_metrics() -> None:
    from slope_daemon.service import run_demo

    out = io.StringIO()
    assert run_demo(rate=4.0, out=out) == 0
    text = out.getvalue()
    lines = text.splitlines()
    live = [line for line in lines if line[:6].strip().replace(".", "").isdigit()]
    assert len(live) >= 5
    assert "CRC errors 0" in text and "lost 0" in text
    assert "RMSE" in text and "valid" in text
