"""Soak: the live service for a long time with its inputs at ten times their rate, watched from outside.

``python -m slope_daemon.tools.soak --seconds 600`` runs the real :class:`Service` (built by
:func:`build_runtime`, the objects ``slope-daemon run`` runs) on python-can's ``virtual`` bus, in this
process, with two more threads: the car, which plays a simulated drive in real time with every frame sent
``--rate`` times within its own period (accelerometer every 1 ms, speed every 2 ms at 10x), and a consumer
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
starved; ``--strict`` fails on those too.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import math
import os
import statistics
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from slope_daemon import sim
from slope_daemon.canio.encode import FrameChecker
from slope_daemon.config import load_config
from slope_daemon.records import Status
from slope_daemon.service.daemon import build_runtime
from slope_daemon.service.loop import Service
from slope_daemon.sim.writer import Frame

SCENARIO = "demo"
BATCH_S = 0.005  # the car sends what is due within this together, s
START_WAIT_S = 120.0  # longest wait for the service's first frame, s


@dataclass(frozen=True)
class Sample:
    t_s: float  # since the start
    rss_kib: int
    fds: int
    threads: int
    backlog: int = -1  # frames waiting in the service's receive queue (virtual bus only; -1: unknown)


def proc_sample(t_s: float, pid: str = "self") -> Sample:
    """A process's resident memory, open descriptors and threads (Linux ``/proc/PID``)."""
    fields = {}
    with open(f"/proc/{pid}/status", encoding="ascii") as fh:
        for line in fh:
            key, _, value = line.partition(":")
            fields[key] = value.split()[0] if value.split() else ""
    return Sample(t_s, int(fields["VmRSS"]), len(os.listdir(f"/proc/{pid}/fd")), int(fields["Threads"]))


def faster(frames: Sequence[Frame], rate_x: int) -> list[Frame]:
    """Every frame ``rate_x`` times within its message's own period (the median spacing of that ID)."""
    by_id: dict[int, list[float]] = {}
    for t, fid, _d in frames:
        by_id.setdefault(fid, []).append(t)
    period = {fid: statistics.median(b - a for a, b in itertools.pairwise(ts)) for fid, ts in by_id.items()
              if len(ts) > 1}
    out = [(t + j * period.get(fid, 0.01) / rate_x, fid, data)
           for t, fid, data in frames for j in range(rate_x)]
    out.sort(key=lambda f: f[0])
    return out


@dataclass
class SoakResult:
    seconds: float  # wall clock run
    rate_x: int
    period_s: float  # output period
    warmup_s: float
    frames_in: int = 0  # as the service counted them
    frames_out: int = 0  # as the consumer received them
    samples: list[Sample] = field(default_factory=list)
    gaps: list[tuple[float, float]] = field(default_factory=list)  # (t since start, gap s) over the limit
    starved: list[tuple[float, float]] = field(default_factory=list)  # of those, while the car was late too
    max_gap_s: float = 0.0
    gap_p999_s: float = 0.0
    car_late_max_s: float = 0.0
    crc_errors: int = 0
    lost: int = 0
    repeated: int = 0
    statuses: Counter[str] = field(default_factory=Counter)
    cpu_share: float = 0.0  # CPU time of this process / wall time
    load: tuple[float, float] = (0.0, 0.0)  # 1-minute load average at the start and at the end
    stale_unpublished: int = 0  # frames that came too late to be published (the pipeline's count)

    def after_warmup(self) -> list[Sample]:
        return [s for s in self.samples if s.t_s >= self.warmup_s]

    def problems(self, max_rss_growth_kib: int, strict: bool = False) -> list[str]:
        out = []
        late = self.after_warmup()
        if len(late) < 2:
            out.append(f"too few samples after the warm-up ({len(late)})")
        else:
            for name in ("fds", "threads"):
                seen = sorted({getattr(s, name) for s in late})
                if len(seen) > 1:
                    out.append(f"{name} changed after the warm-up: {seen}")
            growth = late[-1].rss_kib - min(s.rss_kib for s in late)
            if growth > max_rss_growth_kib:
                out.append(f"resident memory grew {growth} KiB after the warm-up "
                           f"(limit {max_rss_growth_kib})")
        if self.crc_errors or self.lost or self.repeated:
            out.append(f"frames: {self.crc_errors} CRC errors, {self.lost} lost, {self.repeated} repeated")
        judged = [g for g in self.gaps if g[0] >= self.warmup_s and (strict or g not in self.starved)]
        for t, gap in judged[:5]:
            out.append(f"output gap {gap * 1e3:.1f} ms at {t:.1f} s")
        if self.frames_out == 0:
            out.append("no output at all")
        return out

    def report(self) -> str:
        late = self.after_warmup() or self.samples[-1:]
        rss = [s.rss_kib for s in late]
        out_rate = self.frames_out / self.seconds if self.seconds > 0 else 0.0
        return "\n".join([
            f"soak: {self.seconds:.0f} s at {self.rate_x}x the input rate: {self.frames_in} frames in "
            f"({self.frames_in / self.seconds:.0f}/s), {self.frames_out} out ({out_rate:.1f}/s)",
            f"after the {self.warmup_s:.0f} s warm-up ({len(late)} samples): RSS {min(rss)}-{max(rss)} KiB "
            f"(last - first {rss[-1] - rss[0]:+d}), fds {sorted({s.fds for s in late})}, threads "
            f"{sorted({s.threads for s in late})}, receive backlog at most "
            f"{max(s.backlog for s in late)} frames",
            f"output gaps: max {self.max_gap_s * 1e3:.1f} ms, 99.9th percentile "
            f"{self.gap_p999_s * 1e3:.1f} ms; {len(self.gaps)} over the limit ({len(self.starved)} while the "
            f"car was starved too, {sum(t < self.warmup_s for t, _g in self.gaps)} in the warm-up; the car "
            f"was late by {self.car_late_max_s * 1e3:.0f} ms at worst)",
            f"CPU: this process {self.cpu_share:.0%} of one core; load average {self.load[0]:.1f} at the "
            f"start, {self.load[1]:.1f} at the end ({os.cpu_count()} CPUs); stale frames not published "
            f"{self.stale_unpublished}",
            f"frames: {self.crc_errors} CRC errors, {self.lost} lost, {self.repeated} repeated counters; "
            f"status {dict(self.statuses)}",
        ])


class _Car(threading.Thread):
    """Plays the drive (looped) at ``rate_x`` times its frame rate; records when it was late by more than
    ``late_s`` (only then: the soak's own memory must stay flat too)."""

    def __init__(self, bus: can.BusABC, frames: Sequence[Frame], rate_x: int, stop: threading.Event,
                 late_s: float) -> None:
        super().__init__(name="soak-car", daemon=True)
        self.bus, self.frames, self.stop, self.late_s = bus, faster(frames, rate_x), stop, late_s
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
    drive = sim.simulate(SCENARIO, seed)
    # virtual: the car's frames keep their stamps (SocketCAN stamps them itself)
    extra: dict[str, Any] = {"preserve_timestamps": True} if iface is None else {}
    peer = can.Bus(interface=interface, channel=channel, receive_own_messages=False, **extra)
    svc = Service(lambda: runtime)
    proc: subprocess.Popen[bytes] | None = None
    pid = "self"
    if iface is not None:  # the real daemon process; this one is the car and the consumer
        proc = subprocess.Popen([sys.executable, "-m", "slope_daemon.cli", "--iface", iface],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        pid = str(proc.pid)
    stop = threading.Event()
    car = _Car(peer, drive.frames, rate_x, stop, period_s)
    errors: list[BaseException] = []

    def serve() -> None:
        try:
            svc.run()
        except BaseException as exc:  # reported by the main thread
            errors.append(exc)

    checker = FrameChecker()
    gaps = _Gaps(max_gap_periods * period_s)

    def consume() -> None:
        while not stop.is_set():
            msg = peer.recv(0.1)
            if msg is not None and msg.arbitration_id == runtime.encoder.frame_id and len(msg.data) == 8:
                f = checker.check(bytes(msg.data))
                gaps.add(msg.timestamp)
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
    gaps.judge(res, car, t0)
    return res


class _Gaps:
    """The spacing of the output frames' stamps, in constant memory: a 1 ms histogram to 2 s, the maximum,
    and the gaps over ``limit_s`` (rare, kept)."""

    BINS = 2000

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.n = 0
        self.last = math.nan
        self.max_s = 0.0
        self.hist = [0] * (self.BINS + 1)
        self.over: list[tuple[float, float]] = []  # (wall stamp of the frame before, gap s)

    def add(self, stamp: float) -> None:
        self.n += 1
        gap = stamp - self.last
        self.last = stamp
        if not gap >= 0.0:  # the first frame (NaN) or a stamp going back
            return
        self.max_s = max(self.max_s, gap)
        self.hist[min(self.BINS, int(gap * 1000.0))] += 1
        if gap > self.limit_s:
            self.over.append((stamp - gap, gap))

    def quantile_s(self, q: float) -> float:
        total, seen = sum(self.hist), 0
        for i, count in enumerate(self.hist):
            seen += count
            if seen >= q * total:
                return (i + 1) / 1000.0
        return 0.0

    def judge(self, res: SoakResult, car: _Car, t0: float) -> None:
        """Into ``res``: the gaps, and which of them the car shared (wall stamps to the monotonic clock)."""
        wall_to_mono = time.monotonic() - time.time()
        res.max_gap_s, res.gap_p999_s, res.car_late_max_s = self.max_s, self.quantile_s(0.999), car.late_max_s
        for a, gap in self.over:
            start = a + wall_to_mono
            res.gaps.append((start - t0, gap))
            if any(first - 0.05 <= start + gap and start <= last + 0.05 for first, last in car.late):
                res.starved.append(res.gaps[-1])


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
