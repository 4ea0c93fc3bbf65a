"""The soak's judgement (:mod:`slope_daemon.tools.soakresult`) on made-up results and made-up clocks."""

from __future__ import annotations

import pytest

from slope_daemon.tools.soakresult import Gaps, Sample, SoakResult, wall_offset_s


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
    """A wall clock and a monotonic clock that the test moves (``wall_minus_mono``: the wall clock alone)."""

    def __init__(self) -> None:
        self.mono, self.wall_minus_mono = 100.0, 1.7e9

    def wall(self) -> float:
        return self.mono + self.wall_minus_mono

    def monotonic(self) -> float:
        return self.mono


Events = tuple[tuple[float, float], ...]


def run_output(clocks: Clocks, gaps: Gaps, seconds: float, period_s: float = 0.01, stalls: Events = (),
               steps: Events = ()) -> None:
    """Frames every ``period_s`` stamped by the wall clock, the offset read by the consumer at each one;
    ``stalls``: (at, s) the service sends nothing for s; ``steps``: (at, s) the wall clock jumps by s."""
    end = clocks.mono + seconds
    stalls_left, steps_left = list(stalls), list(steps)
    while clocks.mono < end:
        clocks.mono += period_s
        if stalls_left and clocks.mono >= stalls_left[0][0]:
            clocks.mono += stalls_left.pop(0)[1]
        if steps_left and clocks.mono >= steps_left[0][0]:
            clocks.wall_minus_mono += steps_left.pop(0)[1]
        gaps.add(clocks.wall(), wall_offset_s(clocks.wall, clocks.monotonic))


def judged(clocks: Clocks, **kw: object) -> SoakResult:
    gaps, t0 = Gaps(0.03), clocks.mono
    run_output(clocks, gaps, 100.0, **kw)  # type: ignore[arg-type]
    res = made_up()
    gaps.judge(res, [], 0.0, t0)
    return res


def test_a_step_of_the_wall_clock_is_not_taken_for_a_gap_of_the_service() -> None:
    clocks = Clocks()
    res = judged(clocks, steps=((clocks.mono + 50.0, 0.4),))
    # object: to mypy a pytest.approx(...) is no float, though it compares equal to one
    steps: list[tuple[object, object]] = [(pytest.approx(50.0, abs=0.011), pytest.approx(0.4))]
    stepped: list[tuple[object, object, object]] = [(pytest.approx(50.0, abs=0.02), pytest.approx(0.41),
                                                     pytest.approx(0.4))]
    assert res.wall_steps == steps
    assert res.gaps == [] and res.stepped == stepped
    assert res.max_gap_s == pytest.approx(0.01, abs=1e-6)  # stamps near 1.7e9 s: 0.2 us resolution
    assert res.problems(2048) == []
    report = res.report()
    assert "1 more of the stamps only made by a step" in report and "+400.0 ms at 50.0 s" in report


def test_a_stall_is_measured_on_the_monotonic_clock_whatever_the_wall_clock_does_meanwhile() -> None:
    t = Clocks().mono
    ahead = judged(Clocks(), stalls=((t + 40.0, 0.3),), steps=((t + 40.0, 0.02),))  # a step within it
    assert ahead.problems(2048) == ["output gap 310.0 ms at 40.0 s"] and ahead.stepped == []
    back = judged(Clocks(), stalls=((t + 40.0, 0.2),), steps=((t + 40.0, -0.15),))  # a step back hides 150 ms
    assert back.problems(2048) == ["output gap 210.0 ms at 40.0 s"]
    beside = judged(Clocks(), stalls=((t + 40.0, 0.1),), steps=((t + 40.5, 0.1),))  # a step 0.5 s after it
    assert beside.problems(2048) == ["output gap 110.0 ms at 40.0 s"]
    assert [round(g, 3) for _t, g, _s in beside.stepped] == [0.11]  # the step's own interval, apart


def test_a_slew_or_a_preempted_reading_is_not_a_step() -> None:
    clocks = Clocks()
    gaps = Gaps(0.03)
    for _ in range(1000):
        clocks.mono += 0.01
        clocks.wall_minus_mono += 0.0005e-3  # 500 ppm, far above NTP's slew limit
        gaps.add(clocks.wall(), wall_offset_s(clocks.wall, clocks.monotonic))
    assert gaps.steps == []
    reads = iter([10.0, 10.003, 10.0031, 10.0032])  # preempted for 3 ms between the first two reads

    def mono() -> float:
        return next(reads)

    assert wall_offset_s(lambda: 1000.00315, mono) == pytest.approx(990.0, abs=1e-9)  # the second reading
