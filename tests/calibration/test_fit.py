"""calibration.fit on roads that are not flat: against a simulated reference grade (with unknown stretches)
the offset, pitch gain, speed lag, sign and the gain on the road term come out as simulated; without one, a
nearly flat road widens the offset's sigma honestly instead of being refused."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from slope_daemon.calibration.fit import OFFSET_SIGMA_FLOOR_MPS2, fit
from slope_daemon.calibration.inputs import Grade, decode_frames
from slope_daemon.calibration.result import FLAT_LIMIT_MPS2, CalibrationFit, road_scale
from slope_daemon.config import load_config
from slope_daemon.sim import draw_car, messages, scenarios, simulate
from slope_daemon.sim import road as rd
from slope_daemon.sim.core import SimResult
from slope_daemon.sim.scenarios import Plan
from slope_daemon.units import G_MPS2


def effective_gain(seed: int) -> float:
    """The pitch gain with the speed scale left at 1 (the tyre error folded in, as test_calibrate says)."""
    car = draw_car(seed)
    c = 1.0 / car.tyre_scale
    return (c * (1.0 + G_MPS2 * car.pitch_gain_rad_per_mps2) - 1.0) / G_MPS2


def _rolling(amplitude_deg: float, wavelengths_m: tuple[float, float]) -> scenarios.Scenario:
    """flat-calibration's accelerations, brakings and stops over a road of two sine hills (random phases)."""

    def build(rng: np.random.Generator) -> Plan:
        drive = scenarios.SCENARIOS["flat-calibration"].build(rng).drive
        s = np.linspace(0.0, float(drive.dist_m[-1]) + 10.0, 2001)
        phase = rng.uniform(0.0, 2.0 * math.pi, 2)
        slope = math.radians(amplitude_deg) * (0.6 * np.sin(2 * math.pi * s / wavelengths_m[0] + phase[0])
                                               + 0.4 * np.sin(2 * math.pi * s / wavelengths_m[1] + phase[1]))
        return Plan(drive, rd.grade_table(s, np.tan(slope)))

    return scenarios.Scenario("rolling", "test only", build)


@pytest.fixture(scope="module")
def hilly() -> Iterator[None]:
    """A 'hills' scenario (+-3 deg) and a 'nearly-flat' one (+-0.5 deg) while the module runs."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(scenarios.SCENARIOS, "hills", _rolling(3.0, (260.0, 110.0)))
        mp.setitem(scenarios.SCENARIOS, "nearly-flat", _rolling(0.5, (220.0, 90.0)))
        yield


def reference_of(sim: SimResult, holes: int = 4) -> Grade:
    """The simulated chassis slope as a reference grade on the log's clock, with ``holes`` unknown stretches
    of 0.5-3 s (where a real INS loses its fix)."""
    t = np.asarray(sim.truth["t"], dtype=np.float64)
    slope = np.radians(np.asarray(sim.truth["slope_deg"], dtype=np.float64))
    rng = np.random.default_rng(sim.seed)
    for _ in range(holes):
        i = int(rng.integers(0, len(t) - 300))
        slope[i: i + int(rng.integers(50, 300))] = math.nan
    return Grade(t, slope)


def _fit_hills(seed: int, grade_load_factor: float = 1.0,
              accel_sign: float = 1.0) -> tuple[SimResult, CalibrationFit]:
    car = replace(draw_car(seed), grade_load_factor=grade_load_factor, accel_sign=accel_sign)
    sim = simulate("hills", seed, car=car)
    return sim, fit(decode_frames(load_config(), messages(sim.frames)), grade=reference_of(sim))


@pytest.mark.parametrize("seed", [1, 2])
def test_reference_fit_recovers_offset_gain_and_lag_on_hills(hilly: None, seed: int) -> None:
    sim, result = _fit_hills(seed)
    assert result.problems == ()
    assert result.mode == "reference" and result.accel_sign == 1.0
    assert result.accel_offset_mps2 == pytest.approx(sim.car.accel_offset_mps2, abs=0.005)  # 0.03 deg
    assert abs(result.accel_offset_mps2 - sim.car.accel_offset_mps2) <= 2.0 * result.accel_offset_sigma_mps2
    assert OFFSET_SIGMA_FLOOR_MPS2 <= result.accel_offset_sigma_mps2 < 0.015
    assert math.degrees(result.pitch_gain_rad_per_mps2) == pytest.approx(
        math.degrees(effective_gain(seed)), abs=0.02)
    assert 0.015 <= result.speed_delay_s <= 0.035  # the simulated ECU's 20 ms (+ sampling and latency)
    assert 0.0 < result.speed_delay_sigma_s < 0.005
    assert abs(result.road_gain) <= 3.0 * result.road_gain_sigma < 0.03  # none simulated ...
    assert not result.road_gain_applied and result.accel_scale_factor == 1.0  # ... none written
    assert result.slow is not None and result.slow.rms_mps2 < FLAT_LIMIT_MPS2  # the reference explains it
    flat = fit(decode_frames(load_config(), messages(sim.frames)))  # the same drive without the reference:
    assert flat.flat_rms_mps2 > 5 * FLAT_LIMIT_MPS2  # +-3 deg of road in its residual ...
    assert flat.accel_offset_sigma_mps2 > 3.0 * result.accel_offset_sigma_mps2  # ... an offset 3x less sure
    assert abs(flat.accel_offset_mps2 - sim.car.accel_offset_mps2) <= 2.0 * flat.accel_offset_sigma_mps2
    assert result.fit_s < flat.fit_s - 6.0  # the reference's unknown stretches are not fitted


def test_the_road_gain_of_a_body_that_does_not_pitch_under_a_climb_is_found_and_written(hilly: None) -> None:
    """The model's body pitches under the tyres' force a + g sin(slope) (the load transfer); this simulated
    one under a alone (grade_load_factor 0, as if its suspension geometry cancelled the rest): its
    accelerometer reads g K g sin(slope) less than the model's, which the fit finds as a road gain of
    -g K and writes as scales of (1 + g K) / (1 + g K + gamma) = 1 + g K."""
    sim, result = _fit_hills(1, grade_load_factor=0.0)
    truth = -G_MPS2 * sim.car.pitch_gain_rad_per_mps2
    assert result.road_gain == pytest.approx(truth, abs=0.01)
    assert result.road_gain_applied and -result.road_gain > 5.0 * result.road_gain_sigma
    k = road_scale(result.road_gain, result.pitch_gain_rad_per_mps2)
    assert result.accel_scale_factor == pytest.approx(k)
    assert result.accel_scale_factor == pytest.approx(1.0 - truth, abs=0.01)  # 1 + g K of the car
    cal = result.calibration()
    assert cal.speed_scale == pytest.approx(result.accel_scale_factor, abs=1e-5)
    assert cal.accel_offset_mps2 == pytest.approx(sim.car.accel_offset_mps2 * (1.0 - truth), abs=0.005)
    assert "road gain" in result.format() and "applied" in result.format()


def test_a_reversed_sensor_is_found_against_a_reference(hilly: None) -> None:
    sim, result = _fit_hills(2, accel_sign=-1.0)
    assert result.accel_sign == -1.0
    assert result.accel_offset_mps2 == pytest.approx(sim.car.accel_offset_mps2, abs=0.005)
    assert math.degrees(result.pitch_gain_rad_per_mps2) == pytest.approx(
        math.degrees(effective_gain(2)), abs=0.02)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_nearly_flat_drive_gives_a_larger_honest_offset_sigma_not_a_refusal(hilly: None, seed: int) -> None:
    """+-0.5 deg of road: a slow residual above the flat limit (the former refusal), now accepted with the
    offset's sigma widened by what the road leaves in it, and the true offset inside 2 of it."""
    sim = simulate("nearly-flat", seed)
    result = fit(decode_frames(load_config(), messages(sim.frames)))
    flat = fit(decode_frames(load_config(), messages(simulate("flat-calibration", seed).frames)))
    assert result.problems == ()
    assert result.flat_rms_mps2 > FLAT_LIMIT_MPS2
    slow = result.slow
    assert slow is not None and slow.road_mps2 > 0.9 * slow.rms_mps2  # the residual is the road's
    assert result.accel_offset_sigma_mps2 == pytest.approx(max(slow.offset_sigma_mps2,
                                                               result.fit_offset_sigma_mps2))
    assert result.accel_offset_sigma_mps2 > 1.5 * flat.accel_offset_sigma_mps2
    assert abs(result.accel_offset_mps2 - sim.car.accel_offset_mps2) <= 2.0 * result.accel_offset_sigma_mps2
    assert "independent stretches" in result.format()
