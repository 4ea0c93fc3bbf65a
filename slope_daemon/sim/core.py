"""``simulate``: scenario -> true kinematics -> road and pitch -> sensors -> encoded frames + truth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from slope_daemon.outputs import atomic_output, check_outputs
from slope_daemon.sim import scenarios, sensors
from slope_daemon.sim.params import CLEAN_SENSORS, G_MPS2, CarParams, SensorParams, clean_car, draw_car
from slope_daemon.sim.road import BumpStyle, bump_heights
from slope_daemon.sim.suspension import pitch
from slope_daemon.sim.vehicle import DT_S
from slope_daemon.sim.writer import Frame, check_channel, dump_candump, dump_truth, to_frames

START_TIME_S = 1_765_000_000.0  # logs start at an epoch-like time, as a live candump does (2025-12-06)


@dataclass(frozen=True)
class Step:
    """A grade change as the car body sees it: from the front axle entering the transition to the rear axle
    leaving it. Times in the log's time base, s."""

    t_start_s: float
    t_end_s: float
    from_deg: float
    to_deg: float


@dataclass(frozen=True)
class SimResult:
    """One simulated drive. ``frames`` are sorted by time; ``truth`` is sampled every 10 ms from
    ``start_time_s`` (the first log timestamp comes a few ms later) with :data:`writer.TRUTH_COLUMNS`."""

    scenario: str
    seed: int
    channel: str
    clean: bool
    frames: list[Frame]
    truth: dict[str, NDArray[np.float64]]
    car: CarParams
    sensors: SensorParams
    steps: tuple[Step, ...]
    start_time_s: float
    duration_s: float
    bump_times_s: tuple[float, ...] = field(default=())  # axle-on-bump times (log time base), s

    @property
    def accel_offset_mps2(self) -> float:
        return self.car.accel_offset_mps2

    @property
    def pitch_gain_rad_per_mps2(self) -> float:
        return self.car.pitch_gain_rad_per_mps2


def simulate(name: str, seed: int, *, channel: str = "can0", clean: bool = False,
             car: CarParams | None = None, sensor_params: SensorParams | None = None,
             start_time_s: float = START_TIME_S, bump_style: BumpStyle | None = None) -> SimResult:
    """Simulate scenario ``name`` with ``seed`` (same seed, same car and same frames, bit for bit).

    ``clean`` switches off every imperfection but quantisation (no offset, pitch, noise, jitter, loss, SNA,
    dropout, tyre error or bumps); ``car``/``sensor_params``, when given, replace the seed's (or the clean)
    car and the default (or the clean) sensors; ``bump_style`` reshapes the scenario's bumps.
    Raises ConfigError for an unknown scenario or a missing drive cycle, ValueError for a ``channel`` that is
    no candump channel token (:func:`~slope_daemon.sim.writer.channel_problem`).
    """
    check_channel(channel)
    plan = scenarios.get(name).build(scenarios.plan_rng(name, seed, 0))
    default_car = clean_car(draw_car(seed)) if clean else draw_car(seed)
    the_car = car if car is not None else default_car
    sens = sensor_params if sensor_params is not None else CLEAN_SENSORS if clean else SensorParams()
    d, road = plan.drive, plan.road
    bumps = () if clean else road.bumps if bump_style is None else bump_style.apply(road.bumps)
    half = 0.5 * the_car.wheelbase_m
    slope = road.chassis_slope_rad(d.dist_m, the_car.wheelbase_m)
    z_front, z_rear = bump_heights(bumps, d.dist_m + half), bump_heights(bumps, d.dist_m - half)
    tyre_force_mps2 = d.accel_mps2 + the_car.grade_load_factor * G_MPS2 * np.sin(slope)
    u = the_car.pitch_gain_rad_per_mps2 * tyre_force_mps2 + (z_front - z_rear) / the_car.wheelbase_m
    phi = pitch(u, the_car.pitch_freq_hz, the_car.pitch_damping, DT_S)
    hits = sensors.axle_hits(d, bumps, the_car, sens)
    blocks = [sensors.accelerometer(d, slope, phi, hits, the_car, sens, scenarios.plan_rng(name, seed, 1)),
              sensors.wheel_speeds(d, the_car, sens, scenarios.plan_rng(name, seed, 2))]
    truth = {
        "t": d.t_s + start_time_s,
        "slope_deg": np.degrees(slope),
        "grade_pct": 100.0 * np.tan(slope),
        "speed_mps": d.speed_mps,
        "accel_mps2": d.accel_mps2,
        "pitch_deg": np.degrees(phi),
        "moving": (d.speed_mps > 1e-3).astype(np.float64),
        "dist_m": d.dist_m,
        "specific_force_mps2": d.accel_mps2 * np.cos(phi) + G_MPS2 * np.sin(slope + phi),
        "bump": ((z_front > 0) | (z_rear > 0)).astype(np.float64),
    }
    t_at = d.time_at_distance
    steps = tuple(Step(t_at(a - half) + start_time_s, t_at(b + half) + start_time_s,
                       math.degrees(fa), math.degrees(fb))
                  for a, b, fa, fb in road.transitions() if b + half <= d.dist_m[-1])
    return SimResult(name, seed, channel, clean, to_frames(blocks, start_time_s), truth, the_car, sens,
                     steps, start_time_s, float(d.t_s[-1]) + DT_S,
                     tuple(t + start_time_s for t, _ in hits))


def run_simulate(scenario: str, seed: int, log_path: str | Path, truth_path: str | Path,
                 channel: str = "can0") -> None:
    """``slope-daemon simulate``: write the scenario's candump log and truth CSV (OutputError if either
    cannot be written, or both are the same file; then neither is replaced)."""
    check_outputs([log_path, truth_path])
    result = simulate(scenario, seed, channel=channel)
    with atomic_output(log_path, encoding="ascii") as log, atomic_output(truth_path) as truth:
        dump_candump(result.frames, log, channel)
        dump_truth(result.truth, truth)
