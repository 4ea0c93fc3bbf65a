"""Hostile input over the whole frame -> estimate path, live and in replay (hypothesis, fixed budgets).

Each example is a script, 0-2 s of valid traffic and then 3-25 steps, run through
``build_pipeline(load_config())`` with the profile ``default``, ``paper`` or ``paper-fixed`` (drawn per
example), on the example vehicle (WheelSpeeds 0x1A4 20 ms, Accelerometer 0x130 10 ms). A step moves the
clock and then sends one of:

- 1-12 hostile frames on our IDs, 1 ms apart: any length 0-8 or a CAN FD length up to 64, a random
  payload or a real payload with flipped bits, as a data, remote, CAN FD or error frame (error classes
  bus-off and controller-restarted included), with the 29-bit flag set half of the time (an extended ID
  that aliases our 11-bit ID is not ours);
- a burst of 1-60 frames of valid traffic (the next frames of one noisy simulated drive, re-stamped from
  the current time, so that valid traffic stays physically consistent);
- nothing (time passes).

Timestamps (replay): +0-30 ms, duplicates, back by up to 0.2 s (jitter), back 0.5 s, forward 0.5 s (NTP
steps), +-1 h, gaps of 1-10 minutes, NaN and +-inf. Live, the same moves are made by a wall clock that
steps (SocketCAN stamps are wall-clock time) while the process clock runs on, with the service's
:class:`~slope_daemon.service.frameclock.FrameClock` and its loop order (``on_timer`` at ``next_deadline``,
``on_message`` with ``now_s``); a silence of minutes is served for 0.5 s and then skipped, as after a
suspended process. After the script: a controller restart (clears a bus-off) and 8 s of clean traffic on a
steady 5 deg grade.

Properties:

1. nothing raises; every output has finite slope, sigma and grade (and encodes as a ROAD_SLOPE frame, live);
2. never VALID while the inputs are missing, stale or implausible: an output at ``t`` is VALID only if a
   *good* accelerometer sample came within the accel timeout window (10 periods = 100 ms) before ``t``, a
   good speed sample within 200 ms, and no bus-off is pending. *Good* is judged by cantools, not by
   decode.py: classic data frame, standard ID, 8 bytes, ``LongAccelValid = 1``, raw value not the
   signal-not-available pattern, physical value inside the configured min/max. Replay ages are in log time,
   and across a step back of more than 0.2 s an age carries over (the pipeline's documented rule: the log
   cannot say how long the step took); live ages are in the process's own clock (+20 ms for the timer slot
   that separates a clock step from the frame before it);
3. after valid traffic resumes it converges again: the outputs of the last 1.5 s of the 8 s of clean
   traffic are all VALID and within 0.5 deg of the truth.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import can
import cantools
import numpy as np
import pytest
from cantools.database.can import Database
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from slope_daemon import resources
from slope_daemon.canio.bus import bus_event
from slope_daemon.canio.encode import Encoder
from slope_daemon.config import load_config
from slope_daemon.pipeline.core import Pipeline, build_pipeline
from slope_daemon.records import BusEvent, Estimate, Status, Step
from slope_daemon.service.frameclock import FrameClock
from slope_daemon.sim import simulate
from slope_daemon.tools.replay import estimates

ACCEL_ID, SPEED_ID = 0x130, 0x1A4
W_ACCEL_S, W_SPEED_S = 0.1, 0.2  # timeout_periods (10) x DBC cycle time
LIVE_SLACK_S = 0.02
LENGTHS = [*range(9), 12, 16, 20, 24, 32, 48, 64]
ERROR_CLASSES = [0x040, 0x100, 0x140, 0x004, 0x1FFFFFFF]
PROFILES = ("default", "paper", "paper-fixed")
SUFFIX_S, SETTLED_S, TOL_DEG = 8.0, 6.5, 0.5
EXAMPLES = 200
PHASES = [Phase.explicit, Phase.generate, Phase.shrink]  # no "explain": it imports a deprecated module

DB: Database = cantools.database.load_file(str(resources.dbc_path(resources.EXAMPLE_DBC)))  # type: ignore[assignment]
CFG = load_config()

_noisy = simulate("uphill", 2)
NOISY = [(t - _noisy.start_time_s, fid, bytes(d)) for t, fid, d in _noisy.frames]
STEPS = [(max(t - NOISY[i - 1][0], 0.0) if i else 0.01, fid, d) for i, (t, fid, d) in enumerate(NOISY)]
POOL = {fid: [d for _t, f, d in NOISY[:400] if f == fid][:50] for fid in (ACCEL_ID, SPEED_ID)}
_clean = simulate("grade-step", 1, clean=True)
_t0 = _clean.start_time_s + 20.0
CLEAN = [(t - _t0, fid, bytes(d)) for t, fid, d in _clean.frames if _t0 <= t < _t0 + SUFFIX_S]
TRUTH_T = _clean.truth["t"] - _t0
TRUTH_DEG = _clean.truth["slope_deg"]


# --- the independent judge of a frame -------------------------------------------------------------------

def good_kind(msg: can.Message) -> str | None:
    """'accel' or 'speed' when ``msg`` carries a trustworthy sample (judged with cantools), else None. Our
    inputs are 8-byte messages: a frame of 8 bytes carries them whatever its FD flag, and an FD-length frame
    (over 8 bytes) in its first 8."""
    if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or len(msg.data) < 8:
        return None
    return _good_payload(msg.arbitration_id, bytes(msg.data[:8]))


@functools.lru_cache(maxsize=20_000)
def _good_payload(fid: int, data: bytes) -> str | None:
    if fid == ACCEL_ID:
        raw: dict[str, Any] = DB.decode_message(  # type: ignore[assignment]
            ACCEL_ID, data, scaling=False, decode_choices=False)
        ok = raw["LongAccelValid"] == 1 and raw["LongAccel"] not in (2047, -2048)
        return "accel" if ok and CFG.accel.min <= raw["LongAccel"] * 0.01 <= CFG.accel.max else None
    if fid == SPEED_ID:
        raw = DB.decode_message(SPEED_ID, data, scaling=False, decode_choices=False)  # type: ignore[assignment]
        mps = raw["VehicleSpeed"] * 0.01 / 3.6
        return "speed" if raw["VehicleSpeed"] != 0xFFFF and CFG.speed.min <= mps <= CFG.speed.max else None
    return None


@dataclass
class Judge:
    """Ages of the last good samples and the bus-off state, from what the test sent."""

    slack_s: float
    good_accel: float = -math.inf
    good_speed: float = -math.inf
    bus_off: bool = False
    t_last: float = -math.inf
    present: float = -math.inf
    outputs: int = 0
    valid: int = 0

    def error_frame(self, err_class: int) -> None:
        if err_class & 0x040:
            self.bus_off = True
        if err_class & 0x100:
            self.bus_off = False

    def sample(self, kind: str | None, t: float) -> None:
        if not math.isfinite(t):  # dropped as "bad timestamp"
            return
        if kind == "accel":
            self.good_accel = t
        elif kind == "speed":
            self.good_speed = t

    def see(self, t: float) -> None:
        """Replay ages: across a step back of more than 0.2 s (from the last frame, or from the first timer
        slot before any frame) the ages carry over from the latest time the log showed (frame or slot)."""
        ref = self.t_last if self.t_last != -math.inf else self.present
        if t < ref - 0.2:
            delta = t - max(ref, self.present)
            self.good_accel += delta
            self.good_speed += delta
            self.t_last = self.present = t
        elif t > self.t_last:
            self.t_last = t

    def output(self, e: Estimate, t: float) -> None:
        self.outputs += 1
        self.present = max(self.present, e.t)
        assert math.isfinite(e.slope_rad) and math.isfinite(e.sigma_rad) and math.isfinite(e.grade_pct), e
        assert e.sigma_rad >= 0.0, e
        if e.status is not Status.VALID:
            return
        self.valid += 1
        assert not self.bus_off, f"VALID with a bus-off pending: {e}"
        age_a, age_s = t - self.good_accel, t - self.good_speed
        assert age_a <= W_ACCEL_S + self.slack_s, f"VALID, accel {age_a:.3f} s old: {e}"
        assert age_s <= W_SPEED_S + self.slack_s, f"VALID, speed {age_s:.3f} s old: {e}"


def check_converged(outputs: list[tuple[float, Estimate]], t_resume: float,
                    settled_s: float = SETTLED_S) -> None:
    """The outputs (those after the clean traffic began) of its last 1.5 s: VALID, within 0.5 deg (also
    after scripts that step the clock back: a missing-sample flag stamped before a step back no longer
    holds DEGRADED, see README "Bugs these tests found")."""
    late = [(t, e) for t, e in outputs if t - t_resume >= settled_s]
    assert len(late) >= 100, f"only {len(late)} outputs {settled_s} s or more after clean traffic resumed"
    for t, e in late:
        truth = float(np.interp(t - t_resume, TRUTH_T, TRUTH_DEG))
        assert e.status is Status.VALID, f"{t - t_resume:.2f} s after clean traffic resumed: {e}"
        assert abs(e.slope_deg - truth) < TOL_DEG, f"{e.slope_deg:.2f} deg vs truth {truth:.2f} deg: {e}"


# --- scripts --------------------------------------------------------------------------------------------

@st.composite
def hostile_frames(draw: st.DrawFn) -> dict[str, Any]:
    fid = draw(st.sampled_from([ACCEL_ID, SPEED_ID]))
    kind = draw(st.sampled_from(["data", "data", "data", "remote", "fd", "error"]))
    n = draw(st.sampled_from([8, 8, 8, *LENGTHS]))
    if draw(st.booleans()):
        base = draw(st.sampled_from(POOL[fid]))
        mask = draw(st.binary(min_size=8, max_size=8))
        data = bytes(a ^ b for a, b in zip(base, mask, strict=True))[:n].ljust(n, b"\0")
    else:
        data = draw(st.binary(min_size=n, max_size=n))
    if kind == "error":
        return {"arbitration_id": draw(st.sampled_from(ERROR_CLASSES)), "is_error_frame": True, "dlc": 8}
    return {"arbitration_id": fid, "is_extended_id": draw(st.booleans()), "data": data,
            "is_remote_frame": kind == "remote", "is_fd": kind == "fd"}


TIME_MOVES = st.one_of(
    st.tuples(st.just("step"), st.floats(0.0, 0.03)),
    st.tuples(st.just("step"), st.just(0.0)),  # duplicate timestamp
    st.tuples(st.just("jitter"), st.floats(-0.2, 0.0)),
    st.tuples(st.sampled_from(["clock"]), st.sampled_from([-0.5, 0.5, -3600.0, 3600.0])),
    st.tuples(st.just("gap"), st.floats(60.0, 600.0)),
    st.tuples(st.just("gap"), st.floats(0.1, 3.0)),
    st.tuples(st.just("broken"), st.sampled_from([math.nan, math.inf, -math.inf])),
)
BURST = st.tuples(st.just("clean"), st.integers(1, 60))
WHAT = st.one_of(st.lists(hostile_frames(), min_size=1, max_size=12), BURST, st.just("nothing"))
PREFIX = st.tuples(st.just(("step", 0.01)), st.tuples(st.just("clean"), st.integers(0, 200)))
SCRIPTS = st.builds(lambda first, rest: [first, *rest], PREFIX,
                    st.lists(st.tuples(TIME_MOVES, WHAT), min_size=3, max_size=25))


def _msg(t: float, spec: dict[str, Any]) -> can.Message:
    return can.Message(timestamp=t, check=False, **spec)


def _burst(t: float, n: int, start: int) -> Iterator[tuple[float, can.Message]]:
    """``n`` frames of the noisy drive from index ``start``, shifted to begin just after ``t``."""
    t_k = t + 0.001
    for i in range(start, start + n):
        dt, fid, data = STEPS[i % len(STEPS)]
        t_k += dt if i > start else 0.0
        yield t_k, can.Message(timestamp=t_k, arbitration_id=fid, is_extended_id=False, data=data)


def _tail(t: float) -> Iterator[tuple[float, can.Message]]:
    yield t, can.Message(timestamp=t, arbitration_id=0x100, is_error_frame=True, dlc=8)
    for tf, fid, data in CLEAN:
        t_k = t + 0.001 + tf
        yield t_k, can.Message(timestamp=t_k, arbitration_id=fid, is_extended_id=False, data=data)


def _pipeline(profile: str) -> Pipeline:
    """The profile's pipeline. These tests judge when VALID may be published (fresh inputs, no bus-off): the
    paper's sigma (57 deg: its Q = I) keeps its profiles DEGRADED "uncertain" at the default
    ``[output] valid_sigma_deg``, so for them the sigma check is turned off (90 deg; it is tested in
    test_core.py) and their VALID is judged as before."""
    output = {} if profile == "default" else {"output": {"valid_sigma_deg": 90.0}}
    return build_pipeline(load_config(None, overrides={"filter": {"profile": profile}, **output}))


# --- replay ---------------------------------------------------------------------------------------------

def replay_frames(script: list[Any], t0: float = 1.765e9) -> Iterator[can.Message]:
    t = t0
    cursor = 0  # the bursts continue one drive: valid traffic stays physically consistent
    for (move, x), what in script:
        if move == "broken":
            stamp = x
        else:
            t += x
            stamp = t
        if what == "nothing":
            continue
        if isinstance(what, tuple):
            for t_k, m in _burst(t, what[1], cursor):
                t = t_k
                yield m
            cursor += what[1]
        else:
            for k, spec in enumerate(what):  # hostile frames 1 ms apart (all at the broken stamp if broken)
                yield _msg(stamp + 0.001 * k if move != "broken" else stamp, spec)
    yield from (m for _t, m in _tail(t + 0.01))


def run_replay_checked(pipeline: Pipeline, frames: list[can.Message],
                       resume: can.Message) -> tuple[Judge, list[tuple[float, Estimate]]]:
    """``replay.estimates`` with the judge watching every frame and every output; returns the outputs
    from ``resume`` (the first frame of the clean tail) on."""
    judge = Judge(slack_s=0.0)
    outputs: list[tuple[float, Estimate]] = []
    mark = [0]
    on_message, on_bus_event = pipeline.on_message, pipeline.on_bus_event
    ours = set(pipeline.decoder.keys)
    pulled: list[can.Message] = []  # the frame replay took last (the one a bus event comes from)

    def pull() -> Iterator[can.Message]:
        for msg in frames:
            pulled[:] = [msg]
            yield msg

    def offered(msg: can.Message) -> None:
        if msg is resume:
            mark[0] = len(outputs)

    def receiving(msg: can.Message, now_s: float | None = None) -> Step:
        assert not msg.is_error_frame, "an error frame must go through the bus adapter"
        offered(msg)
        if (msg.arbitration_id, msg.is_extended_id) in ours and math.isfinite(msg.timestamp):
            judge.see(msg.timestamp)  # only our frames move the time base
        step = on_message(msg, now_s)
        judge.sample(good_kind(msg), msg.timestamp)
        return step

    def bus_event(ev: BusEvent) -> None:
        (msg,) = pulled
        assert msg.is_error_frame
        offered(msg)
        judge.error_frame(msg.arbitration_id)
        on_bus_event(ev)

    pipeline.on_message = receiving  # type: ignore[method-assign]
    pipeline.on_bus_event = bus_event  # type: ignore[method-assign]
    for e in estimates(pipeline, pull()):
        judge.output(e, e.t)
        outputs.append((e.t, e))
    return judge, outputs[mark[0]:]


# Found by the search above (a +1 h clock step after flagged accelerometer frames, then one implausible
# sample): the filter's slope variance went negative in rounding and held INIT at sigma 1 rad for good.
_ACCEL_FLAGGED = {"arbitration_id": 304, "is_extended_id": False, "data": bytes(8), "is_remote_frame": False,
                  "is_fd": False}
_ACCEL_ONE = {**_ACCEL_FLAGGED, "data": bytes([0, 1, 0, 0, 0, 1, 0, 0])}
NEGATIVE_P_SS = [(("step", 0.01), ("clean", 46)), (("step", 0.0), ("clean", 1)),
                 (("step", 0.0), [_ACCEL_FLAGGED]), (("clock", 3600.0), [_ACCEL_FLAGGED] * 6 + [_ACCEL_ONE])]


@settings(derandomize=True, max_examples=EXAMPLES, deadline=None, database=None,
          phases=PHASES, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(script=SCRIPTS, profile=st.sampled_from(PROFILES))
@example(script=NEGATIVE_P_SS, profile="default")
def test_replay_of_hostile_frames_and_timestamps(script: list[Any], profile: str) -> None:
    frames = list(replay_frames(script))
    resume = frames[-len(CLEAN) - 1]
    _judge, outputs = run_replay_checked(_pipeline(profile), frames, resume)
    check_converged(outputs, resume.timestamp)


# --- live -----------------------------------------------------------------------------------------------

class LiveDriver:
    """The service loop's order of calls, on a process clock ``tau`` and a wall clock that may step."""

    def __init__(self, pipeline: Pipeline, judge: Judge) -> None:
        self.p = pipeline
        self.judge = judge
        self.tau = 1000.0  # process (monotonic) clock, s
        self.wall_offset = 1.765e9  # frame stamp = tau + wall_offset
        self.clock = FrameClock(monotonic=lambda: self.tau, wall=lambda: self.tau + self.wall_offset)
        self.encoder = Encoder()
        self.outputs: list[tuple[float, Estimate]] = []

    def _out(self, e: Estimate | None) -> None:
        if e is not None:
            self.judge.output(e, self.tau)
            self.encoder.encode(e)
            self.outputs.append((self.tau, e))

    def timers_until(self, tau_end: float) -> None:
        while True:
            due = max(self.clock.to_monotonic(self.p.next_deadline()), self.tau)
            if due > tau_end:
                return
            self.tau = due
            e = self.p.on_timer(self.clock.now()).estimate
            if e is None:
                return
            self._out(e)

    def silence(self, s: float) -> None:
        self.timers_until(self.tau + min(s, 0.5))
        self.tau += s  # the rest passes like a suspended process: missed slots are skipped

    def frame(self, msg: can.Message) -> None:
        """``msg`` is received now: it gets the wall-clock stamp of now."""
        msg.timestamp = self.tau + self.wall_offset
        if msg.is_error_frame:  # as the service does: through the bus adapter
            self.judge.error_frame(msg.arbitration_id)
            self.p.on_bus_event(bus_event(msg))
            return
        self.clock.on_frame(msg.timestamp, self.tau)
        step = self.p.on_message(msg, self.tau + self.clock.offset_s)
        if step.clock_step:  # as the service does
            self.clock.follow_step(msg.timestamp, self.tau)
        self.judge.sample(good_kind(msg), self.tau)
        self._out(step.estimate)

    def at(self, tau: float, msg: can.Message) -> None:
        self.timers_until(tau)
        self.tau = max(self.tau, tau)
        self.frame(msg)


def run_live(pipeline: Pipeline, script: list[Any]) -> LiveDriver:
    drv = LiveDriver(pipeline, Judge(slack_s=LIVE_SLACK_S))
    cursor = 0
    for (move, x), what in script:
        if move == "clock":
            drv.wall_offset += x
        elif move == "gap":
            drv.silence(x)
        elif move == "step":
            drv.timers_until(drv.tau + x)
            drv.tau += x
        # 'jitter' and 'broken' stamps do not exist live: the kernel stamps at receipt
        if what == "nothing":
            continue
        if isinstance(what, tuple):
            for t_k, m in _burst(drv.tau, what[1], cursor):
                drv.at(t_k, m)
            cursor += what[1]
        else:
            for spec in what:
                drv.at(drv.tau + 0.001, _msg(0.0, spec))
    return drv


@settings(derandomize=True, max_examples=EXAMPLES, deadline=None, database=None,
          phases=PHASES, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(script=SCRIPTS, profile=st.sampled_from(PROFILES))
def test_live_loop_with_hostile_frames_and_clock_steps(script: list[Any], profile: str) -> None:
    drv = run_live(_pipeline(profile), script)
    t_resume = drv.tau + 0.01
    mark = len(drv.outputs)
    for t_k, m in _tail(t_resume):
        drv.at(t_k, m)
    drv.timers_until(drv.tau + 0.05)
    check_converged(drv.outputs[mark:], t_resume)


# --- the judge itself, on known cases -------------------------------------------------------------------

def test_judge_classifies_like_the_dbc_says() -> None:
    accel = DB.get_message_by_name("Accelerometer")
    sig = {s.name: 0 for s in accel.signals}
    good = accel.encode({**sig, "LongAccel": 0.5, "LongAccelValid": 1}, strict=False)
    flagged = accel.encode({**sig, "LongAccel": 0.5, "LongAccelValid": 0}, strict=False)
    sna = accel.encode({**sig, "LongAccel": -20.48, "LongAccelValid": 1}, strict=False, scaling=True)

    def frame(data: bytes, ext: bool = False, fd: bool = False) -> can.Message:
        return can.Message(arbitration_id=ACCEL_ID, is_extended_id=ext, is_fd=fd, data=data)

    assert good_kind(frame(good)) == "accel"
    assert good_kind(frame(flagged)) is None
    assert good_kind(frame(sna)) is None
    assert good_kind(frame(good[:7])) is None
    assert good_kind(frame(good, ext=True)) is None
    assert good_kind(frame(good, fd=True)) == "accel"
    assert good_kind(frame(good + bytes(4), fd=True)) == "accel"


@pytest.mark.parametrize("profile", PROFILES)
def test_clean_tail_alone_converges(profile: str) -> None:
    """The convergence property's own baseline: the clean 8 s from a cold start."""
    frames = [m for _t, m in _tail(1.765e9)]
    judge, outputs = run_replay_checked(_pipeline(profile), frames, frames[0])
    check_converged(outputs, frames[0].timestamp)
    assert judge.valid > 100
