"""What a soak (:mod:`slope_daemon.tools.soak`) measured, and its judgement.

Output gaps are measured on the ROAD_SLOPE frames' stamps. Those are wall-clock times (the virtual bus's
``time.time()`` at the send, SocketCAN's ``CLOCK_REALTIME`` kernel stamp), so a step of the machine's wall
clock (a VM resumed and resynchronised, an NTP step) shows as a gap, or a burst, that the service did not
make. :class:`WallSteps` watches the wall clock against the monotonic one; a gap across a step is judged by
what is left of it once the step is taken off, and reported apart.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

WALL_STEP_S = 0.002  # a change of wall minus monotonic time larger than this between two looks is a step, s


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
    stepped: list[tuple[float, float, float]] = field(default_factory=list)  # of those, (t, gap, wall step)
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
        """The gaps over the limit that are the service's: after the warm-up, not while the car was
        starved too (unless ``strict``), and not only made by a step of the wall clock."""
        stepped = {(t, gap) for t, gap, _s in self.stepped}
        return [g for g in self.gaps if g[0] >= self.warmup_s and (strict or g not in self.starved)
                and g not in stepped]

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
            f"car was starved too, {len(self.stepped)} across a step of the wall clock, "
            f"{sum(t < self.warmup_s for t, _g in self.gaps)} in the warm-up; the car was late by "
            f"{self.car_late_max_s * 1e3:.0f} ms at worst)",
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


class WallSteps:
    """Steps of the wall clock against the monotonic clock, seen by looking at both now and then: each
    look whose ``wall - monotonic`` moved by more than :data:`WALL_STEP_S` since the last records
    ``(monotonic time of the look, step s)``. A step is placed between two looks, so looks should come
    at least every half second."""

    def __init__(self, wall: Callable[[], float] = time.time,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self._wall, self._mono = wall, monotonic
        self.steps: list[tuple[float, float]] = []
        self.last_look = monotonic()
        self._offset = wall() - self.last_look

    def look(self) -> None:
        mono = self._mono()
        offset = self._wall() - mono
        if abs(offset - self._offset) > WALL_STEP_S:
            self.steps.append((mono, offset - self._offset))
        self._offset, self.last_look = offset, mono

    def to_mono(self, wall_s: float) -> float:
        """A wall-clock stamp in the monotonic clock, by the offset of the latest look."""
        return wall_s - self._offset


class Gaps:
    """The spacing of the output frames' stamps, in constant memory: a 1 ms histogram to 2 s, the maximum,
    and the gaps over ``limit_s`` (rare, kept)."""

    BINS = 2000

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.n = 0
        self.last = math.nan
        self.max_s = 0.0
        self.hist = [0] * (self.BINS + 1)
        self.over: list[tuple[float, float, float]] = []  # (stamp of the frame before, gap s, wall offset)

    def add(self, stamp: float, wall_offset_s: float = 0.0) -> None:
        """One frame's wall stamp; ``wall_offset_s``, wall minus monotonic time as last looked at, is
        kept with a gap over the limit (to place it on the monotonic clock as it was then)."""
        self.n += 1
        gap = stamp - self.last
        self.last = stamp
        if not gap >= 0.0:  # the first frame (NaN) or a stamp going back
            return
        self.max_s = max(self.max_s, gap)
        self.hist[min(self.BINS, int(gap * 1000.0))] += 1
        if gap > self.limit_s:
            self.over.append((stamp - gap, gap, wall_offset_s))

    def quantile_s(self, q: float) -> float:
        total, seen = sum(self.hist), 0
        for i, count in enumerate(self.hist):
            seen += count
            if seen >= q * total:
                return (i + 1) / 1000.0
        return 0.0

    def judge(self, res: SoakResult, late: list[list[float]], late_max_s: float, t0: float,
              steps: list[tuple[float, float]], step_slack_s: float = 0.6) -> None:
        """Into ``res``: the gaps (on the monotonic clock since ``t0``), which of them the car shared
        (``late``: its [first, last] monotonic times of late frames), and which a wall step made: a step
        within ``step_slack_s`` of the gap, with the gap less the step within the limit."""
        res.max_gap_s, res.gap_p999_s, res.car_late_max_s = self.max_s, self.quantile_s(0.999), late_max_s
        res.wall_steps = [(t - t0, s) for t, s in steps]
        for a, gap, offset in self.over:
            start = a - offset
            res.gaps.append((start - t0, gap))
            if any(first - 0.05 <= start + gap and start <= last + 0.05 for first, last in late):
                res.starved.append(res.gaps[-1])
            near = [s for t, s in steps if start - step_slack_s <= t <= start + gap + step_slack_s]
            if near and gap - sum(near) <= self.limit_s:
                res.stepped.append((start - t0, gap, sum(near)))
