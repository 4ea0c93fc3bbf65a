"""segments.py: the one rule that cuts a log's clock into segments, and every offline tool on logs cut by it.

- The rule, on generated sequences of times (steps back and forward of many sizes, jitter, gaps, equal
  times, non-finite times), against a plain restatement of it; ``replay`` keeps the same latest time.
- ``check``, ``replay --smooth``, ``calibrate`` and ``tune`` through :func:`slope_daemon.cli.main` on a
  simulated drive with one clock step back or forward (1 s .. 3 days, at a seeded random position), a
  silence, all timestamps equal, and a single frame: no traceback, the documented exit code, memory (the
  address space may grow by 300 MiB) and time bounded, and the results on the longest segment those of a
  log of that segment alone.
"""

from __future__ import annotations

import math
import resource
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from slope_daemon.cli import main
from slope_daemon.config import load_config
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.pipeline.segments import BACKWARD_JUMP_S, MAX_GAP_S, ClockSegments, segment_ids
from slope_daemon.sim import messages, simulate, write_candump
from slope_daemon.tools.check import run_check
from slope_daemon.tools.replay import estimates, segmented_estimates

Frame = tuple[float, int, bytes]
GROWTH_LIMIT_B = 300 * 2**20
TIME_LIMIT_S = 120.0
DAY_S = 86400.0


def _reference(times: list[float]) -> list[int]:
    """The rule restated: a new segment when the time is more than BACKWARD_JUMP_S before, or more than
    MAX_GAP_S after, the latest time of the current one; a non-finite time stays where it is."""
    out: list[int] = []
    k, latest = -1, -math.inf
    for t in times:
        if math.isfinite(t):
            if t < latest - BACKWARD_JUMP_S or t - latest > MAX_GAP_S:
                k, latest = k + 1, t
            latest = max(latest, t)
        out.append(max(k, 0))
    return out


def _times(rng: np.random.Generator) -> list[float]:
    t, out = float(rng.uniform(-1e9, 2e9)), []
    for _ in range(int(rng.integers(1, 300))):
        kind = rng.integers(0, 7)
        if kind == 0:
            t += float(rng.choice([-1, 1])) * float(10.0 ** rng.uniform(-0.5, 5.5))  # a clock step
        elif kind == 1:
            t += float(rng.uniform(-BACKWARD_JUMP_S, 0.0))  # jitter back
        elif kind == 2:
            out.append(float(rng.choice([math.nan, math.inf, -math.inf])))
        elif kind != 3:  # kind 3: the same time again
            t += float(rng.uniform(0.0, 0.05))
        out.append(t)
    return out


@pytest.mark.parametrize("seed", range(40))
def test_the_rule_on_generated_times(seed: int) -> None:
    times = _times(np.random.default_rng(seed))
    assert segment_ids(times).tolist() == _reference(times)
    clock = ClockSegments()
    for t in times:
        clock.see(t)
    finite = [t for t in times if math.isfinite(t)]
    ids = [k for k, t in zip(_reference(times), times, strict=True) if math.isfinite(t)]
    for k in range(clock.index + 1):  # each segment's earliest and latest time, and no hole over MAX_GAP_S
        mine = sorted(t for t, j in zip(finite, ids, strict=True) if j == k)
        assert (clock.first_s[k], clock.last_s[k]) == (mine[0], mine[-1])
        assert not np.any(np.diff(mine) > MAX_GAP_S)
    assert clock.durations_s.sum() <= MAX_GAP_S * len(finite)  # memory follows the frames, not the span


# --- the tools ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def drive() -> list[Frame]:
    return list(simulate("flat-calibration", 3).frames)


def _cases() -> list[tuple[str, float]]:
    """(kind, size): clock steps back and forward from 1 s to 3 days, a silence, and the degenerate logs."""
    sizes = np.geomspace(1.0, 3 * DAY_S, 4).tolist()
    return ([("back", s) for s in sizes] + [("forward", s) for s in sizes]
            + [("silence", 5.0), ("equal", 0.0), ("single", 0.0)])


def _stepped(frames: list[Frame], kind: str, size: float, seed: int) -> tuple[list[Frame], list[Frame]]:
    """The drive with the clock step ``kind``/``size`` at a seeded random frame; and its longest segment."""
    if kind == "equal":
        return [(frames[0][0], fid, data) for _, fid, data in frames], []
    if kind == "single":
        return [next(f for f in frames if f[1] == 0x130)], []
    cut = int(len(frames) * np.random.default_rng(seed).uniform(0.25, 0.75))
    shift = -size if kind == "back" else size
    out = frames[:cut] + [(t + shift, fid, data) for t, fid, data in frames[cut:]]
    return out, max(out[:cut], out[cut:], key=lambda part: part[-1][0] - part[0][0])


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``main(argv)`` with at most :data:`GROWTH_LIMIT_B` more address space than the test has (a larger
    allocation is a MemoryError out of ``main``, failing the test), in :data:`TIME_LIMIT_S`."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    vm_b = int(Path("/proc/self/statm").read_text().split()[0]) * resource.getpagesize()
    resource.setrlimit(resource.RLIMIT_AS, (vm_b + GROWTH_LIMIT_B, hard))
    start = time.monotonic()
    try:
        code = main(argv)
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    elapsed = time.monotonic() - start
    out, err = capsys.readouterr()
    assert "Traceback" not in err and len(err.strip().splitlines()) <= 1, err
    assert elapsed < TIME_LIMIT_S, f"{argv[0]}: {elapsed:.0f} s"
    return code, out, err


def _log(tmp_path: Path, frames: list[Frame], name: str) -> Path:
    path = tmp_path / f"{name}.log"
    write_candump(frames, path, "can0")
    return path


CASES = _cases()


@pytest.mark.parametrize(("kind", "size"), CASES, ids=[f"{k}-{s:.0f}" for k, s in CASES])
def test_check_smooth_and_calibrate_on_a_stepped_clock(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       drive: list[Frame], kind: str, size: float) -> None:
    frames, longest = _stepped(drive, kind, size, CASES.index((kind, size)))
    log = _log(tmp_path, frames, "stepped")
    degenerate = not longest

    code, report, _ = _run(["check", str(log)], capsys)
    assert code == 0  # a report, whatever it found
    last = report.strip().splitlines()[-1]
    warnings = [line for line in report.splitlines() if line.startswith("WARNING ")]
    assert (last == "no problems found") == (not warnings)
    if kind == "back":
        assert "time: 2 segments of the log's clock (1 step back" in report and "CLOCK" in last
    if kind in ("forward", "silence"):
        assert "time: 2 segments of the log's clock (0 steps back, 1 forward" in report
    if degenerate:
        assert "NEVER VALID" in last or "NO ESTIMATE" in last
    else:  # the cross-check is pooled over the segments: as on the unstepped drive
        assert _correlation(report) == pytest.approx(_correlation(run_check(load_config(), _log(
            tmp_path, drive, "clean"))), abs=0.05)

    csv = tmp_path / "smooth.csv"
    code, _, err = _run(["replay", str(log), "--smooth", "--out", str(csv)], capsys)
    assert code == (9 if degenerate else 0), err
    toml = tmp_path / "cal.toml"
    code, _, err = _run(["calibrate", str(log), "--out", str(toml)], capsys)
    assert code == (10 if degenerate else 0), err
    if degenerate:
        assert "too short" in err
        return
    # the results on the longest segment are those of a log of that segment alone
    alone = _log(tmp_path, longest, "alone")
    alone_toml, alone_csv = tmp_path / "alone.toml", tmp_path / "alone.csv"
    assert _run(["calibrate", str(alone), "--out", str(alone_toml)], capsys)[0] == 0
    assert _calibration(toml) == _calibration(alone_toml)
    assert _run(["replay", str(alone), "--smooth", "--out", str(alone_csv)], capsys)[0] == 0
    t, slope = _slopes(csv)
    ta, sa = _slopes(alone_csv)
    second = longest[-1] == frames[-1]  # the longest segment is the part after the step
    t_after = frames[len(frames) - len(longest) if second else len(longest)][0]  # the first time after it
    after = (t < np.maximum.accumulate(t) - BACKWARD_JUMP_S) if kind == "back" else t >= t_after
    step = int(np.argmax(after))
    rows = np.arange(len(t))
    mine = rows >= step if second else rows < step  # the rows of the longest segment
    inside = mine & (t > ta[0] + 1.0) & (t < ta[-1] - 1.0)
    assert inside.sum() > 0.5 * len(ta)
    assert np.max(np.abs(slope[inside] - np.interp(t[inside], ta, sa))) < 0.05


def _correlation(report: str) -> float:
    return float(report.split("correlation of acceleration with dv/dt ")[1].split()[0])


def _calibration(path: Path) -> str:
    text = path.read_text(encoding="utf-8")
    return text[text.index("[calibration]"):]


def _slopes(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    rows = [line.split(",") for line in path.read_text(encoding="utf-8").splitlines()[1:]]
    return np.array([float(r[0]) for r in rows]), np.array([float(r[1]) for r in rows])


TUNE_CASES = [CASES[0], CASES[3], CASES[5], CASES[-2], CASES[-1]]  # back 1 s, 3 days, forward 64 s, ...


@pytest.mark.parametrize(("kind", "size"), TUNE_CASES, ids=[f"{k}-{s:.0f}" for k, s in TUNE_CASES])
def test_tune_on_a_stepped_clock(tmp_path: Path, capsys: pytest.CaptureFixture[str], drive: list[Frame],
                                 kind: str, size: float) -> None:
    short = [f for f in drive if f[0] < drive[0][0] + 30.0]  # 23 replays: a 30 s drive is enough
    frames, longest = _stepped(short, kind, size, CASES.index((kind, size)))
    code, report, err = _run(["tune", str(_log(tmp_path, frames, "stepped"))], capsys)
    if not longest:
        assert code == 9 and "too short to tune on" in err
        return
    assert code == 0, err
    _, alone, _ = _run(["tune", str(_log(tmp_path, longest, "alone"))], capsys)
    variances = [line for line in report.splitlines() if "variance" in line]
    assert len(variances) == 2 and variances == [line for line in alone.splitlines() if "variance" in line]
    assert "suggested (quietest with a lag of at most 1 s): " in report


@pytest.mark.parametrize("seed", range(4))
def test_each_replay_row_is_tagged_with_its_segment(drive: list[Frame], seed: int) -> None:
    """:func:`segmented_estimates`: the rows are :func:`estimates`'s, their segments ascend, and each row's
    time lies in its segment's frame times (the timer rows of a silence up to 1 s past its last frame)."""
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.choice(np.arange(100, len(drive) - 100), size=3, replace=False))
    shifts = rng.choice([-1, 1], size=3) * 10.0 ** rng.uniform(0.0, 6.0, size=3)
    offset = np.concatenate([[0.0], np.cumsum(shifts)])
    frames = [(t + offset[k], fid, data) for k, part in enumerate(np.split(np.arange(len(drive)), cuts))
              for t, fid, data in (drive[i] for i in part)]
    tagged = list(segmented_estimates(build_pipeline(load_config()), messages(frames)))
    assert [e for _, e in tagged] == list(estimates(build_pipeline(load_config()), messages(frames)))
    segs = [k for k, _ in tagged]
    assert segs == sorted(segs) and set(segs) == {0, 1, 2, 3}
    clock = ClockSegments()
    for t, _, _ in frames:
        clock.see(t)
    for k, e in tagged:
        assert clock.first_s[k] - BACKWARD_JUMP_S <= e.t <= clock.last_s[k] + MAX_GAP_S
