"""Soak: the live service for a long time with its inputs at ten times their rate, watched from outside.

``python -m slope_daemon.tools.soak --seconds 600`` runs the real :class:`Service` (built by
:func:`build_runtime`, the objects ``slope-daemon run`` runs) on python-can's ``virtual`` bus, in this
process, with two more threads: the car, which plays a simulated drive in real time, its sensors sampled
``--rate`` times faster than a real car's (accelerometer every 1 ms, speed every 2 ms at 10x, each frame a
new sample), and a consumer
that checks every ROAD_SLOPE frame's CRC and alive counter. Every ``--sample-s`` the main thread reads the
process's resident memory, open file descriptors and threads from ``/proc/self``.

``--iface vcan0`` runs the real ``slope-daemon --iface vcan0`` process instead, fed and watched on SocketCAN
from this one, and samples ``/proc/PID`` of the daemon (the vcan tier's guest has vcan0).

What is judged (exit 1 with one line per failure): after the warm-up the thread and descriptor counts do not
change and the resident memory grows less than ``--max-rss-growth-kib``; no CRC error, no lost or repeated
counter; no gap after the warm-up between two output frames longer than ``--max-gap-periods`` output
periods. Gaps are measured on the frames' timestamps, taken when the service sends (by the virtual bus in
the service's thread; on SocketCAN the kernel's), so they are the service's, not the consumer's. A gap
while the car was late by more than a period too (the machine gave these processes no CPU) is reported as
starved; ``--strict`` fails on those too. Those stamps are wall-clock times, so each gap is measured on the
monotonic clock (the step of the wall clock between two frames taken off, :mod:`.soakresult`); a gap of the
stamps that only a step made is reported apart. In process,
the published statuses are broken down by reason.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import os
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import can

from slope_daemon import sim
from slope_daemon.canio.encode import FrameChecker
from slope_daemon.config import load_config
from slope_daemon.records import Estimate, Status
from slope_daemon.service.daemon import build_runtime
from slope_daemon.service.loop import Service
from slope_daemon.sim.params import SensorParams
from slope_daemon.sim.writer import Frame
from slope_daemon.tools.soakresult import Gaps, SoakResult, proc_sample, wall_offset_s

SCENARIO = "demo"
BATCH_S = 0.005  # the car sends what is due within this together, s
START_WAIT_S = 120.0  # longest wait for the service's first frame, s


def drive_frames(rate_x: int, seed: int) -> list[Frame]:
    """The soak's drive with its sensors sampled ``rate_x`` times faster than the simulator's defaults
    (accelerometer every 1 ms, wheel speeds every 2 ms at 10x): every frame a new sample, as a faster bus
    would carry them, not the same frame repeated."""
    base = SensorParams()
    fast = dataclasses.replace(base, accel_period_s=base.accel_period_s / rate_x,
                               speed_period_s=base.speed_period_s / rate_x)
    return sim.simulate(SCENARIO, seed, sensor_params=fast).frames


class _Car(threading.Thread):
    """Plays the drive (looped) in real time; records when it was late by more than ``late_s`` (only then:
    the soak's own memory must stay flat too)."""

    def __init__(self, bus: can.BusABC, frames: Sequence[Frame], stop: threading.Event,
                 late_s: float) -> None:
        super().__init__(name="soak-car", daemon=True)
        self.bus, self.frames, self.stop, self.late_s = bus, frames, stop, late_s
        self.late: list[list[float]] = []  # [first, last] monotonic time of each run of late frames
        self.late_max_s = 0.0
        self.sent = 0

    def run(self) -> None:
        """Frames due within :data:`BATCH_S` go out together (a controller's FIFO read in one go), stamped
        with their own times: fewer wake-ups of this process's threads, the same stamps for the service."""
        t_first = self.frames[0][0]
        span = self.frames[-1][0] - t_first + 0.01
        start_mono, start_wall = time.monotonic(), time.time()
        for lap in itertools.count():
            for t, fid, data in self.frames:
                if self.stop.is_set():
                    return
                offset = lap * span + t - t_first
                ahead = offset - (time.monotonic() - start_mono)
                if ahead > BATCH_S:
                    time.sleep(ahead)
                msg = can.Message(timestamp=start_wall + offset, arbitration_id=fid, is_extended_id=False,
                                  data=data)
                self._send(msg, start_mono + offset)

    def _send(self, msg: can.Message, due_mono: float) -> None:
        now = time.monotonic()
        if now - due_mono > self.late_s:
            self.late_max_s = max(self.late_max_s, now - due_mono)
            if self.late and now - self.late[-1][1] < 0.05:
                self.late[-1][1] = now
            else:
                self.late.append([now, now])
        with contextlib.suppress(can.CanError):
            self.bus.send(msg)
            self.sent += 1


def run_soak(seconds: float, *, rate_x: int = 10, seed: int = 1, sample_s: float = 5.0,
             warmup_s: float | None = None, max_gap_periods: float = 3.0, iface: str | None = None,
             progress: bool = False) -> SoakResult:
    """Run the soak for ``seconds`` of wall clock; see the module's docstring."""
    interface, channel = ("virtual", f"slope-soak-{os.getpid()}") if iface is None else ("socketcan", iface)
    cfg = load_config(overrides={"bus": {"interface": interface, "channel": channel}})
    runtime = build_runtime(cfg)
    period_s = cfg.output.period_ms / 1000.0
    warm = warmup_s if warmup_s is not None else min(60.0, 0.2 * seconds)
    res = SoakResult(seconds, rate_x, period_s, warm)
    frames = drive_frames(rate_x, seed)
    # virtual: the car's frames keep their stamps (SocketCAN stamps them itself)
    extra: dict[str, Any] = {"preserve_timestamps": True} if iface is None else {}
    peer = can.Bus(interface=interface, channel=channel, receive_own_messages=False, **extra)

    def published(est: Estimate) -> None:  # in the service's thread
        res.reasons[f"{est.status.word}: {est.reason}" if est.reason else est.status.word] += 1

    svc = Service(lambda: runtime, on_publish=published)
    proc: subprocess.Popen[bytes] | None = None
    pid = "self"
    if iface is not None:  # the real daemon process; this one is the car and the consumer
        proc = subprocess.Popen([sys.executable, "-m", "slope_daemon.cli", "--iface", iface],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        pid = str(proc.pid)
    stop = threading.Event()
    car = _Car(peer, frames, stop, period_s)
    errors: list[BaseException] = []

    def serve() -> None:
        try:
            svc.run()
        except BaseException as exc:  # reported by the main thread
            errors.append(exc)

    checker = FrameChecker()
    gaps = Gaps(max_gap_periods * period_s)

    def consume() -> None:
        while not stop.is_set():
            msg = peer.recv(0.1)
            if msg is not None and msg.arbitration_id == runtime.encoder.frame_id and len(msg.data) == 8:
                f = checker.check(bytes(msg.data))
                gaps.add(msg.timestamp, wall_offset_s())
                res.statuses[Status(f.status).word if f.status <= Status.FAULT else "reserved"] += 1

    loop = threading.Thread(target=serve, name="soak-service", daemon=True)
    consumer = threading.Thread(target=consume, name="soak-consumer", daemon=True)
    try:
        if proc is None:
            loop.start()
        consumer.start()
        deadline = time.monotonic() + START_WAIT_S
        while gaps.n == 0:  # the clock starts at the service's first frame (a process starts slowly)
            if time.monotonic() > deadline or errors or (proc is not None and proc.poll() is not None):
                raise RuntimeError(f"the service did not publish within {START_WAIT_S:g} s")
            time.sleep(0.05)
        t0 = time.monotonic()
        cpu0, load0 = os.times(), os.getloadavg()[0]
        car.start()
        next_sample = t0
        while (now := time.monotonic()) < t0 + seconds and not errors:
            if proc is not None and proc.poll() is not None:
                raise RuntimeError(f"slope-daemon --iface {iface} ended with exit code {proc.returncode}")
            if now >= next_sample:
                waiting = getattr(svc.bus, "queue", None)  # the virtual bus's receive queue
                res.samples.append(dataclasses.replace(proc_sample(now - t0, pid), backlog=waiting.qsize()
                                                       if waiting is not None else -1))
                next_sample += sample_s
                if progress:
                    s = res.samples[-1]
                    print(f"{s.t_s:6.0f} s  rss {s.rss_kib} KiB  fds {s.fds}  threads {s.threads}  "
                          f"backlog {s.backlog}  in "
                          f"{svc.stats.frames_in if proc is None else car.sent}  out {gaps.n}",
                          file=sys.stderr, flush=True)
            time.sleep(min(0.5, max(0.0, next_sample - time.monotonic())))
        res.samples.append(proc_sample(time.monotonic() - t0, pid))
    finally:
        stop.set()
        svc.stop()
        if proc is not None:
            proc.terminate()
            proc.wait(10.0)
        for th in (car, loop, consumer):
            if th.ident is not None:  # started
                th.join(5.0)
        peer.shutdown()
    if errors:
        raise errors[0]
    res.seconds = time.monotonic() - t0
    cpu1 = os.times()
    res.cpu_share = (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / res.seconds
    res.load = (load0, os.getloadavg()[0])
    res.stale_unpublished = runtime.pipeline.stats.stale_unpublished
    res.frames_in, res.frames_out = (svc.stats.frames_in if proc is None else car.sent), gaps.n
    res.crc_errors, res.lost, res.repeated = checker.crc_errors, checker.lost_frames, checker.repeated
    gaps.judge(res, car.late, car.late_max_s, t0)
    return res


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m slope_daemon.tools.soak", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=600.0, help="how long to run (wall clock), s")
    p.add_argument("--rate", type=int, default=10, help="input frames per real frame (10: 10x the rate)")
    p.add_argument("--seed", type=int, default=1, help="the simulated drive's seed")
    p.add_argument("--sample-s", type=float, default=5.0, help="resource sample interval, s")
    p.add_argument("--warmup-s", type=float, default=None, help="default: 20%% of the run, at most 60 s")
    p.add_argument("--max-rss-growth-kib", type=int, default=2048)
    p.add_argument("--max-gap-periods", type=float, default=3.0)
    p.add_argument("--strict", action="store_true", help="also fail on gaps while the car was starved")
    p.add_argument("--iface", default=None, help="run the slope-daemon process on this SocketCAN interface")
    p.add_argument("--quiet", action="store_true", help="no progress line per sample")
    a = p.parse_args(argv)
    if a.seconds <= 0 or a.rate < 1 or a.sample_s <= 0:
        p.error("--seconds and --sample-s must be > 0, --rate >= 1")
    res = run_soak(a.seconds, rate_x=a.rate, seed=a.seed, sample_s=a.sample_s, warmup_s=a.warmup_s,
                   max_gap_periods=a.max_gap_periods, iface=a.iface, progress=not a.quiet)
    print(res.report())
    problems = res.problems(a.max_rss_growth_kib, a.strict)
    for line in problems:
        print(f"soak: FAILED: {line}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
