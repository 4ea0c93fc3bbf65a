"""The soak's judgement (:mod:`slope_daemon.tools.soakresult`) on made-up results and made-up clocks."""

from __future__ import annotations

import pytest

from slope_daemon.tools.soakresult import Gaps, Sample, SoakResult, WallSteps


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



class Clocks:
    """A wall clock and a monotonic clock that the test moves; ``step`` moves the wall clock alone."""

    def __init__(self) -> None:
        self.mono, self.wall_minus_mono = 100.0, 1.7e9

    def wall(self) -> float:
        return self.mono + self.wall_minus_mono

    def monotonic(self) -> float:
        return self.mono


def run_output(clocks: Clocks, steps: WallSteps, gaps: Gaps, seconds: float, period_s: float = 0.01,
               stall_at: float | None = None, stall_s: float = 0.0, step_at: float | None = None,
               step_s: float = 0.0) -> None:
    """Frames every ``period_s`` stamped by the wall clock, looked at by the consumer at each one."""
    end = clocks.mono + seconds
    while clocks.mono < end:
        clocks.mono += period_s
        if stall_at is not None and clocks.mono >= stall_at:
            clocks.mono += stall_s  # the service sent nothing meanwhile
            stall_at = None
        if step_at is not None and clocks.mono >= step_at:
            clocks.wall_minus_mono += step_s  # the wall clock jumps, the service went on
            step_at = None
        steps.look()
        gaps.add(clocks.wall(), clocks.wall() - clocks.monotonic())


def test_a_step_of_the_wall_clock_is_not_taken_for_a_gap_of_the_service() -> None:
    clocks = Clocks()
    steps, gaps = WallSteps(clocks.wall, clocks.monotonic), Gaps(0.03)
    t0 = clocks.mono
    run_output(clocks, steps, gaps, 100.0, step_at=t0 + 50.0, step_s=0.4)
    assert steps.steps == [(pytest.approx(t0 + 50.0, abs=0.011), pytest.approx(0.4))]
    res = made_up()
    gaps.judge(res, [], 0.0, t0, steps.steps)
    assert res.gaps == [(pytest.approx(50.0, abs=0.5), pytest.approx(0.41))]
    assert res.stepped == [(*res.gaps[0], pytest.approx(0.4))]
    assert res.problems(2048) == []
    assert "1 across a step of the wall clock" in res.report() and "+400.0 ms at 50.0 s" in res.report()


def test_a_stall_of_the_service_is_a_gap_even_with_a_small_wall_step_beside_it() -> None:
    clocks = Clocks()
    steps, gaps = WallSteps(clocks.wall, clocks.monotonic), Gaps(0.03)
    t0 = clocks.mono
    run_output(clocks, steps, gaps, 100.0, stall_at=t0 + 40.0, stall_s=0.3, step_at=t0 + 40.2, step_s=0.005)
    res = made_up()
    gaps.judge(res, [], 0.0, t0, steps.steps)
    assert len(steps.steps) == 1 and res.stepped == []  # 0.315 s less a 5 ms step is still a gap
    assert res.problems(2048) == ["output gap 315.0 ms at 40.0 s"]


def test_a_slew_below_the_step_size_is_not_a_step() -> None:
    clocks = Clocks()
    steps = WallSteps(clocks.wall, clocks.monotonic)
    for _ in range(1000):
        clocks.mono += 0.01
        clocks.wall_minus_mono += 0.0005e-3  # 500 ppm, far above NTP's slew limit
        steps.look()
    assert steps.steps == []
