"""The soak (:mod:`slope_daemon.tools.soak`): its judgement on made-up results, then a short real run.

The long run (10 minutes and more) is a command in README "Tests"; here 20 s of the live service with its
inputs at 10x their rate. On a loaded 2-core machine the real-time bounds are generous (the judgement of
gaps against the car's own lateness is tested on made-up results); descriptors, threads, CRC and counters
are exact.
"""

from __future__ import annotations

import itertools
import statistics

import pytest

from slope_daemon.pipeline.schedule import BURST
from slope_daemon.tools.soak import drive_frames, main, run_soak

RUN_S = 20.0
WARMUP_S = 6.0


def test_the_drive_at_ten_times_the_rate_is_new_samples_not_repeats() -> None:
    frames = drive_frames(10, 1)
    by_id: dict[int, list[tuple[float, bytes]]] = {}
    for t, fid, data in frames:
        by_id.setdefault(fid, []).append((t, data))
    accel, speed = sorted(by_id.values(), key=len, reverse=True)[:2]  # Accelerometer, then WheelSpeeds

    def spacing_s(stream: list[tuple[float, bytes]]) -> float:
        return statistics.median(b[0] - a[0] for a, b in itertools.pairwise(stream))

    assert spacing_s(accel) == pytest.approx(0.001, rel=0.05)
    assert spacing_s(speed) == pytest.approx(0.002, rel=0.05)
    repeated = sum(a[1] == b[1] for a, b in itertools.pairwise(accel))
    assert repeated < 0.01 * len(accel)  # each frame its own sample (its counter moves at least)


def test_a_short_soak_of_the_live_service_at_ten_times_the_input_rate() -> None:
    res = run_soak(RUN_S, rate_x=10, sample_s=1.0, warmup_s=WARMUP_S)
    report = res.report()
    print(report)
    late = res.after_warmup()
    assert len(late) >= 10, report
    assert len({s.fds for s in late}) == 1 and len({s.threads for s in late}) == 1, report
    assert late[-1].rss_kib - min(s.rss_kib for s in late) < 8192, report  # generous: 20 s, a loaded machine
    assert (res.crc_errors, res.lost, res.repeated) == (0, 0, 0), report
    # the inputs really came at a multiple of the real rate (150 frames/s), the output stayed at its period
    assert res.frames_in > 3 * 150 * res.seconds, report
    # at most: one per period, the schedule's saved-up tokens, and the frames before the clock started (the
    # wait for the first one looks every 50 ms)
    assert 0.3 * 100 * res.seconds < res.frames_out <= 100 * res.seconds + BURST + 5, report
    assert res.max_gap_s < 2.0, report  # generous; the judged bound is the long run's (README "Tests")
    assert res.statuses["valid"] > 0.3 * res.frames_out, report


def test_the_command_line_refuses_nonsense(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--seconds", "0"])
    assert exc.value.code == 2 and "--seconds" in capsys.readouterr().err
