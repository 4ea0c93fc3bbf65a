"""Resource bounds: a flood of our frames at 10x their rate, and long logs.

- Flood: both inputs at ten times their DBC rate (accelerometer every 1 ms, speed every 2 ms) through the live
  loop (``on_message`` with ``now_s``, ``on_timer`` at ``next_deadline``): the traced memory does not grow
  after warm-up, and the output stays at one frame per output period (no queue, no extra frames).
- Long logs: replaying a candump log holds one frame at a time: the peak resident memory of
  ``slope-daemon replay`` on 50 000 lines is that on 5 000 lines.
"""

from __future__ import annotations

import math
import subprocess
import sys
import tracemalloc
from collections.abc import Iterator
from pathlib import Path

import can

from slope_daemon.service.frameclock import FrameClock

from .test_robustness import CLEAN, _pipeline

FLOOD_S = 4.0
LOG_LINES = 50_000


def _flood(seconds: float) -> Iterator[tuple[float, int, bytes]]:
    """(relative time, id, payload): every clean frame repeated 10 times within its own period."""
    lap = CLEAN[-1][0] + 0.01
    k = 0
    while True:
        for tf, fid, data in CLEAN:
            period = 0.01 if fid == 0x130 else 0.02
            t = k * lap + tf
            if t >= seconds:
                return
            for j in range(10):
                yield t + j * period / 10, fid, data
        k += 1


def test_a_flood_at_ten_times_the_rate_grows_no_memory_and_no_output() -> None:
    """The service's order of calls with its frame clock, frames made and dropped one at a time."""
    p = _pipeline("default")
    tau = [1000.0]
    clock = FrameClock(monotonic=lambda: tau[0], wall=lambda: tau[0] + 1.765e9)
    first_out, last_out, outputs, frames = math.nan, math.nan, 0, 0
    tracemalloc.start()
    try:
        for t, fid, data in _flood(FLOOD_S):
            while clock.to_monotonic(p.next_deadline()) <= 1000.0 + t:
                tau[0] = max(tau[0], clock.to_monotonic(p.next_deadline()))
                if p.on_timer(clock.now()).estimate is not None:
                    outputs += 1
                    last_out = tau[0]
            tau[0] = 1000.0 + t
            msg = can.Message(timestamp=tau[0] + 1.765e9, arbitration_id=fid, is_extended_id=False, data=data)
            clock.on_frame(msg.timestamp, tau[0])
            if p.on_message(msg, clock.now()).estimate is not None:
                outputs += 1
                last_out = tau[0]
            if outputs == 1 and first_out != first_out:
                first_out = tau[0]
            frames += 1
            if frames == 3000:
                before, _ = tracemalloc.get_traced_memory()
        after, _peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert frames > 10 * 140 * FLOOD_S * 0.9
    assert after - before < 32_000, f"{after - before} bytes more after {frames - 3000} more frames"
    rate = (outputs - 1) / (last_out - first_out)  # the output stays at 1 / 10 ms, whatever the input rate
    assert 97.0 < rate < 101.0, rate
    assert p.stats.frames_in == frames


def _long_log(path: Path, lines: int) -> None:
    with path.open("w") as fh:
        k = 0
        lap = CLEAN[-1][0] + 0.01
        while True:
            for tf, fid, data in CLEAN:
                if k >= lines:
                    return
                t = 1.765e9 + (k // len(CLEAN)) * lap + tf
                fh.write(f"({t:.6f}) can0 {fid:03X}#{data.hex().upper()}\n")
                k += 1


def _replay_maxrss_kib(path: Path, out: Path) -> int:
    """Peak resident memory (KiB) of ``slope-daemon replay path`` in its own process."""
    code = ("import resource, sys\nfrom slope_daemon.cli import main\n"
            "rc = main(['replay', sys.argv[1], '--out', sys.argv[2]])\n"
            "print(rc, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    proc = subprocess.run([sys.executable, "-c", code, str(path), str(out)], capture_output=True, text=True,
                          timeout=300, check=True)
    rc, kib = proc.stdout.split()
    assert rc == "0", proc.stderr
    return int(kib)


def test_a_long_log_replays_in_constant_memory(tmp_path: Path) -> None:
    """The peak RSS replaying LOG_LINES lines is that of replaying a tenth of them: the frames are not kept
    (held in memory, 0.5 KiB a frame would show as +20 MiB)."""
    short, long = tmp_path / "short.log", tmp_path / "long.log"
    _long_log(short, LOG_LINES // 10)
    _long_log(long, LOG_LINES)
    assert long.stat().st_size > 2_000_000
    short_kib = _replay_maxrss_kib(short, tmp_path / "short.csv")
    long_kib = _replay_maxrss_kib(long, tmp_path / "long.csv")
    assert long_kib < short_kib + 4096, (short_kib, long_kib)
    rows = (tmp_path / "long.csv").read_text().count("\n")
    assert rows > 0.9 * LOG_LINES / 1.5  # one row per output period: 100/s against 150 frames/s
