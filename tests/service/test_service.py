"""The live service, driving the real :class:`Service` on a fake monotonic clock and bus doubles.

The clock moves only when the loop waits (a bus double's ``recv``, the ``idle`` wait without a bus) or a
test moves it (a stall), so no test sleeps and the counts are exact to a frame or two. The last tests run
the real process (signals, sd_notify) and the demo in real time.
"""

from __future__ import annotations

import bisect
import contextlib
import errno
import heapq
import io
import itertools
import logging
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path
from typing import Any, NoReturn

import can
import cantools
import pytest
from cantools.database.can import Database

from slope_daemon import resources
from slope_daemon.canio.bus import BusOptions, Filters, open_bus
from slope_daemon.canio.encode import FrameChecker, SlopeFrame, shipped_dbc_path
from slope_daemon.config import Config, load_config
from slope_daemon.errors import ConfigError, IdCollisionError
from slope_daemon.records import Status
from slope_daemon.service import signals
from slope_daemon.service.daemon import build_runtime, serve
from slope_daemon.service.frameclock import FrameClock
from slope_daemon.service.loop import MAX_WAIT_S, Service
from slope_daemon.service.reload import Runtime
from slope_daemon.service.sdnotify import SdNotifier
from slope_daemon.service.signals import STARTUP
from slope_daemon.service.status import FOREIGN_REPORT_S

SLOPE_DEG = 3.0
G = 9.80665
T0 = 1000.0  # the fake monotonic clock's start, s
RECV_S = 1e-5  # what one recv call takes on the fake clock (time always moves on), s


def virtual_cfg(channel: str, **output: Any) -> Config:
    over: dict[str, dict[str, Any]] = {"bus": {"interface": "virtual", "channel": channel}}
    if output:
        over["output"] = output
    return load_config(overrides=over)


@pytest.fixture
def channel() -> str:
    return f"test-{uuid.uuid4().hex[:8]}"


class FakeClock:
    """The loop's monotonic clock: moves only when told; ``at(t, fn)`` runs ``fn`` when the clock passes ``t``
    (in time order), and moving past ``limit`` fails the test (a loop that does not stop)."""

    def __init__(self) -> None:
        self.t = T0
        self.limit = math.inf
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._n = itertools.count()
        self._building = threading.Event()  # clear while a reload's build runs (see spawn)
        self._building.set()

    def __call__(self) -> float:
        return self.t

    def at(self, t: float, fn: Callable[[], None]) -> None:
        heapq.heappush(self._events, (t, next(self._n), fn))

    def advance_to(self, t: float) -> None:
        if not self._building.wait(30.0):
            raise AssertionError("a reload's build did not end")
        if t > self.limit:
            raise AssertionError(f"still running at {self.t - T0:.3f} s")
        while self._events and self._events[0][0] <= t:
            te, _n, fn = heapq.heappop(self._events)
            self.t = max(self.t, te)
            fn()
        self.t = max(self.t, t)

    def idle(self, timeout_s: float) -> bool:
        """The service's wait without a bus."""
        self.advance_to(self.t + timeout_s)
        return False

    def spawn(self, target: Callable[[], None]) -> None:
        """The service's ``spawn`` for a reload's build: a thread, and the clock stands still until it ends
        (a build takes no time), so that the swap comes at the loop's next turn."""
        self._building.clear()

        def run() -> None:
            try:
                target()
            finally:
                self._building.set()

        threading.Thread(target=run, daemon=True).start()


Traffic = list[tuple[float, can.Message]]  # (monotonic arrival, frame stamped with the wall clock)


@cache
def _payloads(n: int) -> tuple[bytes, bytes]:
    db = cantools.database.load_file(str(resources.dbc_path(resources.EXAMPLE_DBC)))
    assert isinstance(db, Database)
    a = G * math.sin(math.radians(SLOPE_DEG))
    acc = db.get_message_by_name("Accelerometer").encode(
        {"LongAccel": a, "LatAccel": 0, "YawRate": 0, "LongAccelValid": 1, "LatAccelValid": 1,
         "YawRateValid": 1, "AccelCounter": n})
    spd = db.get_message_by_name("WheelSpeeds").encode(
        {"VehicleSpeed": 36.0, "WheelSpeedFL": 36, "WheelSpeedFR": 36, "WheelSpeedRL": 36, "WheelSpeedRR": 36,
         "WheelSpeedCounter": n})
    return acc, spd


def traffic(wall_offset_s: float, until_s: float, gaps: Sequence[tuple[float, float]] = (),
            steps: Sequence[tuple[float, float]] = ()) -> Traffic:
    """The example vehicle on a 3 deg grade at 36 km/h from T0 to T0 + ``until_s``: accel every 10 ms, speed
    every 20 ms, none within the ``gaps`` (s after T0); stamped with the wall clock (monotonic +
    ``wall_offset_s``, stepped by ``step`` from each ``(t, step)`` in ``steps`` on)."""
    out: Traffic = []
    for n in range(round(until_s / 0.01)):
        rel = n * 0.01
        if any(a <= rel < b for a, b in gaps):
            continue
        stamp = T0 + rel + wall_offset_s + sum(step for t, step in steps if rel >= t)
        acc, spd = _payloads(n % 16)
        out.append((T0 + rel, can.Message(timestamp=stamp, arbitration_id=0x130, is_extended_id=False,
                                          data=acc)))
        if n % 2 == 0:
            out.append((T0 + rel, can.Message(timestamp=stamp, arbitration_id=0x1A4, is_extended_id=False,
                                              data=spd)))
    return out


class FakeBus(can.BusABC):
    """A bus on the fake clock. ``recv`` gives the ``script`` first (a frame, None for a quiet wait, an
    exception to raise), then the traffic that arrives within the timeout (waiting for it on the clock),
    never the traffic that came before the bus was opened. ``send`` records (clock, frame), or raises what
    ``send_errors(n)`` gives for the n-th send."""

    def __init__(self, clock: FakeClock, feed: Traffic | None = None, script: Sequence[Any] = (),
                 send_errors: Callable[[int], BaseException | None] = lambda n: None,
                 channel: str = "fake") -> None:
        super().__init__(channel=channel)
        self.channel = channel
        self.clock = clock
        self.feed = feed if feed is not None else []
        self.i = bisect.bisect_left([t for t, _m in self.feed], clock.t)
        self.script = list(script)
        self.send_errors = send_errors
        self.sends = 0
        self.sent: list[tuple[float, can.Message]] = []
        self.closed = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        deadline = self.clock.t + (timeout or 0.0)
        if self.script:
            item = self.script.pop(0)
            if isinstance(item, BaseException):
                raise item
            if item is not None:
                return item  # type: ignore[no-any-return]
        elif self.i < len(self.feed) and self.feed[self.i][0] <= deadline:
            arrival, msg = self.feed[self.i]
            self.i += 1
            self.clock.advance_to(max(arrival, self.clock.t) + RECV_S)
            return msg
        self.clock.advance_to(max(deadline, self.clock.t + RECV_S))
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sends += 1
        exc = self.send_errors(self.sends)
        if exc is not None:
            raise exc
        self.sent.append((self.clock.t, msg))

    def shutdown(self) -> None:
        self.closed = True
        super().shutdown()


def checked(sent: Sequence[tuple[float, can.Message]],
            checker: FrameChecker | None = None) -> list[tuple[float, bytes, SlopeFrame]]:
    """The ROAD_SLOPE frames sent: (clock, raw bytes, checked frame)."""
    chk = checker if checker is not None else FrameChecker()
    return [(t, bytes(m.data), chk.check(bytes(m.data))) for t, m in sent]


def statuses(frames: Sequence[tuple[float, bytes, SlopeFrame]]) -> list[int]:
    """The status sequence with repeats collapsed."""
    out: list[int] = []
    for _t, _d, f in frames:
        if not out or out[-1] != f.status:
            out.append(f.status)
    return out


def max_burst(times: Sequence[float]) -> int:
    """The most frames sent within 25 ms (3 at the 10 ms period)."""
    return max(sum(1 for u in times[i:i + 12] if u - t < 0.025) for i, t in enumerate(times))


def run_for(svc: Service, clock: FakeClock, seconds: float) -> None:
    """Run the service on the fake clock until ``stop()`` at T0 + ``seconds`` (returns when the loop ends)."""
    clock.at(T0 + seconds, svc.stop)
    clock.limit = T0 + seconds + 5.0
    svc.run()


def make_service(clock: FakeClock, build: Callable[[], Runtime], **kwargs: Any) -> Service:
    return Service(build, clock=clock, idle=clock.idle, **{"spawn": clock.spawn, **kwargs})


def one_bus(clock: FakeClock, buses: list[FakeBus], feed: Callable[[], Traffic] = list,
            **kwargs: Any) -> Callable[[BusOptions, Filters], can.BusABC]:
    """A bus factory: each open gives a new :class:`FakeBus` on ``feed()``, appended to ``buses``."""

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        bus = FakeBus(clock, feed(), channel=opts.channel, **kwargs)
        buses.append(bus)
        return bus

    return factory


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


# -- the whole loop -------------------------------------------------------------------------------------


def test_frames_counter_crc_cadence_and_status_cycle(channel: str) -> None:
    """Fed 3 s, inputs gone 1.5 s, fed again: INIT, VALID, INPUT_TIMEOUT, VALID at 100 frames/s throughout."""
    cfg = virtual_cfg(channel)
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []
    svc = make_service(clock, lambda: build_runtime(cfg), bus_factory=one_bus(clock, buses, lambda: feed))
    feed[:] = traffic(svc.clock.offset_s, 6.0, gaps=[(3.0, 4.5)])
    run_for(svc, clock, 6.0)
    frames = checked(buses[0].sent, checker := FrameChecker())
    seq = statuses(frames)
    assert seq[0] == Status.INIT
    assert seq.index(Status.VALID) < seq.index(Status.INPUT_TIMEOUT)
    assert seq[-1] == Status.VALID and Status.FAULT not in seq
    # every frame decodes with the shipped DBC; CRC right, counter in sequence
    db = cantools.database.load_file(str(shipped_dbc_path()), strict=True)
    assert isinstance(db, Database)
    for _t, data, f in frames:
        d = db.decode_message(0x3F0, data, decode_choices=False)
        assert isinstance(d, dict)  # a plain message, not a container
        assert d["SlopeCounter"] == f.counter and d["SlopeStatus"] == f.status
    assert checker.crc_errors == 0 and checker.lost_frames == 0 and checker.repeated == 0
    fed = [f for t, _d, f in frames if T0 + 1.0 <= t < T0 + 3.0]
    assert all(f.status == Status.VALID for f in fed) and abs(fed[-1].slope_deg - SLOPE_DEG) < 0.5
    gap = [f for t, _d, f in frames if T0 + 3.2 <= t < T0 + 4.5]  # the timer keeps the period without input
    assert all(f.status == Status.INPUT_TIMEOUT for f in gap)
    assert 198 <= len(fed) <= 202 and 128 <= len(gap) <= 132  # 100 frames/s, fed or not
    assert svc.stats.frames_out == len(frames)
    assert svc.stats.tx_dropped == 0 and svc.stats.bus_losses == 0


@pytest.mark.parametrize("step_s", [3600.0, -3600.0, -0.4])
def test_wall_clock_steps_keep_the_cadence(channel: str, step_s: float) -> None:
    """The frames' clock (SocketCAN: wall clock) steps while running: no crash, no burst, no stall."""
    cfg = virtual_cfg(channel)
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []
    svc = make_service(clock, lambda: build_runtime(cfg), bus_factory=one_bus(clock, buses, lambda: feed))
    feed[:] = traffic(svc.clock.offset_s, 5.0, steps=[(2.0, step_s)])
    run_for(svc, clock, 5.0)
    frames = checked(buses[0].sent, checker := FrameChecker())
    times = [t for t, _d, _f in frames]  # the monotonic clock did not step
    assert 195 <= sum(1 for t in times if T0 + 2.0 <= t < T0 + 4.0) <= 205  # about 100/s through the step
    assert max_burst(times) <= 4, f"{max_burst(times)} frames within 25 ms"
    assert max(b - a for a, b in itertools.pairwise(times)) < 0.2  # never silent
    assert checker.lost_frames == 0
    assert frames[-1][2].status == Status.VALID


def test_listen_only_prints_csv_and_never_transmits(channel: str) -> None:
    cfg = virtual_cfg(channel)
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []
    out = io.StringIO()
    rt = build_runtime(cfg, listen_only=True)
    svc = make_service(clock, lambda: rt, out=out, bus_factory=one_bus(clock, buses, lambda: feed))
    feed[:] = traffic(svc.clock.offset_s, 1.0)
    run_for(svc, clock, 1.0)
    assert buses[0].sends == 0
    lines = out.getvalue().splitlines()
    assert 98 <= len(lines) <= 102 and svc.stats.frames_out == len(lines)
    assert all(len(line.split(",")) == 7 for line in lines)
    assert lines[0].split(",")[4] == "init" and lines[-1].split(",")[4] == "valid"


def test_listen_only_stops_cleanly_when_stdout_closes(channel: str) -> None:
    clock = FakeClock()
    clock.limit = T0 + 5.0
    r, w = os.pipe()
    os.close(r)
    with open(w, "w", encoding="utf-8") as out:
        svc = make_service(clock, lambda: build_runtime(virtual_cfg(channel), listen_only=True), out=out,
                           bus_factory=one_bus(clock, []))
        svc.run()  # returns by itself: the first line finds the pipe closed
        assert svc.stopping and svc.stats.frames_out == 0


def test_stall_does_not_burst(channel: str) -> None:
    """The loop stalls 250 ms once: afterwards no burst of stale frames, no false timeout, the period
    resumes."""
    cfg = virtual_cfg(channel)
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []
    stalled: list[float] = []

    def stall(_e: object) -> None:
        if svc.stats.frames_out == 150 and not stalled:
            stalled.append(clock.t)
            clock.advance_to(clock.t + 0.25)  # the frames meanwhile wait in the socket

    svc = make_service(clock, lambda: build_runtime(cfg), on_publish=stall,
                       bus_factory=one_bus(clock, buses, lambda: feed))
    feed[:] = traffic(svc.clock.offset_s, 3.0)
    run_for(svc, clock, 3.0)
    frames = checked(buses[0].sent)
    times = [t for t, _d, _f in frames]
    assert stalled and max_burst(times) <= 4, f"{max_burst(times)} frames within 25 ms"
    assert svc.runtime is not None and svc.runtime.pipeline.stats.stale_unpublished > 0
    assert any(b - a > 0.2 for a, b in itertools.pairwise(times))  # the stall is visible
    # the frames that waited are read before the overdue timer slot: it is served with them, not timed out
    assert statuses(frames) == [Status.INIT, Status.VALID]
    after = [f for t, _d, f in frames if t > stalled[0] + 0.5]  # then the period and VALID again
    assert 98 <= len(after) <= 102 and all(f.status == Status.VALID for f in after)


def test_id_collision_refused_unless_allowed(channel: str) -> None:
    with pytest.raises(IdCollisionError, match="Accelerometer"):
        build_runtime(virtual_cfg(channel, frame_id=0x130))
    rt = build_runtime(virtual_cfg(channel, frame_id=0x130), allow_id_collision=True)
    assert rt.encoder.frame_id == 0x130
    assert rt.foreign_key is None  # an allowed collision with an input: its frames are that input
    other = build_runtime(virtual_cfg(channel, frame_id=0x3F1))
    assert other.encoder.frame_id == 0x3F1 and other.foreign_key == (0x3F1, False)


# -- another node on our output ID ----------------------------------------------------------------------


def foreign(wall_offset_s: float, start_s: float, stop_s: float, period_s: float, can_id: int = 0x3F0,
            ext: bool = False, remote: bool = False) -> Traffic:
    """Another node's frames with ``can_id`` every ``period_s`` from T0 + ``start_s`` to T0 + ``stop_s``."""
    n = round((stop_s - start_s) / period_s)
    return [(T0 + start_s + i * period_s,
             can.Message(timestamp=T0 + start_s + i * period_s + wall_offset_s, arbitration_id=can_id,
                         is_extended_id=ext, is_remote_frame=remote, dlc=8,
                         data=None if remote else bytes([0xA5, i % 256, 0, 0, 0, 0, 0, 0])))
            for i in range(n)]


class _ClockedRecords(logging.Handler):
    """The foreign-sender warnings with the fake clock's time when they were logged."""

    def __init__(self, clock: FakeClock) -> None:
        super().__init__(logging.WARNING)
        self.clock = clock
        self.got: list[tuple[float, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        if "our output ID" in record.getMessage():
            self.got.append((self.clock.t, record.getMessage()))


Warnings = list[tuple[float, str]]  # (fake clock, message)


def run_with_others(channel: str, run_s: float, others: Callable[[float], Traffic], *,
                    listen_only: bool = False, **output: Any) -> tuple[Service, FakeBus, list[str], Warnings]:
    """The example drive for ``run_s`` with ``others(wall_offset)`` mixed in: (service, bus, sd_notify
    assignments, foreign-sender warnings at their fake time)."""
    cfg = virtual_cfg(channel, **output)
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []
    notes: list[str] = []
    rt = build_runtime(cfg, listen_only=listen_only)
    svc = make_service(clock, lambda: rt, out=io.StringIO(), notifier=_RecordingNotifier(notes),
                       bus_factory=one_bus(clock, buses, lambda: feed))
    feed[:] = sorted(traffic(svc.clock.offset_s, run_s) + others(svc.clock.offset_s), key=lambda x: x[0])
    records = _ClockedRecords(clock)
    logger = logging.getLogger("slope_daemon.service.status")
    logger.addHandler(records)
    try:
        run_for(svc, clock, run_s)
    finally:
        logger.removeHandler(records)
    return svc, buses[0], notes, records.got


def reported(message: str) -> int:
    """How many frames a foreign-sender warning reports: 1 for the first, N for "N more frames"."""
    more = re.search(r"(\d+) more frames?", message)
    return int(more.group(1)) if more else 1


def test_another_node_on_our_output_id_is_counted_logged_twice_and_shown(channel: str) -> None:
    """The issue's case: a frame every 10 ms for 8 s on 0x3F0. 800 counted; warned at the first (with its
    data) and once more FOREIGN_REPORT_S later with the 799 since; STATUS names it while recent; nothing of
    ours changes (cadence, statuses, the pipeline's samples)."""
    svc, bus, notes, warnings = run_with_others(channel, 20.0, lambda off: foreign(off, 1.0, 9.0, 0.01))
    base, base_bus, _n, none = run_with_others(channel, 20.0, lambda off: [])
    assert svc.foreign.count == 800 and not none and base.foreign.count == 0
    assert [reported(m) for _t, m in warnings] == [1, 799], warnings
    assert "first frame 3F0#A500000000000000" in warnings[0][1]
    assert warnings[1][0] - warnings[0][0] == pytest.approx(FOREIGN_REPORT_S, abs=MAX_WAIT_S)
    status = [n for n in notes if n.startswith("STATUS=")]
    named = [n for n in status if "another node sends on our output ID 0x3F0" in n]
    assert named and all("foreign-out-id 0" not in n for n in named)
    assert "foreign-out-id 0" in status[0] and "another node" not in status[-1]  # not recent any more at 20 s
    assert notes[-2] == "STOPPING=1"
    assert re.fullmatch(r"STATUS=stopped; in 3800 .* foreign-out-id 800", notes[-1])
    assert svc.runtime is not None and base.runtime is not None
    assert svc.runtime.pipeline.stats == base.runtime.pipeline.stats  # not one frame offered to the pipeline
    frames, base_frames = checked(bus.sent), checked(base_bus.sent)
    assert abs(len(frames) - len(base_frames)) <= 1 and statuses(frames) == statuses(base_frames)
    assert max(b - a for a, b in itertools.pairwise(t for t, _d, _f in frames)) < 0.015


SENDERS = [  # (start s, stop s, period s): a flood, a slow sender, one that stops and comes back, bursts
    (0.5, 19.5, 0.01), (0.3, 30.0, 0.37), (2.0, 3.0, 0.001), (0.0, 30.0, 4.1), (12.0, 12.05, 0.01),
]


@pytest.mark.parametrize(("frame_id", "listen_only"), [(None, False), (0x18FEF100, True)])
@pytest.mark.parametrize("senders", [SENDERS[:1], SENDERS[1:2], SENDERS[2:4], SENDERS[3:], SENDERS])
def test_foreign_frames_are_all_reported_at_most_every_interval(
        channel: str, senders: list[tuple[float, float, float]], frame_id: int | None,
        listen_only: bool) -> None:
    """For every mix of senders on our ID (standard or extended, transmitting or listen-only): each frame
    counted once; each reported in one warning, within FOREIGN_REPORT_S (+ one loop turn) of arriving or at
    the stop; warnings at least FOREIGN_REPORT_S apart but for the one at the stop. Frames that only look
    like ours (the other ID format, remote frames) are not counted."""
    out_id = 0x3F0 if frame_id is None else frame_id
    ext = out_id > 0x7FF
    run_s = 25.0

    def others(off: float) -> Traffic:
        ours = [f for a, b, p in senders for f in foreign(off, a, min(b, run_s - 0.5), p, out_id, ext)]
        decoys = foreign(off, 0.2, 3.0, 0.1, out_id & 0x7FF, not ext) + foreign(off, 0.25, 3.0, 0.1, out_id,
                                                                              ext, remote=True)
        return ours + decoys

    svc, _bus, notes, warnings = run_with_others(channel, run_s, others, listen_only=listen_only,
                                                 **({} if frame_id is None else {"frame_id": frame_id}))
    arrivals = sorted(t for t, m in others(0.0) if m.arbitration_id == out_id and m.is_extended_id == ext
                      and not m.is_remote_frame)
    assert svc.foreign.count == len(arrivals) > 0
    assert sum(reported(m) for _t, m in warnings) == len(arrivals), warnings
    assert f"0x{out_id:X}" in warnings[0][1] and ("listen-only" in warnings[0][1]) == listen_only
    times = [t for t, _m in warnings]
    stop = T0 + run_s
    assert all(b - a >= FOREIGN_REPORT_S - 1e-9 for a, b in itertools.pairwise(times) if b < stop)
    done = 0
    for t, m in warnings:  # the frames a warning reports arrived at most one interval (and a turn) before it
        done += reported(m)
        assert arrivals[done - 1] <= t and (t >= stop or t - arrivals[done - reported(m)] <= FOREIGN_REPORT_S
                                            + MAX_WAIT_S + RECV_S * 20)
    assert f"foreign-out-id {len(arrivals)}" in notes[-1]


# -- a bus that misbehaves ----------------------------------------------------------------------------


def test_flaky_bus_does_not_kill_the_service(channel: str) -> None:
    cfg = virtual_cfg(channel)
    clock = FakeClock()
    opened: list[FakeBus] = []
    attempts = [0]
    notes: list[str] = []

    def send_errors(n: int) -> BaseException | None:
        if n % 3 == 0:
            return can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
        if n % 7 == 0:
            return can.CanOperationError("Transmit buffer full")
        if n % 11 == 0:
            return can.CanOperationError("Failed to transmit: Invalid argument", errno.EINVAL)
        return None

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        attempts[0] += 1
        if attempts[0] == 2:
            raise OSError(errno.ENODEV, "No such device")  # absent at the first retry
        err = can.Message(arbitration_id=0x040, is_error_frame=True, timestamp=svc.clock.now(), data=bytes(8))
        script: list[Any] = ([err, *[None] * 30,
                              can.CanOperationError("Failed to receive: Network is down", errno.ENETDOWN)]
                             if not opened else [])
        bus = FakeBus(clock, script=script, send_errors=send_errors)
        opened.append(bus)
        return bus

    svc = make_service(clock, lambda: build_runtime(cfg), bus_factory=factory, retry_s=0.05,
                       notifier=_RecordingNotifier(notes))
    run_for(svc, clock, 1.0)
    assert attempts[0] == 3 and svc.stats.bus_losses == 1 and svc.stats.bus_opens == 2
    assert svc.stats.tx_dropped > 5 and svc.stats.tx_errors > 0
    assert all(b.closed for b in opened)
    assert svc.runtime is not None and svc.runtime.pipeline.stats.bus_off == 1
    first = checked(opened[0].sent)
    assert Status.FAULT in {f.status for _t, _d, f in first}  # bus-off error frame -> FAULT
    last = checked(opened[-1].sent)
    assert len(last) > 30 and Status.FAULT not in {f.status for _t, _d, f in last}  # reopened: bus-off over
    assert any("lost" in n for n in notes)  # the outage is reported at once


class StatefulBus(FakeBus):
    """A controller that reports bus-off through ``BusABC.state`` (as ixxat does), from ``off_from`` to
    ``off_until`` (fake clock), and error frames in its own encoding (the SocketCAN bus-off bit set)."""

    def __init__(self, clock: FakeClock, feed: Traffic, off_from: float, off_until: float) -> None:
        err = can.Message(arbitration_id=0x040, is_error_frame=True, timestamp=0.0, data=bytes(8))
        super().__init__(clock, feed, script=[err])
        self.off_from, self.off_until = off_from, off_until

    @property
    def state(self) -> can.BusState:
        off = self.off_from <= self.clock.t < self.off_until
        return can.BusState.ERROR if off else can.BusState.ACTIVE

    @state.setter
    def state(self, new_state: can.BusState) -> None:  # BusABC's own setter (the base property has one)
        raise NotImplementedError("Property is not implemented.")


@pytest.mark.parametrize("interface", ["pcan", "ixxat", "kvaser"])
def test_bus_off_from_the_controller_state_where_error_frames_are_not_socketcans(
        channel: str, interface: str) -> None:
    cfg = load_config(overrides={"bus": {"interface": interface, "channel": channel}})
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        bus = StatefulBus(clock, feed, T0 + 2.0, T0 + 3.0)
        buses.append(bus)
        return bus

    svc = make_service(clock, lambda: build_runtime(cfg), bus_factory=factory)
    feed[:] = traffic(svc.clock.offset_s, 4.0)
    run_for(svc, clock, 4.0)
    frames = checked(buses[0].sent)
    at = {round(t - T0, 2): f.status for t, _d, f in frames}
    assert svc.runtime is not None
    ps = svc.runtime.pipeline.stats
    assert ps.error_frames == 1 and (ps.bus_off, ps.restarts) == (1, 1)  # the error frame's ID not read
    assert all(st == Status.VALID for t, st in at.items() if 1.5 <= t < 2.0)
    assert all(st == Status.FAULT for t, st in at.items() if 2.15 <= t < 3.0)  # within one state poll
    assert all(st == Status.VALID for t, st in at.items() if 3.15 <= t < 4.0)
    assert len(buses) == 1  # a bus-off is not a lost bus


def test_socketcan_error_frames_are_read_and_its_state_is_not_polled(channel: str) -> None:
    cfg = virtual_cfg(channel)  # virtual passes SocketCAN's error frames through unchanged
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        bus = StatefulBus(clock, feed, T0 + 2.0, T0 + 3.0)
        buses.append(bus)
        return bus

    svc = make_service(clock, lambda: build_runtime(cfg), bus_factory=factory)
    feed[:] = traffic(svc.clock.offset_s, 4.0)
    run_for(svc, clock, 4.0)
    assert svc.runtime is not None
    ps = svc.runtime.pipeline.stats
    assert (ps.error_frames, ps.bus_off, ps.restarts) == (1, 1, 0)  # the frame's bus-off; state not read
    assert checked(buses[0].sent)[-1][2].status == Status.FAULT  # until a restart frame or a reopen


def test_absent_interface_is_retried_and_reported(channel: str) -> None:
    cfg = virtual_cfg(channel)
    clock = FakeClock()
    attempts: list[float] = []
    buses: list[FakeBus] = []
    ok = one_bus(clock, buses)

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        attempts.append(clock.t)
        if len(attempts) < 3:
            raise OSError(errno.ENODEV, "No such device")
        return ok(opts, filters)

    notes: list[str] = []
    svc = make_service(clock, lambda: build_runtime(cfg), bus_factory=factory, retry_s=0.2,
                       notifier=_RecordingNotifier(notes))
    run_for(svc, clock, 1.0)
    assert attempts == pytest.approx([T0, T0 + 0.2, T0 + 0.4])  # every retry_s, no busy loop
    assert notes[0] == "READY=1" and "not available" in notes[1]
    assert svc.bus_problem is None and len(buses[0].sent) > 50


def test_interface_down_logs_once_and_resumes(channel: str, caplog: pytest.LogCaptureFixture) -> None:
    """Down, not gone: the socket opens but every send fails with ENETDOWN, for three retries."""
    caplog.set_level(logging.INFO)
    cfg = virtual_cfg(channel)
    clock = FakeClock()
    opened: list[FakeBus] = []

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        down = len(opened) < 3
        bus = FakeBus(clock, send_errors=lambda n: can.CanOperationError(
            "Failed to transmit: Network is down", errno.ENETDOWN) if down else None)
        opened.append(bus)
        return bus

    svc = make_service(clock, lambda: build_runtime(cfg), bus_factory=factory, retry_s=0.05)
    run_for(svc, clock, 0.5)
    assert len(opened) == 4 and len(opened[-1].sent) > 10
    assert svc.stats.bus_losses == 3 and svc.bus_problem is None
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1 and "lost" in warnings[0], warnings
    assert any("working again" in r.getMessage() for r in caplog.records)


def test_reload_keeps_old_on_error_and_counter_continues(channel: str) -> None:
    cfg = virtual_cfg(channel)
    clock = FakeClock()
    buses: list[FakeBus] = []
    results: list[Runtime | Exception] = []
    seen: list[Runtime | None] = []

    def build() -> Runtime:
        if len(results) == 1:
            results.append(ConfigError("x.toml: [output] period_ms: must be >= 1"))
        else:
            results.append(build_runtime(cfg))
        r = results[-1]
        if isinstance(r, Exception):
            raise r
        return r

    svc = make_service(clock, build, bus_factory=one_bus(clock, buses))
    for t in (0.5, 1.0):
        clock.at(T0 + t, svc.request_reload)
        clock.at(T0 + t + 0.25, lambda: seen.append(svc.runtime))
    run_for(svc, clock, 1.5)
    assert svc.stats.reload_failures == 1 and svc.stats.reloads == 1
    first, second = results[0], results[2]
    assert isinstance(first, Runtime) and isinstance(second, Runtime) and seen[0] is first
    # the same config: the new encoder, the running pipeline (and its estimator's state) kept
    assert seen[1] is not None and seen[1].encoder is second.encoder and seen[1].pipeline is first.pipeline
    frames = checked(buses[0].sent, checker := FrameChecker())
    assert sum(1 for t, _d, _f in frames if t > T0 + 1.0) > 40  # publishing on after the reload
    assert checker.lost_frames == 0 and checker.repeated == 0  # the counter continues


def test_reload_bad_bus_type_keeps_running_and_channel_switch_moves(channel: str) -> None:
    other = channel + "-b"
    cfgs = [virtual_cfg(channel), load_config(overrides={"bus": {"interface": "bogus", "channel": channel}}),
            virtual_cfg(other)]
    builds = [0]
    clock = FakeClock()
    buses: list[FakeBus] = []
    fake = one_bus(clock, buses)

    def build() -> Runtime:
        builds[0] += 1
        return build_runtime(cfgs[min(builds[0], 3) - 1])

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        return fake(opts, filters) if opts.interface == "virtual" else open_bus(opts, filters)

    svc = make_service(clock, build, bus_factory=factory)
    clock.at(T0 + 0.5, svc.request_reload)  # interface type "bogus": refused, the old bus stays
    clock.at(T0 + 1.0, svc.request_reload)  # another channel: the service moves there
    run_for(svc, clock, 1.5)
    assert [b.channel for b in buses] == [channel, other]
    assert svc.stats.reload_failures == 1 and svc.stats.reloads == 1 and svc.stats.bus_opens == 2
    first, second = checked(buses[0].sent), checked(buses[1].sent)
    assert sum(1 for t, _d, _f in first if T0 + 0.5 < t < T0 + 1.0) > 40  # the refused reload: on as before
    assert buses[0].closed and first[-1][0] <= T0 + 1.0 and len(second) > 40


def test_bug_in_the_loop_ends_non_zero(channel: str, caplog: pytest.LogCaptureFixture) -> None:
    cfg = virtual_cfg(channel)
    rt = build_runtime(cfg)

    def boom(t_s: float) -> NoReturn:
        raise ZeroDivisionError("boom")

    rt.pipeline.on_timer = boom  # type: ignore[method-assign]
    assert serve(Service(lambda: rt)) == 1
    assert any("internal error" in r.getMessage() and "boom" in r.getMessage() for r in caplog.records)


class _SwallowedStop:
    def __del__(self) -> None:
        signal.raise_signal(signal.SIGTERM)  # its SystemExit is swallowed here, as in importlib's callback


def test_serve_stops_before_running_on_a_stop_from_start_up(monkeypatch: pytest.MonkeyPatch) -> None:
    """A SIGTERM during start-up whose SystemExit Python swallowed: serve exits 0 without building the
    runtime or opening the bus (and no redelivery is left armed)."""
    calls: list[str] = []

    def build() -> Runtime:
        calls.append("build")
        raise AssertionError("built")

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        calls.append("bus")
        raise AssertionError("opened")

    monkeypatch.setattr(signals, "REDELIVER_S", 30.0)  # serve takes it over first, however slow
    STARTUP.install()
    try:
        obj = _SwallowedStop()
        del obj
        assert STARTUP.stop_pending
        assert serve(Service(build, bus_factory=factory)) == 0
        assert calls == [] and signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
    finally:
        STARTUP.restore()


# -- sd_notify on a real socket -------------------------------------------------------------------------


def test_sd_notify_messages_arrive(channel: str, tmp_path: Path) -> None:
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    cfg = virtual_cfg(channel)
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []
    svc = make_service(clock, lambda: build_runtime(cfg), bus_factory=one_bus(clock, buses, lambda: feed),
                       notifier=SdNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "200000"}))
    feed[:] = traffic(svc.clock.offset_s, 2.0)
    clock.at(T0 + 1.5, svc.request_reload)
    got: list[str] = []
    sock.setblocking(False)

    def read() -> None:  # often: the kernel queues only a few datagrams, then the sender blocks
        with contextlib.suppress(BlockingIOError):
            while True:
                got.append(sock.recv(4096).decode())
        clock.at(clock.t + 0.05, read)

    try:
        read()
        run_for(svc, clock, 2.0)
        read()
    finally:
        sock.close()
    assert got[0].startswith("READY=1")
    assert 20 <= sum(g == "WATCHDOG=1" for g in got) <= 22  # every 0.1 s (half of WATCHDOG_USEC)
    status = [g for g in got if g.startswith("STATUS=")]
    assert any(re.search(r"; accel 10[01]/s speed 5[01]/s out 10[01]/s; .*tx-dropped 0", s) for s in status)
    reloading = [g for g in got if g.startswith("RELOADING=1\nMONOTONIC_USEC=")]
    assert len(reloading) == 1
    after = got[got.index(reloading[0]) + 1:]  # built off the loop, swapped in at the next turn
    assert [g.split("\n")[0] for g in after[:3]].count("READY=1") == 1, after[:3]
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
        while not got[-1].startswith("READY=1"):  # the reload is built off the loop, then READY=1
            got.append(sock.recv(4096).decode())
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
