"""sim.fleet: vehicles drawn per (fleet seed, index) from the documented ranges, one car in every scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.sim import simulate
from slope_daemon.sim.fleet import ACCEL_QUANTA_MPS2, RANGES, SPEED_QUANTA_MPS, draw_vehicle
from slope_daemon.sim.params import SensorParams
from slope_daemon.sim.road import BUMP_SHAPES


def _inside(name: str, value: float) -> bool:
    lo, hi = RANGES[name]
    return lo <= value <= hi


def test_vehicles_are_deterministic_and_independent() -> None:
    assert draw_vehicle(1, 3) == draw_vehicle(1, 3)
    assert draw_vehicle(1, 3) != draw_vehicle(1, 4) and draw_vehicle(1, 3) != draw_vehicle(2, 3)
    assert len({draw_vehicle(1, i).sim_seed for i in range(1, 50)} | {draw_vehicle(2, 1).sim_seed}) == 50


def test_every_value_is_drawn_from_its_range() -> None:
    fleet = [draw_vehicle(7, i) for i in range(1, 201)]
    base = SensorParams()
    for v in fleet:
        c, s = v.car, v.sensors
        assert _inside("speed_delay_s", s.speed_delay_s) and _inside("speed_smoothing_s", s.speed_smoothing_s)
        assert _inside("accel_rate_hz", 1.0 / s.accel_period_s)
        assert _inside("speed_rate_hz", 1.0 / s.speed_period_s)
        assert _inside("pitch_gain_deg_per_mps2", math.degrees(c.pitch_gain_rad_per_mps2))
        assert _inside("pitch_freq_hz", c.pitch_freq_hz) and _inside("pitch_damping", c.pitch_damping)
        assert _inside("tyre_scale", c.tyre_scale) and _inside("mount_deg", math.degrees(c.mount_pitch_rad))
        assert _inside("vib_scale", s.vib_idle_mps2 / base.vib_idle_mps2)
        assert s.vib_per_mps / base.vib_per_mps == pytest.approx(s.vib_idle_mps2 / base.vib_idle_mps2)
        assert _inside("vib_low_share", s.vib_low_share)
        assert _inside("bump_length_scale", v.bump_style.length_scale)
        assert s.accel_quantum_mps2 in ACCEL_QUANTA_MPS2 and s.speed_quantum_mps in SPEED_QUANTA_MPS
    # the ranges are covered, not just respected: the extremes are reached within a few percent
    gains = np.degrees([v.car.pitch_gain_rad_per_mps2 for v in fleet])
    delays = np.array([v.sensors.speed_delay_s for v in fleet])
    rates = np.array([1.0 / v.sensors.speed_period_s for v in fleet])
    assert gains.min() < 0.03 and gains.max() > 0.57 and delays.min() < 0.01 and delays.max() > 0.14
    assert rates.min() < 11.0 and rates.max() > 90.0
    assert {v.bump_style.shape for v in fleet} == set(BUMP_SHAPES)
    assert {v.sensors.speed_quantum_mps for v in fleet} == set(SPEED_QUANTA_MPS)


def test_a_vehicle_drives_every_scenario_with_its_own_car_and_rates() -> None:
    v = draw_vehicle(1, 2)
    sim = simulate("grade-step", v.sim_seed, car=v.car, sensor_params=v.sensors, bump_style=v.bump_style)
    assert sim.car == v.car and sim.sensors == v.sensors
    accel_t = [t for t, fid, _ in sim.frames if fid == 0x130]
    assert float(np.median(np.diff(accel_t))) == pytest.approx(v.sensors.accel_period_s, rel=1e-3)
    assert "speed" in v.describe() and v.describe().startswith("#2:")
