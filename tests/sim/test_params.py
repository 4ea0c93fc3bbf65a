"""sim.params: one car per seed, realistic ranges, and a calibration keyed like the config's."""

from __future__ import annotations

import dataclasses
import math

from slope_daemon.config import CalibrationConfig
from slope_daemon.sim.params import CarParams, clean_car, draw_car


def test_cars_are_deterministic_and_realistic() -> None:
    assert draw_car(3) == draw_car(3) and draw_car(3) != draw_car(4)
    cars = [draw_car(s) for s in range(50)]
    assert all(0.05 <= abs(c.accel_offset_mps2) <= 0.15 for c in cars)
    assert {c.accel_offset_mps2 > 0 for c in cars} == {True, False}
    assert all(math.radians(0.2) <= c.pitch_gain_rad_per_mps2 <= math.radians(0.4) for c in cars)
    assert all(1.2 <= c.pitch_freq_hz <= 1.8 and 0.25 <= c.pitch_damping <= 0.45 for c in cars)
    assert all(0.98 <= c.tyre_scale <= 1.02 for c in cars)


def test_calibration_keys_are_the_config_fields() -> None:
    car = CarParams(tyre_scale=1.02)
    cal = car.calibration()
    fields = {f.name for f in dataclasses.fields(CalibrationConfig)}
    assert set(cal) == {f for f in fields if "_sigma_" not in f}  # uncertainties are the calibrator's say
    assert cal["speed_scale"] * 1.02 == 1.0
    clean = clean_car(draw_car(1))
    assert (clean.accel_offset_mps2, clean.pitch_gain_rad_per_mps2, clean.tyre_scale) == (0.0, 0.0, 1.0)
