"""The shared frame -> estimate path: routing, drops, status precedence, cadence, clock jumps, bus events,
what each call returns, reads that change nothing, and an uncertain slope published DEGRADED."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypedDict

import can
import cantools
import pytest
from cantools.database.can import Database

from slope_daemon import resources
from slope_daemon.config import load_config
from slope_daemon.estimation.base import Estimator
from slope_daemon.pipeline.core import UNCERTAIN_HOLD_S, Pipeline, build_pipeline
from slope_daemon.records import BusEvent, Estimate, Fault, Kind, Status, Step
from slope_daemon.sim import messages, simulate
from slope_daemon.tools.replay import estimates

P = 0.01


class FakeEstimator(Estimator):
    """Records what the pipeline feeds it; on the slope ``slope_at(t)`` (0.05 rad) with the sigma
    ``sigma_at(t)`` (0.002 rad), and the status and reason ``status_at(t)`` (converged: VALID)."""

    profile = "fake"
    accel_gain = 1.0

    def __init__(self, slope_at: Callable[[float], float] = lambda t: 0.05,
                 sigma_at: Callable[[float], float] = lambda t: 0.002,
                 status_at: Callable[[float], tuple[Status, str]] = lambda t: (Status.VALID, "")) -> None:
        self.slope_at = slope_at
        self.sigma_at = sigma_at
        self.status_at = status_at
        self.speed: list[tuple[float, float]] = []
        self.accel: list[tuple[float, float]] = []
        self.missing: list[Kind] = []

    def on_speed(self, t_s: float, speed_mps: float) -> None:
        self.speed.append((t_s, speed_mps))

    def on_accel(self, t_s: float, accel_mps2: float) -> bool:
        self.accel.append((t_s, accel_mps2))
        return True

    def on_missing(self, t_s: float, kind: Kind) -> None:
        self.missing.append(kind)

    def estimate(self, t_s: float) -> Estimate:
        a = self.accel[-1][1] if self.accel else math.nan
        v = self.speed[-1][1] if self.speed else math.nan
        return Estimate(t_s, self.slope_at(t_s), self.sigma_at(t_s), *self.status_at(t_s)[:1], v, a,
                        self.status_at(t_s)[1])

    def reset(self) -> None:
        pass


Pipe = tuple[Pipeline, FakeEstimator]  # the pipe fixture


class Std(TypedDict):
    arbitration_id: int
    is_extended_id: bool


@pytest.fixture
def db() -> Database:
    db = cantools.database.load_file(str(resources.dbc_path(resources.EXAMPLE_DBC)))
    assert isinstance(db, Database)
    return db


@pytest.fixture
def pipe() -> Pipe:
    real = build_pipeline(load_config())
    fake = FakeEstimator()
    p = Pipeline(real.decoder, fake, P)
    return p, fake


def accel_frame(db: cantools.database.can.Database, t: float, a: float, valid: int = 1) -> can.Message:
    m = db.get_message_by_name("Accelerometer")
    data = m.encode({"LongAccel": a, "LatAccel": 0, "YawRate": 0, "LongAccelValid": valid, "LatAccelValid": 1,
                     "YawRateValid": 1, "AccelCounter": 0}, strict=False)
    return can.Message(timestamp=t, arbitration_id=m.frame_id, is_extended_id=False, data=data)


def speed_frame(db: cantools.database.can.Database, t: float, kmh: float) -> can.Message:
    m = db.get_message_by_name("WheelSpeeds")
    sig: dict[str, float] = {s.name: 0 for s in m.signals}
    sig["VehicleSpeed"] = kmh
    return can.Message(timestamp=t, arbitration_id=m.frame_id, is_extended_id=False,
                       data=m.encode(sig, strict=False))


def test_input_keys_are_exactly_the_input_messages(pipe: tuple[Pipeline, FakeEstimator]) -> None:
    p, _ = pipe
    assert sorted(p.input_keys) == [(0x130, False), (0x1A4, False)]


def test_samples_reach_the_estimator_in_si(pipe: Pipe, db: Database) -> None:
    p, fake = pipe
    p.on_message(speed_frame(db, 1.0, 36.0))
    p.on_message(accel_frame(db, 1.005, 0.5))
    # object: to mypy a pytest.approx(...) is no float, though it compares equal to one
    want_speed: list[tuple[float, object]] = [(1.0, pytest.approx(10.0))]
    want_accel: list[tuple[float, object]] = [(1.005, pytest.approx(0.5))]
    assert fake.speed == want_speed
    assert fake.accel == want_accel


def test_bad_frames_are_dropped_counted_and_reported_missing(pipe: Pipe, db: Database) -> None:
    p, fake = pipe
    good = accel_frame(db, 1.0, 0.5)
    p.on_message(accel_frame(db, 1.0, 0.5, valid=0))
    std: Std = {"arbitration_id": 0x130, "is_extended_id": False}
    p.on_message(can.Message(timestamp=1.01, data=good.data[:5], **std))
    p.on_message(can.Message(timestamp=1.02, is_remote_frame=True, dlc=8, **std))
    p.on_message(can.Message(timestamp=1.03, arbitration_id=0x130, is_extended_id=True, data=good.data))
    assert fake.accel == []
    assert p.decoder.drops == {"flagged invalid": 1, "wrong dlc": 1, "remote frame": 1}
    assert fake.missing.count(Kind.ACCEL) == 3  # the extended alias is simply not ours
    p.on_message(can.Message(timestamp=1.04, is_fd=True, data=good.data, **std))  # the same layout: a sample
    want: list[tuple[float, object]] = [(1.04, pytest.approx(0.5))]  # object: an approx is no float to mypy
    assert fake.accel == want


def test_status_init_then_valid_then_timeout_then_back(pipe: Pipe, db: Database) -> None:
    p, _ = pipe
    t = 100.0
    assert p.on_timer(t).estimate is not None  # first slot starts the grid
    out: list[Estimate] = []
    for k in range(100):
        t = 100.0 + k * P
        if k % 2 == 0:
            p.on_message(speed_frame(db, t, 30.0))
        e = p.on_message(accel_frame(db, t + 0.001, 0.2)).estimate
        if e is not None:
            out.append(e)
    assert out and all(e.status is Status.VALID for e in out)
    last = t + 0.001
    timer = []
    while (d := p.next_deadline()) < last + 0.2:
        step = p.on_timer(d)
        assert step.estimate is not None and not step.clock_step
        timer.append(step.estimate)
    first_timeout = next(e for e in timer if e.status is Status.INPUT_TIMEOUT)
    assert first_timeout.t - last <= 0.100
    assert first_timeout.reason == "no accel"
    p.on_message(speed_frame(db, last + 0.3, 30.0))
    back = p.on_message(accel_frame(db, last + 0.301, 0.2)).estimate
    assert back is not None and back.status is Status.VALID


def fault_of(p: Pipeline) -> Fault | None:
    """``p.fault``, read by a call: mypy would keep an earlier ``assert p.fault is Fault.BUS_OFF``'s
    narrowing across ``p.on_bus_event()``, and take what follows ``p.fault is None`` for unreachable."""
    return p.fault


def test_bus_off_is_a_fault_until_restarted(pipe: Pipe, db: Database) -> None:
    p, _ = pipe
    p.on_bus_event(BusEvent(bus_off=True))
    assert p.fault is Fault.BUS_OFF
    e = p.current(1.0)
    assert e.status is Status.FAULT and e.reason == "bus off"
    p.on_bus_event(BusEvent())  # another error: the bus-off stays
    assert p.fault is Fault.BUS_OFF
    p.on_bus_event(BusEvent(restarted=True))
    assert fault_of(p) is None and p.current(1.1).status is not Status.FAULT
    assert (p.stats.error_frames, p.stats.bus_off, p.stats.restarts, p.stats.frames_in) == (3, 1, 1, 3)


def test_the_pipeline_reads_no_error_frame_encoding(pipe: Pipe, db: Database) -> None:
    """An error frame offered as a data frame carries no sample and is no bus event: the adapter decides."""
    p, fake = pipe
    for err_class in (0x040, 0x130):
        assert p.on_message(can.Message(timestamp=1.0, arbitration_id=err_class, is_error_frame=True,
                                        data=bytes(8))) == Step()
    assert p.fault is None and p.stats.error_frames == 0 and not fake.missing and not p.decoder.drops


def test_backlog_after_a_stall_is_processed_but_not_published(pipe: Pipe, db: Database) -> None:
    p, fake = pipe
    published = [p.on_message(accel_frame(db, 10.0 + k * P, 0.1), now_s=10.2).estimate for k in range(20)]
    assert len(fake.accel) == 20
    assert sum(e is not None for e in published) == 1  # only the freshest, not a burst of stale frames
    assert p.stats.stale_unpublished == 19


def test_clock_jumping_back_keeps_ages_and_is_reported_by_its_step(pipe: Pipe, db: Database) -> None:
    p, _ = pipe
    steps = [p.on_message(speed_frame(db, 5000.0, 30.0)), p.on_message(accel_frame(db, 5000.001, 0.1)),
             p.on_message(accel_frame(db, 5000.011, 0.1)),
             p.on_message(accel_frame(db, 4999.911, 0.1)),  # 0.1 s back: jitter, not a step
             p.on_message(accel_frame(db, 1400.011, 0.1)),  # NTP stepped the clock back an hour
             p.on_message(speed_frame(db, 1400.02, 30.0)), p.on_message(accel_frame(db, 1400.021, 0.1))]
    assert [s.clock_step for s in steps] == [False, False, False, False, True, False, False]
    assert p.stats.time_jumps == 1
    assert p.current(1400.021).status is Status.VALID
    assert math.isfinite(p.next_deadline()) and p.next_deadline() < 1401.0


def test_reads_change_nothing(db: cantools.database.can.Database) -> None:
    """``current()`` asked any number of times, at any time, changes neither itself nor what is published:
    the stuck-speed check learns the gravity component only from published estimates (a read at a time with
    a 0.3 rad slope would make a constant speed look stuck)."""
    decoder = build_pipeline(load_config()).decoder
    asked, quiet = (Pipeline(decoder, FakeEstimator(lambda t: 0.3 if t > 50.0 else 0.0), P) for _ in range(2))
    published: list[list[Estimate | None]] = [[], []]
    for k in range(300):
        t = 10.0 + k * P
        for i, p in enumerate((asked, quiet)):
            if k % 2 == 0:
                p.on_message(speed_frame(db, t, 36.0))
            published[i].append(p.on_message(accel_frame(db, t + 0.001, 0.0)).estimate)
        assert asked.current(t + 100.0) == asked.current(t + 100.0)
    assert published[0] == published[1]
    assert all(e is not None and e.status is Status.VALID for e in published[0][1:])


# --- an uncertain slope is not VALID --------------------------------------------------------------------

DEG = math.radians(1.0)


def _drive(db: cantools.database.can.Database, p: Pipeline, t0: float, t1: float) -> list[Estimate]:
    """Speed at 50 Hz and the accelerometer at 100 Hz from ``t0`` to ``t1``, a constant speed on the fake's
    slope of 0.05 rad (so that neither input looks stuck): what ``p`` publishes."""
    gravity = 9.80665 * math.sin(0.05)
    out = []
    for k in range(round((t1 - t0) / P)):
        t = t0 + k * P
        if k % 2 == 0:
            p.on_message(speed_frame(db, t, 36.0))
        e = p.on_message(accel_frame(db, t + 0.001, gravity)).estimate
        if e is not None:
            out.append(e)
    return out


def _changes(out: list[Estimate]) -> list[tuple[Status, str]]:
    """The (status, reason) sequence without repeats."""
    seq: list[tuple[Status, str]] = []
    for e in out:
        if not seq or seq[-1] != (e.status, e.reason):
            seq.append((e.status, e.reason))
    return seq


def test_a_converged_slope_whose_sigma_grows_above_the_threshold_is_degraded_uncertain(db: Database) -> None:
    """Was: VALID whatever the sigma once converged (default, and the paper's profiles at a sigma of 57 deg).
    A sigma of 1.5 deg from 11 to 12 s against the default threshold of 1 deg: DEGRADED "uncertain" at the
    first frame above it, with the estimator's slope and sigma, and VALID again UNCERTAIN_HOLD_S after the
    sigma came back."""
    decoder = build_pipeline(load_config()).decoder
    p = Pipeline(decoder, FakeEstimator(sigma_at=lambda t: 1.5 * DEG if 11.0 <= t < 12.0 else 0.5 * DEG), P)
    out = _drive(db, p, 10.0, 14.0)
    assert all(e.status is Status.VALID for e in out if e.t < 11.0)
    assert [e for e in out if e.status is Status.VALID and e.sigma_rad > DEG] == []
    above = [e for e in out if 11.0 <= e.t < 12.0]
    assert len(above) > 90 and all(e.status is Status.DEGRADED and e.reason == "uncertain" for e in above)
    assert all(e.sigma_rad == 1.5 * DEG and e.slope_rad == 0.05 for e in above)
    back = next(e for e in out if e.t >= 12.0 and e.status is Status.VALID)
    assert 12.0 + UNCERTAIN_HOLD_S - 0.001 <= back.t <= 12.0 + UNCERTAIN_HOLD_S + 2 * P
    assert _changes(out) == [(Status.VALID, ""), (Status.DEGRADED, "uncertain"), (Status.VALID, "")]


def test_a_sigma_wandering_about_the_threshold_does_not_flip_the_status(db: Database) -> None:
    """A sigma 1 % either side of the threshold, changing side every frame (or every 0.2 s) for 3 s: one
    DEGRADED stretch, not a status flipping with it; VALID only once the sigma stayed below for the hold."""
    decoder = build_pipeline(load_config()).decoder
    for every_s in (P, 0.2):
        def sigma(t: float, every_s: float = every_s) -> float:
            if 11.0 <= t < 14.0:
                return (1.01 if int((t - 11.0) / every_s + 1e-6) % 2 == 0 else 0.99) * DEG
            return 0.9 * DEG
        p = Pipeline(decoder, FakeEstimator(sigma_at=sigma), P)
        out = _drive(db, p, 10.0, 16.0)
        assert _changes(out) == [(Status.VALID, ""), (Status.DEGRADED, "uncertain"), (Status.VALID, "")]
        assert [e for e in out if e.status is Status.VALID and e.sigma_rad > DEG] == []
        back = next(e for e in out if e.t > 11.0 and e.status is Status.VALID)
        assert back.t >= 14.0 + UNCERTAIN_HOLD_S - P


def test_the_threshold_is_the_configs(db: Database) -> None:
    """``[output] valid_sigma_deg``: 2 deg lets a sigma of 1.5 deg stay VALID; 60 deg and more (the sigma is
    clamped at 57.3 deg) never applies."""
    for deg in (2.0, 60.0):
        real = build_pipeline(load_config(overrides={"output": {"valid_sigma_deg": deg}}))
        assert real.valid_sigma_rad == pytest.approx(math.radians(deg))
        p = Pipeline(real.decoder, FakeEstimator(sigma_at=lambda t: 1.5 * DEG), P,
                     valid_sigma_rad=real.valid_sigma_rad)
        assert {e.status for e in _drive(db, p, 10.0, 11.0)} == {Status.VALID}
    assert build_pipeline(load_config()).valid_sigma_rad == pytest.approx(DEG)  # the default: 1 deg


def test_the_other_reasons_win_over_uncertain(db: Database) -> None:
    """Precedence: the estimator's own DEGRADED reason (a missing input) and INIT, an input timeout and a
    fault all win over "uncertain"; after INIT (a reset) its convergence decides again, no hold."""
    decoder = build_pipeline(load_config()).decoder

    def status(t: float) -> tuple[Status, str]:
        if 11.0 <= t < 11.5:
            return Status.DEGRADED, "accel missing"
        if 12.0 <= t < 12.5:
            return Status.INIT, "converging"
        return Status.VALID, ""

    p = Pipeline(decoder, FakeEstimator(sigma_at=lambda t: 0.5 * DEG if t >= 12.4 else 3.0 * DEG,
                                        status_at=status), P)
    out = _drive(db, p, 10.0, 13.0)
    assert _changes(out) == [(Status.DEGRADED, "uncertain"), (Status.DEGRADED, "accel missing"),
                             (Status.DEGRADED, "uncertain"), (Status.INIT, "converging"), (Status.VALID, "")]
    assert next(e for e in out if e.status is Status.VALID).t < 12.5 + 2 * P  # no hold after INIT
    p = Pipeline(decoder, FakeEstimator(sigma_at=lambda t: 3.0 * DEG), P)
    last = _drive(db, p, 10.0, 11.0)[-1].t
    while (d := p.next_deadline()) < last + 0.2:
        e = p.on_timer(d).estimate
        assert e is not None
    assert e is not None  # the loop ran (mypy joins e with its unbound state before the loop)
    assert (e.status, e.reason) == (Status.INPUT_TIMEOUT, "no accel")
    p.on_bus_event(BusEvent(bus_off=True))
    assert (p.current(last + 0.2).status, p.current(last + 0.2).reason) == (Status.FAULT, "bus off")


def test_the_hold_runs_in_frame_time_across_a_clock_step_and_reads_change_it_not(db: Database) -> None:
    """The hold is measured on the frames' clock and carried across a step back of an hour; ``current()``
    asked in between changes nothing of it."""
    decoder = build_pipeline(load_config()).decoder
    big = 1.5 * DEG

    def sigma(t: float) -> float:
        return big if 11.0 <= t < 12.0 else 0.5 * DEG

    asked, quiet = (Pipeline(decoder, FakeEstimator(sigma_at=sigma), P) for _ in range(2))
    runs = []
    for p in (asked, quiet):
        out = _drive(db, p, 10.0, 12.2)  # below the threshold again since 12.0
        if p is asked:
            for k in range(50):
                assert asked.current(12.2 + k * 0.1) == asked.current(12.2 + k * 0.1)
        out += _drive(db, p, 12.2 - 3600.0, 13.0 - 3600.0)  # the clock steps back an hour
        runs.append(out)
    assert runs[0] == runs[1]
    back = next(e for e in runs[0] if e.t < 10.0 and e.status is Status.VALID)
    assert back.t + 3600.0 == pytest.approx(12.0 + UNCERTAIN_HOLD_S, abs=2 * P)


def test_default_on_a_simulated_drive_is_never_valid_above_the_threshold() -> None:
    """The real ``default`` estimator on the simulator's uphill drive: its sigma rises above 1 deg on the
    grade changes (about 4 % of the rows were VALID there before); those rows are DEGRADED "uncertain"
    now, and most of the drive is still VALID."""
    out = list(estimates(build_pipeline(load_config()), messages(simulate("uphill", 1).frames)))
    valid = [e for e in out if e.status is Status.VALID]
    uncertain = [e for e in out if e.reason == "uncertain"]
    assert [e for e in valid if e.sigma_rad > DEG] == []
    assert uncertain and all(e.status is Status.DEGRADED for e in uncertain)
    assert any(e.sigma_rad > DEG for e in uncertain) and len(valid) > 0.8 * len(out)
