"""Timing statistics for :mod:`slope_daemon.bench.run`: per-call samples in ns -> median, p99, p99.9, mean."""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

clock_ns = time.perf_counter_ns


@dataclass(frozen=True)
class Timing:
    """Distribution of one measured operation, microseconds."""

    n: int
    median_us: float
    p99_us: float
    p999_us: float
    mean_us: float


def percentile(sorted_ns: Sequence[int], q: float) -> float:
    """Nearest-rank percentile ``q`` (0..100) of already sorted samples."""
    if not sorted_ns:
        return math.nan
    k = max(0, min(len(sorted_ns) - 1, math.ceil(q * len(sorted_ns) / 100.0 - 1e-9) - 1))
    return float(sorted_ns[k])


def summarize(samples_ns: Sequence[int]) -> Timing:
    s = sorted(samples_ns)
    n = len(s)
    mean = sum(s) / n if n else math.nan
    return Timing(n, percentile(s, 50) / 1e3, percentile(s, 99) / 1e3, percentile(s, 99.9) / 1e3, mean / 1e3)


def time_each(fn: Callable[[], object], n: int, warmup: int = 200) -> Timing:
    """Time ``n`` single calls of ``fn`` (each call timed on its own, timer overhead subtracted)."""
    for _ in range(warmup):
        fn()
    overhead = timer_overhead_ns()
    out: list[int] = []
    append = out.append
    for _ in range(n):
        a = clock_ns()
        fn()
        append(clock_ns() - a - overhead)
    return summarize(out)


def time_batch_ns(fn: Callable[[], object], n: int) -> float:
    """Mean ns per call of ``fn`` over a batch of ``n`` calls (for sub-microsecond calls)."""
    for _ in range(min(n, 1000)):
        fn()
    a = clock_ns()
    for _ in range(n):
        fn()
    total = clock_ns() - a
    b = clock_ns()
    for _ in range(n):
        pass
    loop = clock_ns() - b
    return max(0.0, (total - loop) / n)


cpu_ns = time.thread_time_ns  # this thread's CPU time: not inflated when another process takes the core

_OVERHEAD: dict[Callable[[], int], int] = {}


def timer_overhead_ns(clock: Callable[[], int] = clock_ns) -> int:
    """Median cost of one ``clock`` pair around nothing (subtracted from single-call timings)."""
    if clock not in _OVERHEAD:
        s = []
        for _ in range(20000):
            a = clock()
            s.append(clock() - a)
        s.sort()
        _OVERHEAD[clock] = s[len(s) // 2]
    return _OVERHEAD[clock]


@contextmanager
def gc_mode(mode: str) -> Iterator[None]:
    """``enabled``: the interpreter's default collector; ``frozen``: ``gc.freeze()`` of everything built so
    far, collector still on (what a daemon does after start-up); ``disabled``: no collection at all."""
    was = gc.isenabled()
    gc.collect()
    if mode == "frozen":
        gc.freeze()
    if mode == "disabled":
        gc.disable()
    else:
        gc.enable()
    try:
        yield
    finally:
        if mode == "frozen":
            gc.unfreeze()
        if was:
            gc.enable()
        else:
            gc.disable()
