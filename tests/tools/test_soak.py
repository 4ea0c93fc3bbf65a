"""The soak (:mod:`slope_daemon.tools.soak`): its judgement on made-up results, then a short real run.

The long run (10 minutes and more) is a command in README "Tests"; here 20 s of the live service with its
inputs at 10x their rate. On a loaded 2-core machine the real-time bounds are generous (the judgement of
gaps against the car's own lateness is tested on made-up results); descriptors, threads, CRC and counters
are exact.
"""

from __future__ import annotations

import itertools

import pytest

from slope_daemon.tools.soak import Sample, SoakResult, faster, main, run_soak

RUN_S = 20.0
WARMUP_S = 6.0


def made_up(**kw: object) -> SoakResult:
    res = SoakResult(seconds=100.0, rate_x=10, period_s=0.01, warmup_s=20.0, frames_in=150_000,
                     frames_out=10_000)
    res.samples = [Sample(float(t), 50_000, 6, 5) for t in range(0, 101, 10)]
    for k, v in kw.items():
        setattr(res, k, v)
    return res


def test_the_judgement() -> None:
    assert made_up().problems(2048) == []
    flat = [Sample(float(t), 50_000 + (900 if t < 20 else 0), 7 if t < 20 else 6, 5)
            for t in range(0, 101, 10)]
    assert made_up(samples=flat).problems(2048) == []  # the warm-up may move
    grows = [Sample(float(t), 50_000 + 40 * t, 6, 5) for t in range(0, 101, 10)]
    assert made_up(samples=grows).problems(2048) == ["resident memory grew 3200 KiB after the warm-up "
                                                      "(limit 2048)"]
    leaks = [Sample(float(t), 50_000, 6 + (t >= 90), 5 + (t >= 50)) for t in range(0, 101, 10)]
    assert made_up(samples=leaks).problems(2048) == ["fds changed after the warm-up: [6, 7]",
                                                     "threads changed after the warm-up: [5, 6]"]
    assert made_up(crc_errors=1, lost=2).problems(2048) == ["frames: 1 CRC errors, 2 lost, 0 repeated"]
    gaps = [(5.0, 0.2), (40.0, 0.05), (60.0, 0.08)]  # one in the warm-up, one while the car starved too
    res = made_up(gaps=gaps, starved=[(60.0, 0.08)])
    assert res.problems(2048) == ["output gap 50.0 ms at 40.0 s"]
    assert res.problems(2048, strict=True) == ["output gap 50.0 ms at 40.0 s", "output gap 80.0 ms at 60.0 s"]
    assert made_up(frames_out=0).problems(2048) == ["no output at all"]


def test_faster_sends_every_frame_rate_times_within_its_own_period() -> None:
    frames = [(i * 0.01, 0x130, b"a") for i in range(5)] + [(i * 0.02, 0x1A4, b"s") for i in range(3)]
    out = faster(sorted(frames), 10)
    assert len(out) == 80
    assert [t for t, _f, _d in out] == sorted(t for t, _f, _d in out)
    acc = [t for t, fid, _d in out if fid == 0x130]
    spd = [t for t, fid, _d in out if fid == 0x1A4]
    assert [b - a for a, b in itertools.pairwise(acc)] == pytest.approx([0.001] * 49)
    assert [b - a for a, b in itertools.pairwise(spd)] == pytest.approx([0.002] * 29)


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
    assert 0.3 * 100 * res.seconds < res.frames_out <= 100 * res.seconds + 5, report
    assert res.max_gap_s < 2.0, report  # generous; the judged bound is the long run's (README "Tests")
    assert res.statuses["valid"] > 0.3 * res.frames_out, report


def test_the_command_line_refuses_nonsense(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--seconds", "0"])
    assert exc.value.code == 2 and "--seconds" in capsys.readouterr().err
