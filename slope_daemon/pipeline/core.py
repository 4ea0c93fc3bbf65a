"""The one path from CAN frames to estimates, shared by the live service and offline replay.

``on_message`` decodes a data frame, feeds the estimator and says (a :class:`~slope_daemon.records.Step`)
whether an update-driven publish is due and whether the frame's time stepped back; ``on_timer`` says
whether the timer slot is due; ``on_bus_event`` takes what the bus adapter made of an error frame. The
caller decides where frames come from and where estimates go; the pipeline knows no bus encoding. Status
precedence: fault > input timeout > stuck input > the estimator's own INIT or DEGRADED > uncertain > VALID.

Uncertain: an estimate the estimator calls VALID is published DEGRADED, reason ``uncertain``, while its
sigma is above ``valid_sigma_rad`` (``[output] valid_sigma_deg``), for every profile, live and offline
alike. It turns DEGRADED at the first published estimate above the threshold and back to VALID only after
the sigma has stayed at or below it for :data:`UNCERTAIN_HOLD_S` of published estimates, so a sigma that
wanders about the threshold gives one DEGRADED stretch, not a status flipping at every frame. The state
is kept across the other statuses (a timeout or a stuck input does not make a sigma certain) and cleared
by the estimator's INIT (a reset: the estimator's own convergence gate decides again).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import can

from slope_daemon.canio.dbc import VehicleDbc, load_vehicle
from slope_daemon.canio.decode import Decoder, build_decoder
from slope_daemon.config import Config
from slope_daemon.estimation.base import Estimator
from slope_daemon.estimation.factory import make_estimator
from slope_daemon.pipeline.health import InputMonitor, StuckDetector
from slope_daemon.pipeline.schedule import PublishSchedule
from slope_daemon.pipeline.segments import BACKWARD_JUMP_S
from slope_daemon.records import BusEvent, Estimate, Fault, Kind, Status, Step
from slope_daemon.units import G_MPS2

_ACCEL = Kind.ACCEL
_VALID = Status.VALID
_INIT = Status.INIT
# back to VALID after the sigma has stayed at or below the threshold this long (frame time, s). Measured
# with default (README "The ROAD_SLOPE frame"): its sigma crosses 1 deg in bursts; 78 % of the returns below
# it last less than 0.5 s on the simulator (median 50 ms), 24 % on the real drives. A ratio band instead
# (back below 0.8 x the threshold) cost far more: default's sigma sits at 0.8-0.95 deg on the real drives
UNCERTAIN_HOLD_S = 0.5
UNCERTAIN = "uncertain"
_NOTHING = Step()  # the usual answer, allocated once
_STEPPED = Step(clock_step=True)


@dataclass
class PipelineStats:
    frames_in: int = 0  # frames offered to on_message and on_bus_event (after the caller's channel filter)
    samples: Counter[str] = field(default_factory=Counter)  # good samples by input
    published: int = 0
    stale_unpublished: int = 0  # backlog frames processed but not published (stall catch-up)
    time_jumps: int = 0
    error_frames: int = 0
    bus_off: int = 0
    restarts: int = 0


class Pipeline:
    def __init__(self, decoder: Decoder, estimator: Estimator, output_period_s: float,
                 timeout_periods: tuple[float, float] = (10.0, 10.0), *, accel_offset_mps2: float = 0.0,
                 accel_sign: float = 1.0, valid_sigma_rad: float = math.radians(1.0)) -> None:
        self.decoder = decoder
        self.estimator = estimator
        self.output_period_s = output_period_s
        self.speed = InputMonitor(Kind.SPEED, decoder.period_s(Kind.SPEED), timeout_periods[0])
        self.accel = InputMonitor(Kind.ACCEL, decoder.period_s(Kind.ACCEL), timeout_periods[1])
        self._monitors = (self.accel, self.speed)  # the order the timeout reasons are checked in
        self.stuck = StuckDetector()
        self.schedule = PublishSchedule(output_period_s)
        self.stats = PipelineStats()
        self.fault: Fault | None = None
        self._t_start = math.nan  # first time seen, for "never arrived" timeouts
        self._t_last = -math.inf  # latest frame time seen
        self._t_present = -math.inf  # latest present time known in the current base (frames, timer, now_s)
        self._gravity_mps2 = 0.0  # gravity component of the last estimate, for the stuck-speed check
        self.accel_offset_mps2 = accel_offset_mps2  # the calibration, so that the stuck-speed check sees
        self.accel_sign = accel_sign  # the same specific force as the estimator
        self.valid_sigma_rad = valid_sigma_rad  # above it a converged estimate is DEGRADED "uncertain"
        self._uncertain = False  # published DEGRADED "uncertain" (see the module docstring)
        self._calm_since = math.nan  # while uncertain: since when the sigma is at or below the threshold

    @property
    def input_keys(self) -> list[tuple[int, bool]]:
        """(arbitration id, is_extended) of the input messages: what the bus adapter lets through."""
        return self.decoder.keys

    def set_fault(self, fault: Fault | None) -> None:
        self.fault = fault

    def _see_time(self, t: float, now_s: float | None) -> bool:
        """Track the frames' clock; a step back (NTP, SocketCAN stamps are wall-clock) rebases the ages.

        Before the first frame the timer slots' clock is the reference (a grid started in another base
        would never be due). The ages carry over from the latest present known in the old base (the last
        frame, timer slot or ``now_s``): a silence before the step still counts, so a stale input cannot
        look fresh after it. True when the clock stepped back."""
        if math.isnan(self._t_start):
            self._t_start = t
        ref = self._t_last if self._t_last != -math.inf else self._t_present
        if t < ref - BACKWARD_JUMP_S:  # clock went back: keep ages, shift references
            present = max(ref, self._t_present, -math.inf if now_s is None else now_s)
            delta = t - present
            self.speed.rebase(delta)
            self.accel.rebase(delta)
            self.schedule.rebase(delta)
            self._t_start += delta
            self._calm_since += delta
            self._t_present = t
            self.stats.time_jumps += 1
            self._t_last = t
            return True
        if t > self._t_last:
            self._t_last = t
        return False

    def on_message(self, msg: can.Message, now_s: float | None = None) -> Step:
        """Process one data frame (an error frame goes to the bus adapter and then :meth:`on_bus_event`).
        ``now_s``: the caller's present time in the frame time base; a frame older than one output period
        is processed but not published (backlog)."""
        stats = self.stats
        stats.frames_in += 1
        inputs = self.decoder.samples(msg)
        if inputs is None:
            return _NOTHING
        t = msg.timestamp
        if t > self._t_last > -math.inf:  # the usual case: time moves on
            self._t_last = t
            stepped = False
        else:
            stepped = self._see_time(t, now_s)
        estimator = self.estimator
        publish = False
        # a frame older than one output period on arrival (a backlog after a stall) updates the estimate
        # but is not published, and does not use up a publish slot
        stale = now_s is not None and now_s - t > self.output_period_s
        stale_update = False
        for dec in inputs:
            value = dec.value
            accel = dec.kind is _ACCEL  # a module constant: Kind.ACCEL costs an enum lookup per frame
            if value != value:  # NaN: dropped and counted by the decoder
                estimator.on_missing(t, dec.kind)
            elif accel:
                mon = self.accel
                mon.on_sample(t, value)
                force = (self.accel_sign * value - self.accel_offset_mps2) / estimator.accel_gain  # a + g s
                self.stuck.on_accel(t, force, self._gravity_mps2, mon.period_s)
                stats.samples["accel"] += 1
                if estimator.on_accel(t, value):
                    if stale:
                        stale_update = True
                    else:
                        publish = self.schedule.on_update(t, mon.period_s) or publish
            else:
                speed = self.speed
                speed.on_sample(t, value)
                self.stuck.on_speed(value, speed.period_s)
                stats.samples["speed"] += 1
                estimator.on_speed(t, value)
        if stale_update:
            stats.stale_unpublished += 1
        if publish:
            return Step(self._publish(t), stepped)
        return _STEPPED if stepped else _NOTHING

    def on_bus_event(self, ev: BusEvent) -> None:
        """What the bus said about itself: a bus-off is a fault until the controller restarts."""
        stats = self.stats
        if ev.error_frame:
            stats.frames_in += 1
            stats.error_frames += 1
        if ev.bus_off:
            stats.bus_off += 1
            self.fault = Fault.BUS_OFF
        if ev.restarted:
            stats.restarts += 1
            if self.fault is Fault.BUS_OFF:
                self.fault = None

    def next_deadline(self) -> float:
        """When ``on_timer`` is next due (frame time base); ``-inf``: due at once."""
        return self.schedule.next_deadline()

    def on_timer(self, t_s: float) -> Step:
        """Serve the timer slot at ``t_s``. Only frames move the time base (see ``_see_time``): the caller's
        clock may lag a step of the frame clock for a moment without it counting as a jump, so the
        returned step never has ``clock_step``."""
        if not math.isfinite(t_s):
            return _NOTHING  # a broken caller clock must not move the grid to +-inf
        if math.isnan(self._t_start):
            self._t_start = t_s
        if t_s > self._t_present:
            self._t_present = t_s
        if not self.schedule.on_timer(t_s):
            return _NOTHING
        return Step(self._publish(t_s))

    def _publish(self, t: float) -> Estimate:
        """The estimate published at ``t``; the stuck-speed check learns its gravity component, the
        uncertain state its sigma."""
        self.stats.published += 1
        est = self.estimator.estimate(t)
        self._gravity_mps2 = G_MPS2 * math.sin(est.slope_rad)
        self._uncertain, self._calm_since = self._uncertainty(est, t)
        return self._with_status(est, t, self._uncertain)

    def current(self, t: float) -> Estimate:
        """The estimate at ``t`` with the pipeline's status rules applied (a read: changes nothing)."""
        est = self.estimator.estimate(t)
        return self._with_status(est, t, self._uncertainty(est, t)[0])

    def _uncertainty(self, est: Estimate, t: float) -> tuple[bool, float]:
        """(uncertain, calm since) after estimate ``est`` at ``t``; a read of the state before it."""
        if est.status is _INIT:
            return False, math.nan  # a reset: the estimator's convergence gate decides again
        if not est.sigma_rad <= self.valid_sigma_rad:  # (a NaN sigma is uncertain too)
            return True, math.nan
        if not self._uncertain:
            return False, math.nan
        calm = t if self._calm_since != self._calm_since else self._calm_since  # NaN: calm from now
        if t - calm >= UNCERTAIN_HOLD_S:
            return False, math.nan
        return True, calm

    def _with_status(self, est: Estimate, t: float, uncertain: bool) -> Estimate:
        reason = self._override(t)
        if reason is None:
            if uncertain and est.status is _VALID:
                return Estimate(est.t, est.slope_rad, est.sigma_rad, Status.DEGRADED, est.speed_mps,
                                est.accel_mps2, UNCERTAIN)
            return est
        status, why = reason
        return Estimate(t, est.slope_rad, est.sigma_rad, status, self.speed.last_value,
                        self.accel.last_value, why)

    def _override(self, t: float) -> tuple[Status, str] | None:
        if self.fault is not None:
            return Status.FAULT, self.fault.value
        for mon in self._monitors:
            if mon.timed_out(t, self.output_period_s):
                started = t - self._t_start if math.isfinite(self._t_start) else 0.0
                if mon.samples == 0 and started + self.output_period_s <= mon.timeout_periods * mon.period_s:
                    continue  # still starting up: the estimator says INIT
                return Status.INPUT_TIMEOUT, f"no {mon.kind.name.lower()}"
        stuck = self.stuck
        if stuck.accel_stuck:
            return Status.DEGRADED, "accel stuck"
        if stuck.speed_stuck:
            return Status.DEGRADED, "speed stuck"
        return None


def build_pipeline(cfg: Config, vehicle: VehicleDbc | None = None) -> Pipeline:
    """Resolve the configuration once (DBC files, signals, units) and assemble the pipeline."""
    if vehicle is None:
        vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    decoder = build_decoder(cfg, vehicle)
    estimator = make_estimator(cfg.filter, cfg.calibration, decoder.period_s(Kind.ACCEL),
                               decoder.period_s(Kind.SPEED))
    return Pipeline(decoder, estimator, cfg.output.period_ms / 1000.0,
                    (cfg.speed.timeout_periods, cfg.accel.timeout_periods),
                    accel_offset_mps2=cfg.calibration.accel_offset_mps2,
                    accel_sign=cfg.calibration.accel_sign,
                    valid_sigma_rad=math.radians(cfg.output.valid_sigma_deg))
