"""Clock handling, in replay and live: what a time jump resets, what it keeps, and a CPU stall.

What the code does today (read from pipeline/core.py, estimation/default.py, service/frameclock.py,
service/loop.py):

- Time base: the frames' timestamps (SocketCAN: wall clock, so NTP steps it). Only our input frames move the
  pipeline's time base; timer slots do not (before the first frame, the first timer slot's clock is the
  reference).
- Pipeline (``_see_time``): frame time going back more than 0.2 s (``BACKWARD_JUMP_S``) is a clock step:
  ``stats.time_jumps += 1`` and the input ages, the publish grid and the start time are shifted by the
  step, so ages carry over from the latest present known in the old base (last frame, timer slot or the
  caller's ``now_s``): a silence before the step still counts. Smaller steps back are jitter. A forward jump
  is just time passing: the inputs time out (100 ms accel, 200 ms speed).
- Estimator (``default``): a sample more than 0.5 s (``BACK_RESET_S``) behind the state's time resets the
  filter (INIT until it re-converges); a forward gap of more than 1 s (``DefaultModel.gap_s``) resets
  speed, acceleration and slope; dt is the timestamp difference, 0 for a small step back (jitter).
  ``paper``/``paper-fixed`` use the paper's fixed step ``T``: time does not enter the filter at all, so
  nothing is reset.
- Live (service): a :class:`FrameClock` maps the process's monotonic clock onto the frame base (the largest
  ``stamp - receipt`` of the last second), and follows a step back as soon as the pipeline reports one.
  Frames older than one output period on arrival (a backlog after a stall) are processed but not published;
  missed timer slots are skipped, never sent in a burst.

The tests below step the clock +1 h, -1 h, +-0.5 s and repeat timestamps, in replay and live, and check:
no exception, finite output, the jump counted when it is one, no VALID while the inputs are stale, and VALID
again within a few seconds.
"""

from __future__ import annotations

import math

import can
import pytest

from slope_daemon.records import Status

from .test_robustness import CLEAN, Judge, LiveDriver, _pipeline, check_converged, run_replay_checked

STEPS = [3600.0, -3600.0, 0.5, -0.5, 0.0]
PROFILES = ("default", "paper", "paper-fixed")
AFTER_S, SETTLED_S = 4.0, 2.5  # clean traffic after a step; VALID and right from then on


def _drive(t0: float, seconds: float) -> list[can.Message]:
    """Clean traffic (a steady 5 deg grade) from ``t0``, repeated as needed."""
    out: list[can.Message] = []
    lap = CLEAN[-1][0] + 0.01
    k = 0
    while True:
        for tf, fid, data in CLEAN:
            t = t0 + k * lap + tf
            if t - t0 >= seconds:
                return out
            out.append(can.Message(timestamp=t, arbitration_id=fid, is_extended_id=False, data=data))
        k += 1


def _stepped(step_s: float) -> tuple[list[can.Message], can.Message]:
    """2.5 s of traffic, a clock step of ``step_s`` (0: every frame of the next second sent twice, duplicate
    stamps), then AFTER_S s; returns the frames and the first frame after the step."""
    before = _drive(1.765e9, 2.5)
    t1 = before[-1].timestamp + 0.005 + step_s
    after = _drive(t1, AFTER_S)
    if step_s == 0.0:
        dup = [can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id, data=m.data,
                           is_extended_id=False) for m in after[:150]]
        after = [x for pair in zip(after[:150], dup, strict=True) for x in pair] + after[150:]
    return before + after, after[0]


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("step_s", STEPS)
def test_replay_through_clock_steps(step_s: float, profile: str) -> None:
    frames, first_after = _stepped(step_s)
    p = _pipeline(profile)
    judge, outputs = run_replay_checked(p, frames, first_after)
    assert p.stats.time_jumps == (1 if step_s < -0.2 else 0)
    # converged again 2.5 s after the step (the drive restarts: truth is 5 deg)
    check_converged(outputs, first_after.timestamp, SETTLED_S)
    assert judge.outputs > 600


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("step_s", STEPS)
def test_live_through_clock_steps(step_s: float, profile: str) -> None:
    """The wall clock steps by ``step_s`` while the process clock runs on (the driver stamps each frame
    with the wall clock at its receipt)."""
    p = _pipeline(profile)
    drv = LiveDriver(p, Judge(slack_s=0.02))
    frames, first_after = _stepped(step_s)
    i_after = next(i for i, m in enumerate(frames) if m is first_after)
    t0, tau0 = frames[0].timestamp, drv.tau
    for i, m in enumerate(frames):
        if i == i_after:
            drv.wall_offset += step_s
            mark, t_resume = len(drv.outputs), drv.tau
        drv.at(tau0 + m.timestamp - t0 - (step_s if i >= i_after else 0.0), m)
    drv.timers_until(drv.tau + 0.05)
    assert p.stats.time_jumps == (1 if step_s < -0.2 else 0)
    check_converged(drv.outputs[mark:], t_resume, SETTLED_S)
    taus = [t for t, _e in drv.outputs]  # the cadence held: one frame per 10 ms of process time, no burst
    span = taus[-1] - taus[0]
    assert 0.9 * span / 0.01 < len(taus) < 1.1 * span / 0.01 + 2
    assert max(sum(1 for u in taus[i:i + 6] if u - t < 0.03) for i, t in enumerate(taus)) <= 4


# --- regressions: the pipeline bugs these properties found ----------------------------------------------

def _silence_then_clock_steps_back() -> tuple[list[can.Message], int]:
    """Traffic; both inputs stop; 2 s of silence; the clock steps back 1 h and speed frames alone return.
    Returns the frames and the index of the first one after the step."""
    frames = _drive(1.765e9, 2.5)
    t_back = frames[-1].timestamp + 2.0 - 3600.0
    back = [m for m in _drive(t_back, 1.0) if m.arbitration_id == 0x1A4]
    return frames + back, len(frames)


@pytest.mark.parametrize("profile", PROFILES)
def test_silence_then_step_back_does_not_make_a_stale_input_fresh(profile: str) -> None:
    """Was: the ages and the publish grid were shifted from the last *frame*, so after a silence and a step
    back the grid lay the silence's length in the future: live, nothing was published for that long."""
    frames, i_back = _silence_then_clock_steps_back()
    p = _pipeline(profile)
    judge, _outputs = run_replay_checked(p, frames, frames[0])  # the judge fails on a stale VALID
    assert p.stats.time_jumps == 1 and judge.valid > 0
    frames, i_back = _silence_then_clock_steps_back()
    drv = LiveDriver(_pipeline(profile), Judge(slack_s=0.02))
    t0, tau0 = frames[0].timestamp, drv.tau
    for i, m in enumerate(frames):
        if i == i_back:
            drv.wall_offset -= 3600.0
        drv.at(tau0 + m.timestamp - t0 + (3600.0 if i >= i_back else 0.0), m)
        if i == i_back:
            tau_back = drv.tau
    drv.timers_until(drv.tau + 0.2)
    after = [e for t, e in drv.outputs if t >= tau_back]
    assert 110 <= len(after) <= 125  # the cadence goes on (was: no frame for as long as the silence was)
    assert all(e.status is Status.INPUT_TIMEOUT and e.reason == "no accel" for e in after)


def test_first_frames_in_another_base_than_the_first_timer_slot() -> None:
    """Was: the first timer slot (served before any frame, on the wall clock) pinned the publish grid; frames
    stamped in an earlier base (the clock stepped back before they came, or an interface with its own time
    base) were never published again: silence on the bus."""
    for offset in (-3600.0, -1.765e9 + 50.0):
        drv = LiveDriver(_pipeline("default"), Judge(slack_s=0.02))
        drv.timers_until(drv.tau + 0.1)  # the service serves its first slots before any frame
        drv.wall_offset += offset
        tau0 = drv.tau
        frames = _drive(1.765e9, 3.0)
        for m in frames:
            drv.at(tau0 + m.timestamp - 1.765e9, m)
        late = [e for t, e in drv.outputs if t > tau0 + 2.0]
        assert 90 < len(late) < 110, (offset, len(late))
        assert late[-1].status is Status.VALID


def test_an_infinite_timestamp_does_not_stop_the_replay() -> None:
    """Was: a frame stamped +inf (not ours, so the pipeline never saw it) made replay serve a timer slot at
    +inf: one row at t = inf and no row after it."""
    frames = _drive(1.765e9, 3.0)
    frames.insert(100, can.Message(timestamp=math.inf, arbitration_id=0x130, is_extended_id=True, data=b""))
    p = _pipeline("default")
    _judge, outputs = run_replay_checked(p, frames, frames[0])
    assert all(math.isfinite(t) for t, _e in outputs)
    assert outputs[-1][0] > frames[-1].timestamp - 0.02 and 280 < len(outputs) < 310


# --- a CPU stall ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("profile", PROFILES)
def test_a_200_ms_stall_catches_up_without_a_burst_or_a_false_valid(profile: str) -> None:
    """The process stops for 200 ms: the frames of those 200 ms wait in the socket with their kernel stamps
    and are read as a backlog when it resumes (the service reads waiting frames before a due timer slot)."""
    p = _pipeline(profile)
    drv = LiveDriver(p, Judge(slack_s=0.02))
    frames = _drive(1.765e9, 4.0)
    t0, tau0 = frames[0].timestamp, drv.tau
    stall_from, stall_s = 2.0, 0.2
    backlog: list[tuple[float, can.Message]] = []
    for m in frames:
        rel = m.timestamp - t0
        if stall_from <= rel < stall_from + stall_s:
            backlog.append((tau0 + rel, m))
            continue
        if backlog:  # the process resumes: read the backlog (stamped when it arrived), then go on
            drv.tau = tau0 + stall_from + stall_s
            for tau_k, b in backlog:
                b.timestamp = tau_k + drv.wall_offset
                drv.clock.on_frame(b.timestamp, drv.tau)
                e = p.on_message(b, drv.tau + drv.clock.offset_s).estimate
                drv.judge.sample("accel" if b.arbitration_id == 0x130 else "speed", tau_k)
                drv._out(e)
            backlog = []
        drv.at(tau0 + rel, m)
    taus = [t for t, _e in drv.outputs]
    resumed = tau0 + stall_from + stall_s
    assert sum(1 for t in taus if resumed <= t < resumed + 0.03) <= 4  # no burst of stale frames
    assert p.stats.stale_unpublished >= 15
    assert not any(resumed - stall_s < t < resumed for t in taus)  # nothing while stopped
    after = [e for t, e in drv.outputs if t > resumed + 0.3]
    assert after and all(e.status is Status.VALID for e in after)
