"""In-process measurements for :mod:`.run`: the stages, and the per-frame loop on python-can's
``virtual`` bus (the real pipeline and encoder) beside a floor loop that does only the unavoidable.

Input frames come from the simulator (``highway-hills``: 100 Hz accelerometer, 50 Hz wheel speeds), so the
filter runs its real code paths (gating, adaptive noise) with realistic numbers.
"""

from __future__ import annotations

import gc as gc_module
import itertools
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import can
import numpy as np

from slope_daemon.bench.timing import (
    Timing,
    clock_ns,
    gc_mode,
    summarize,
    time_batch_ns,
    time_each,
    timer_overhead_ns,
)
from slope_daemon.canio.bus import input_filters
from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.encode import Encoder, crc8_j1850
from slope_daemon.config import Config, load_config
from slope_daemon.estimation.factory import make_estimator
from slope_daemon.pipeline.core import Pipeline, build_pipeline
from slope_daemon.records import Estimate, Kind, Status
from slope_daemon.service.frameclock import FrameClock

SCENARIO = "highway-hills"
WARMUP_FRAMES = 300  # loop frames not counted (first frames: estimator start-up, caches)


@dataclass(frozen=True)
class LoopResult:
    """Per-frame cost of one loop (recv -> ... -> send), us; split by input kind for the CPU figure."""

    all: Timing
    accel: Timing  # accelerometer frames (each may publish: encode + send)
    speed: Timing
    sent: int
    gc_per_1000: float  # garbage collections (any generation) per 1000 frames during the loop
    gc_pause_max_us: float  # longest collection during the loop (0 when none)
    gc_full: int  # generation-2 collections during the loop


def input_frames(n: int, seed: int = 1) -> list[can.Message]:
    """``n`` simulated input frames in time order (the drive repeated, shifted in time, when needed)."""
    from slope_daemon.sim import simulate

    sim = simulate(SCENARIO, seed)
    frames = sim.frames
    span = sim.duration_s + 0.01
    out: list[can.Message] = []
    for rep in itertools.count():
        for t, fid, data in frames:
            if len(out) >= n:
                return out
            out.append(can.Message(timestamp=t + rep * span, arbitration_id=fid, is_extended_id=False,
                                   data=data, check=False))
    return out


def config(profile: str = "default") -> Config:
    return load_config(None, preset=None, overrides={"filter": {"profile": profile}})


def _time_over(items: Sequence[object], fn: Callable[[object], object]) -> Timing:
    overhead = timer_overhead_ns()
    out = []
    for item in items:
        a = clock_ns()
        fn(item)
        out.append(clock_ns() - a - overhead)
    return summarize(out[WARMUP_FRAMES // 3:])


def decode_stage(msgs: Sequence[can.Message]) -> tuple[Timing, Timing]:
    """(ours, cantools ``decode_simple``) per input frame: route, frame checks, bits -> SI value."""
    cfg = config()
    samples = build_pipeline(cfg).decoder.samples

    def ours(item: object) -> object:
        return samples(item)  # type: ignore[arg-type]

    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    by_id = {m.frame_id: m for m in vehicle.messages()}

    def theirs(item: object) -> object:
        msg: can.Message = item  # type: ignore[assignment]
        return by_id[msg.arbitration_id].decode_simple(cast(bytes, msg.data), decode_choices=False)

    return _time_over(msgs, ours), _time_over(msgs, theirs)


def _samples(msgs: Sequence[can.Message]) -> list[tuple[Kind, float, float]]:
    samples = build_pipeline(config()).decoder.samples
    out: list[tuple[Kind, float, float]] = []
    for m in msgs:
        for d in samples(m) or ():
            if d.value == d.value:
                out.append((d.kind, m.timestamp, d.value))
    return out


def filter_stage(msgs: Sequence[can.Message], profile: str) -> tuple[Timing, Timing, Timing]:
    """(accelerometer update, speed update, estimate()) of ``profile`` on the simulated drive."""
    cfg = config(profile)
    est = make_estimator(cfg.filter, cfg.calibration)
    overhead = timer_overhead_ns()
    acc: list[int] = []
    spd: list[int] = []
    t_last = 0.0
    for kind, t, v in _samples(msgs):
        if kind is Kind.ACCEL:
            a = clock_ns()
            est.on_accel(t, v)
            acc.append(clock_ns() - a - overhead)
        else:
            a = clock_ns()
            est.on_speed(t, v)
            spd.append(clock_ns() - a - overhead)
        t_last = t
    skip = WARMUP_FRAMES // 3
    return summarize(acc[skip:]), summarize(spd[skip:]), time_each(lambda: est.estimate(t_last), 5000)


def numpy_floor() -> dict[str, float]:
    """ns per call of the numpy operations a 4-state scalar update is made of (a numpy filter's floor)."""
    P = np.eye(4)
    h = np.array([0.0, 1.0, 9.8, 0.0])
    x = np.zeros(4)
    out = np.empty(4)
    a, b = 1.5, 2.5
    n = 20000
    return {
        "np.dot(P, h, out=) 4x4": time_batch_ns(lambda: np.dot(P, h, out=out), n),
        "np.dot(h, x) 4-vectors": time_batch_ns(lambda: np.dot(h, x), n),
        "np.multiply(a, s, out=)": time_batch_ns(lambda: np.multiply(h, 0.5, out=out), n),
        "x += y (4)": time_batch_ns(lambda: x.__iadd__(out), n),
        "x.item(i)": time_batch_ns(lambda: x.item(2), n),
        "float multiply-add (Python)": time_batch_ns(lambda: a * b + a, n),
    }


def sample_estimates(n: int) -> list[Estimate]:
    out = []
    for i in range(n):
        s = 0.05 * np.sin(i / 50.0)
        out.append(Estimate(float(i) * 0.01, float(s), 0.003, Status.VALID, 25.0, 0.1))
    return out


def encode_stage(n: int) -> tuple[Timing, Timing]:
    """(ours ``Encoder.encode``, cantools ``Message.encode`` + CRC) -> a ready ``can.Message``."""
    enc = Encoder()
    msg = enc.message
    ests = itertools.cycle(sample_estimates(512))
    ours = time_each(lambda: enc.encode(next(ests)), n)
    counter = itertools.cycle(range(16))

    def theirs() -> can.Message:
        e = next(ests)
        sig = {"SlopeAngle": e.slope_deg, "RoadGrade": e.grade_pct, "SlopeSigma": e.sigma_deg,
               "SlopeStatus": int(e.status), "SlopeCounter": next(counter), "SlopeReserved": 0, "SlopeCrc": 0}
        head = msg.encode(sig, strict=False)[:7]
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=False,
                           data=head + bytes((crc8_j1850(head),)), check=False)

    return ours, time_each(theirs, n)


def service_bookkeeping(msgs: Sequence[can.Message], n: int) -> Timing:
    """What the service loop adds per frame besides recv/pipeline/send: clock reads, FrameClock, deadlines."""
    pipeline = build_pipeline(config())
    clock = FrameClock()
    it = itertools.cycle(msgs[:1000])

    def step() -> None:
        msg = next(it)
        received = time.monotonic()
        clock.on_frame(msg.timestamp, received)
        _ = received + clock.offset_s
        _ = pipeline.next_deadline() <= clock.now()
        now = time.monotonic()
        _ = min(clock.to_monotonic(pipeline.next_deadline()) - now, 0.1)

    return time_each(step, n)


def _channel(tag: str) -> str:
    return f"slope-bench-{os.getpid()}-{tag}-{time.monotonic_ns()}"


def _loop(msgs: Sequence[can.Message], per_frame: Callable[[can.BusABC], bool], filters: list[dict[str, Any]],
          gc: str, clock: Callable[[], int] = clock_ns) -> LoopResult:
    """Feed ``msgs`` one by one and time ``per_frame`` (``clock``: wall by default, or thread CPU time)."""
    ch = _channel("loop")
    feeder = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel=ch, can_filters=filters)
    overhead = timer_overhead_ns(clock)
    acc: list[int] = []
    spd: list[int] = []
    sent = 0
    accel_id = _accel_id()
    pauses = GcPauses()
    try:
        with gc_mode(gc), pauses:
            for i, m in enumerate(msgs):
                feeder.send(m)
                a = clock()
                did_send = per_frame(rx)
                dt = clock() - a - overhead
                if i >= WARMUP_FRAMES:
                    sent += did_send
                    (acc if m.arbitration_id == accel_id else spd).append(dt)
                if i % 256 == 0:
                    while feeder.recv(0.0) is not None:
                        pass
    finally:
        rx.shutdown()
        feeder.shutdown()
    return LoopResult(summarize(acc + spd), summarize(acc), summarize(spd), sent,
                      1000.0 * len(pauses.pauses_ns) / len(msgs),
                      max(pauses.pauses_ns, default=0) / 1e3, pauses.full)


class GcPauses:
    """While inside: the duration of every garbage collection (``gc.callbacks``), ns, and the full ones."""

    def __init__(self) -> None:
        self.pauses_ns: list[int] = []
        self.full = 0
        self._t0 = 0

    def _cb(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = clock_ns()
        else:
            self.pauses_ns.append(clock_ns() - self._t0)
            self.full += info["generation"] == 2

    def __enter__(self) -> GcPauses:
        gc_module.callbacks.append(self._cb)
        return self

    def __exit__(self, *exc: object) -> None:
        gc_module.callbacks.remove(self._cb)


def _accel_id() -> int:
    cfg = config()
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    return int(vehicle.find_message(cfg.accel.message, "accel").frame_id)


def ours_loop(msgs: Sequence[can.Message], gc: str, profile: str = "default",
              clock: Callable[[], int] = clock_ns) -> tuple[LoopResult, Pipeline]:
    """The real path: recv -> Pipeline.on_message (decode, filter, publish decision) -> Encoder -> send."""
    pipeline = build_pipeline(config(profile))
    enc = Encoder()

    def per_frame(bus: can.BusABC) -> bool:
        msg = bus.recv(0.0)
        if msg is None:
            return False
        est = pipeline.on_message(msg, msg.timestamp).estimate
        if est is None:
            return False
        bus.send(enc.encode(est), timeout=0.0)
        return True

    return _loop(msgs, per_frame, input_filters(pipeline.input_keys), gc, clock), pipeline


def floor_loop(msgs: Sequence[can.Message], gc: str, clock: Callable[[], int] = clock_ns) -> LoopResult:
    """The unavoidable: recv, cantools decode of the input frame's signals, send of a pre-encoded frame per
    accelerometer frame (the same filters as ours, so python-can does the same filtering)."""
    cfg = config()
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    speed = vehicle.find_message(cfg.speed.message, "speed")
    accel = vehicle.find_message(cfg.accel.message, "accel")
    want = {speed.frame_id: (speed, cfg.speed.signal_names[0]),
            accel.frame_id: (accel, cfg.accel.signal_names[0])}
    enc = Encoder()
    frame = enc.encode(sample_estimates(1)[0])
    accel_id = accel.frame_id
    filters = input_filters(build_pipeline(cfg).input_keys)

    def per_frame(bus: can.BusABC) -> bool:
        msg = bus.recv(0.0)
        if msg is None:
            return False
        dbc_msg, name = want[msg.arbitration_id]
        _ = dbc_msg.decode_simple(cast(bytes, msg.data), decode_choices=False)[name]
        if msg.arbitration_id != accel_id:
            return False
        bus.send(frame, timeout=0.0)
        return True

    return _loop(msgs, per_frame, filters, gc, clock)


def flood_filter_cost(n: int, clock: Callable[[], int] = clock_ns) -> Timing:
    """python-can's software filter on the virtual bus: one ``recv`` that rejects one frame of another ID."""
    pipeline = build_pipeline(config())
    ch = _channel("flood")
    feeder = can.Bus(interface="virtual", channel=ch)
    rx = can.Bus(interface="virtual", channel=ch, can_filters=input_filters(pipeline.input_keys))
    other = can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8), check=False)
    overhead = timer_overhead_ns(clock)
    out = []
    try:
        for _ in range(n // 500 + 1):
            for _ in range(500):
                feeder.send(other)
            for _ in range(500):
                a = clock()
                got = rx.recv(0.0)
                out.append(clock() - a - overhead)
                if got is not None:
                    raise RuntimeError("flood frame passed the input filters")
    finally:
        rx.shutdown()
        feeder.shutdown()
    return summarize(out[:n])
