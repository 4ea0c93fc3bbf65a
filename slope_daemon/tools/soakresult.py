"""What a soak (:mod:`slope_daemon.tools.soak`) measured, and its judgement.

Output gaps are measured on the ROAD_SLOPE frames' stamps. Those are wall-clock times (the virtual bus's
``time.time()`` at the send, SocketCAN's ``CLOCK_REALTIME`` kernel stamp), so a step of the machine's wall
clock (a VM resumed and resynchronised, an NTP step) shows as a gap, or a burst, that the service did not
make, and a step back can hide a real gap. So the consumer reads the wall clock against the monotonic one
(:func:`wall_offset_s`) at every frame, and :class:`Gaps` measures each gap on the monotonic clock: the
stamps' gap less the step of the wall clock between the two frames. A gap of the stamps that only a step
made is reported apart.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

WALL_STEP_S = 0.005  # a change of wall minus monotonic time larger than this between two frames is a step, s
CLEAN_READ_S = 0.0005  # a wall-clock reading is kept when the two monotonic reads around it are this close, s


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
    # gaps of the stamps over the limit that only a wall step made: (t since start, stamps' gap s, step s)
    stepped: list[tuple[float, float, float]] = field(default_factory=list)
    wall_steps: list[tuple[float, float]] = field(default_factory=list)  # (t since start, step s)
    max_gap_s: float = 0.0
    gap_p999_s: float = 0.0
    car_late_max_s: float = 0.0
    crc_errors: int = 0
    lost: int = 0
    repeated: int = 0
    statuses: Counter[str] = field(default_factory=Counter)  # as the consumer decoded them
    reasons: Counter[str] = field(default_factory=Counter)  # "status: reason" as published (in process)
    cpu_share: float = 0.0  # CPU time of this process / wall time
    load: tuple[float, float] = (0.0, 0.0)  # 1-minute load average at the start and at the end
    stale_unpublished: int = 0  # frames that came too late to be published (the pipeline's count)

    def after_warmup(self) -> list[Sample]:
        return [s for s in self.samples if s.t_s >= self.warmup_s]

    def judged_gaps(self, strict: bool = False) -> list[tuple[float, float]]:
        """The gaps over the limit that are the service's (on the monotonic clock): after the warm-up, and
        not while the car was starved too (unless ``strict``)."""
        return [g for g in self.gaps if g[0] >= self.warmup_s and (strict or g not in self.starved)]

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
        for t, gap in self.judged_gaps(strict)[:5]:
            out.append(f"output gap {gap * 1e3:.1f} ms at {t:.1f} s")
        if self.frames_out == 0:
            out.append("no output at all")
        return out

    def report(self) -> str:
        late = self.after_warmup() or self.samples[-1:]
        rss = [s.rss_kib for s in late]
        out_rate = self.frames_out / self.seconds if self.seconds > 0 else 0.0
        steps = ", ".join(f"{s * 1e3:+.1f} ms at {t:.1f} s" for t, s in self.wall_steps[:8]) or "none"
        lines = [
            f"soak: {self.seconds:.0f} s at {self.rate_x}x the input rate: {self.frames_in} frames in "
            f"({self.frames_in / self.seconds:.0f}/s), {self.frames_out} out ({out_rate:.1f}/s)",
            f"after the {self.warmup_s:.0f} s warm-up ({len(late)} samples): RSS {min(rss)}-{max(rss)} KiB "
            f"(last - first {rss[-1] - rss[0]:+d}), fds {sorted({s.fds for s in late})}, threads "
            f"{sorted({s.threads for s in late})}, receive backlog at most "
            f"{max(s.backlog for s in late)} frames",
            f"output gaps: max {self.max_gap_s * 1e3:.1f} ms, 99.9th percentile "
            f"{self.gap_p999_s * 1e3:.1f} ms; {len(self.gaps)} over the limit ({len(self.starved)} while the "
            f"car was starved too, {sum(t < self.warmup_s for t, _g in self.gaps)} in the warm-up; the car "
            f"was late by {self.car_late_max_s * 1e3:.0f} ms at worst); {len(self.stepped)} more of the "
            f"stamps only made by a step of the wall clock",
            f"wall clock against the monotonic clock: {len(self.wall_steps)} steps ({steps})",
            f"CPU: this process {self.cpu_share:.0%} of one core; load average {self.load[0]:.1f} at the "
            f"start, {self.load[1]:.1f} at the end ({os.cpu_count()} CPUs); stale frames not published "
            f"{self.stale_unpublished}",
            f"frames: {self.crc_errors} CRC errors, {self.lost} lost, {self.repeated} repeated counters; "
            f"status {dict(self.statuses)}",
        ]
        if self.reasons:
            lines.append("published: " + ", ".join(f"{k} {v}" for k, v in self.reasons.most_common()))
        return "\n".join(lines)


def wall_offset_s(wall: Callable[[], float] = time.time,
                  monotonic: Callable[[], float] = time.monotonic) -> float:
    """Wall-clock minus monotonic time now, s: the wall clock read between two monotonic reads, against
    their midpoint, read again (up to 3 times) when the thread was preempted between them (the reads then
    differ by milliseconds, which would look like a step)."""
    offset = math.nan
    for _ in range(3):
        m1 = monotonic()
        w = wall()
        m2 = monotonic()
        offset = w - 0.5 * (m1 + m2)
        if m2 - m1 <= CLEAN_READ_S:
            break
    return offset


class Gaps:
    """The spacing of the output frames on the monotonic clock, in constant memory: a 1 ms histogram to 2 s,
    the maximum, and the gaps over ``limit_s`` (rare, kept). Each frame comes with its wall stamp and the
    wall clock's offset from the monotonic one when it was received (:func:`wall_offset_s`); a change of the
    offset by more than :data:`WALL_STEP_S` between two frames is a step of the wall clock, taken off that
    gap (smaller changes are reading noise: the gap is the stamps')."""

    BINS = 2000

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.n = 0
        self.last = math.nan
        self.last_offset = math.nan
        self.max_s = 0.0
        self.hist = [0] * (self.BINS + 1)
        self.over: list[tuple[float, float]] = []  # (monotonic time of the frame before, gap s)
        self.stepped: list[tuple[float, float, float]] = []  # (the same, the stamps' gap s, wall step s)
        self.steps: list[tuple[float, float]] = []  # (monotonic time of the frame after, wall step s)

    def add(self, stamp: float, wall_offset_s: float = 0.0) -> None:
        """One frame's wall stamp, and wall minus monotonic time when it was received."""
        self.n += 1
        stamps_gap = stamp - self.last
        step = wall_offset_s - self.last_offset
        step = step if abs(step) > WALL_STEP_S else 0.0  # (NaN for the first frame: 0)
        self.last, self.last_offset = stamp, wall_offset_s
        if step:
            self.steps.append((stamp - wall_offset_s, step))
        gap = stamps_gap - step  # on the monotonic clock
        if not gap >= 0.0:  # the first frame (NaN) or a stamp going back
            return
        self.max_s = max(self.max_s, gap)
        self.hist[min(self.BINS, int(gap * 1000.0))] += 1
        start = stamp - wall_offset_s - gap  # the frame before, on the monotonic clock
        if gap > self.limit_s:
            self.over.append((start, gap))
        elif stamps_gap > self.limit_s:
            self.stepped.append((start, stamps_gap, step))

    def quantile_s(self, q: float) -> float:
        total, seen = sum(self.hist), 0
        for i, count in enumerate(self.hist):
            seen += count
            if seen >= q * total:
                return (i + 1) / 1000.0
        return 0.0

    def judge(self, res: SoakResult, late: list[list[float]], late_max_s: float, t0: float) -> None:
        """Into ``res``: the gaps (since the monotonic ``t0``), which of them the car shared (``late``: its
        [first, last] monotonic times of late frames), the stamps' gaps only a wall step made, the steps."""
        res.max_gap_s, res.gap_p999_s, res.car_late_max_s = self.max_s, self.quantile_s(0.999), late_max_s
        res.wall_steps = [(t - t0, s) for t, s in self.steps]
        res.stepped = [(t - t0, gap, s) for t, gap, s in self.stepped]
        for start, gap in self.over:
            res.gaps.append((start - t0, gap))
            if any(first - 0.05 <= start + gap and start <= last + 0.05 for first, last in late):
                res.starved.append(res.gaps[-1])
