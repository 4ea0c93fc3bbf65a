"""sim.sensors: sampling, jitter and loss; the accelerometer's physics, vibration and bump kicks."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from slope_daemon.sim import vehicle as vh
from slope_daemon.sim.params import CLEAN_SENSORS, G_MPS2, CarParams, SensorParams
from slope_daemon.sim.road import Bump
from slope_daemon.sim.sensors import (
    accelerometer,
    axle_hits,
    bump_kicks,
    low_pass,
    sample_times,
    wheel_speeds,
)


def test_sample_times_period_jitter_and_loss() -> None:
    sens = SensorParams(loss_prob=0.01)
    t, t_rx, lost = sample_times(600.0, 0.01, sens, np.random.default_rng(3))
    period = float(np.median(np.diff(t)))
    assert period == pytest.approx(0.01, rel=5e-5)  # 40 ppm drift at most
    assert 0.0002 < float(np.std(np.diff(t))) < 0.0006  # sqrt(2) * 0.3 ms
    lat = t_rx - t
    assert float(lat.min()) >= 0.0001 and float(lat.max()) <= 0.0006
    assert float(np.mean(lost)) == pytest.approx(0.01, abs=0.002)


def _cruise(v_kmh: float, seconds: float = 60.0) -> vh.Drive:
    return vh.from_speed(vh.knots([(0, v_kmh), (seconds, v_kmh)]))


def test_accelerometer_reads_gravity_offset_and_vibration_growing_with_speed() -> None:
    car = CarParams(accel_offset_mps2=0.1)
    sens = SensorParams(sna_prob=0.0, invalid_prob=0.0, startup_invalid_s=0.0, loss_prob=0.0)
    spreads = []
    for v in (0.0, 100.0):
        d = _cruise(v)
        slope = np.full(len(d.t_s), math.radians(3.0))
        f = accelerometer(d, slope, np.zeros(len(d.t_s)), [], car, sens, np.random.default_rng(1))
        x = f.values["LongAccel"]
        assert float(np.mean(x)) == pytest.approx(G_MPS2 * math.sin(math.radians(3.0)) + 0.1, abs=0.005)
        spreads.append(float(np.std(x)))
    assert spreads[0] == pytest.approx(math.hypot(0.02, 0.015), rel=0.1)
    assert spreads[1] == pytest.approx(math.hypot(0.02, 0.015 + 0.004 * 100 / 3.6), rel=0.1)


def test_startup_invalid_and_clean_sensors() -> None:
    d = _cruise(50.0, 5.0)
    zeros = np.zeros(len(d.t_s))
    f = accelerometer(d, zeros, zeros, [], CarParams(), SensorParams(), np.random.default_rng(1))
    early = f.t_s < 0.3
    assert np.all(f.values["LongAccelValid"][early] == 0.0) and np.all(f.sna["LongAccel"][early])
    c = accelerometer(d, zeros, zeros, [], CarParams(accel_offset_mps2=0.0), CLEAN_SENSORS,
                      np.random.default_rng(1))
    assert np.all(c.values["LongAccel"] == pytest.approx(0.0, abs=1e-9)) and not c.sna["LongAccel"].any()


def test_bump_kicks_at_both_axles() -> None:
    d = _cruise(18.0, 10.0)  # 5 m/s
    car = CarParams(wheelbase_m=2.5)
    hits = axle_hits(d, (Bump(20.0, 0.08, 0.5),), car, SensorParams())
    assert [h[0] for h in hits] == pytest.approx([(20.0 - 1.25) / 5.0, (20.0 + 1.25) / 5.0], abs=0.011)
    assert hits[0][1] == pytest.approx(10.0 * 5.0 * 0.08) and hits[1][1] == pytest.approx(0.8 * hits[0][1])
    t = np.arange(0.0, 10.0, 0.001)
    k = bump_kicks(t, hits, SensorParams())
    assert float(np.max(np.abs(k))) == pytest.approx(hits[0][1], rel=0.3)
    assert np.all(k[t < hits[0][0]] == 0.0) and np.all(k[t > hits[1][0] + 0.5] == 0.0)


def test_wheel_speeds_scale_delay_and_dropout() -> None:
    d = vh.from_speed(vh.knots([(0, 0), (1, 0), (11, 36), (20, 36)]))
    car = CarParams(tyre_scale=1.02)
    sens = SensorParams(speed_noise_mps=0.0, sna_prob=0.0, startup_invalid_s=0.0, loss_prob=0.0)
    f = wheel_speeds(d, car, sens, np.random.default_rng(0))
    v_true = np.interp(f.t_s - 0.02, d.t_s, d.speed_mps)  # receive time ~ sample time + latency
    vs = f.values["VehicleSpeed"] / 3.6
    fast = v_true > 5.0
    assert vs[fast] / v_true[fast] == pytest.approx(np.full(int(fast.sum()), 1.02), abs=2e-3)
    assert np.all(vs[v_true < 0.5] == 0.0)
    for name in ("FL", "FR", "RL", "RR"):
        assert np.all(f.values["WheelSpeed" + name][v_true < 0.5] == 0.0)


def test_backwards_mounted_sensor_reports_the_negated_force() -> None:
    d = _cruise(30.0, 5.0)
    slope = np.full(len(d.t_s), math.radians(4.0))
    zeros = np.zeros(len(d.t_s))
    sens = SensorParams(startup_invalid_s=0.0, sna_prob=0.0, invalid_prob=0.0)
    fwd = accelerometer(d, slope, zeros, [], CarParams(), sens, np.random.default_rng(5))
    back = accelerometer(d, slope, zeros, [], CarParams(accel_sign=-1.0), sens, np.random.default_rng(5))
    assert back.values["LongAccel"] == pytest.approx(-fwd.values["LongAccel"])
    assert CarParams(accel_sign=-1.0).calibration()["accel_sign"] == -1.0


def test_input_rates_are_the_configured_periods() -> None:
    d = _cruise(50.0, 30.0)
    zeros = np.zeros(len(d.t_s))
    sens = SensorParams(accel_period_s=0.1, speed_period_s=1.0 / 41.5, loss_prob=0.0)
    acc = accelerometer(d, zeros, zeros, [], CarParams(), sens, np.random.default_rng(2))
    spd = wheel_speeds(d, CarParams(), sens, np.random.default_rng(2))
    assert float(np.median(np.diff(acc.t_s))) == pytest.approx(0.1, rel=1e-3)
    assert float(np.median(np.diff(spd.t_s))) == pytest.approx(1.0 / 41.5, rel=1e-3)


def test_low_pass_is_exact_on_a_ramp_and_none_when_off() -> None:
    t = np.arange(0.0, 5.0, 0.01)
    x = 2.0 * t
    assert low_pass(t, x, 0.0) is x
    y = low_pass(t, x, 0.1)
    # a first-order lag of tau follows a ramp tau behind once settled (exact: the step is ramp-invariant)
    assert y[t > 2.5] == pytest.approx(x[t > 2.5] - 2.0 * 0.1, abs=1e-9)
    step = low_pass(t, np.where(t >= 1.0, 1.0, 0.0), 0.2)
    assert step[np.searchsorted(t, 1.2)] == pytest.approx(1.0 - math.exp(-1.0), abs=0.03)


def test_speed_smoothing_and_delay_lag_the_wheel_speeds() -> None:
    d = vh.from_speed(vh.knots([(0, 20), (2, 20), (12, 92), (20, 92)]))  # +2 m/s^2
    base = SensorParams(speed_noise_mps=0.0, sna_prob=0.0, startup_invalid_s=0.0, loss_prob=0.0,
                        latency_s=(0, 0), jitter_s=0.0, speed_delay_s=0.05)
    car = CarParams(tyre_scale=1.0)
    plain = wheel_speeds(d, car, base, np.random.default_rng(0))
    smooth = wheel_speeds(d, car, replace(base, speed_smoothing_s=0.08), np.random.default_rng(0))
    mid = (plain.t_s > 5.0) & (plain.t_s < 10.0)
    v_plain = plain.values["VehicleSpeed"][mid] / 3.6
    v_true = np.interp(plain.t_s[mid], d.t_s, d.speed_mps)
    assert float(np.mean(v_true - v_plain)) == pytest.approx(2.0 * 0.05, abs=0.01)  # the delay
    v_smooth = smooth.values["VehicleSpeed"][mid] / 3.6
    assert float(np.mean(v_plain - v_smooth)) == pytest.approx(2.0 * 0.08, abs=0.01)  # the smoothing's lag


def test_sensor_resolutions_quantise_before_the_dbc() -> None:
    d = _cruise(47.0, 10.0)
    zeros = np.zeros(len(d.t_s))
    sens = SensorParams(accel_quantum_mps2=0.05, speed_quantum_mps=0.5 / 3.6, startup_invalid_s=0.0,
                        invalid_prob=0.0)
    acc = accelerometer(d, zeros, zeros, [], CarParams(), sens, np.random.default_rng(4)).values["LongAccel"]
    spd = wheel_speeds(d, CarParams(), sens, np.random.default_rng(4)).values["VehicleSpeed"]
    assert acc / 0.05 == pytest.approx(np.rint(acc / 0.05), abs=1e-9)
    assert spd / 0.5 == pytest.approx(np.rint(spd / 0.5), abs=1e-9)
    assert len(np.unique(spd[spd > 0])) <= 3  # 47 km/h with a small wobble: a few steps of 0.5 km/h


def test_mounting_tilt_reads_as_gravity_and_slow_vibration_is_coloured() -> None:
    d = _cruise(72.0, 120.0)
    zeros = np.zeros(len(d.t_s))
    quiet = SensorParams(accel_noise_mps2=0.0, startup_invalid_s=0.0, invalid_prob=0.0, vib_idle_mps2=0.0,
                         vib_per_mps=0.0)
    car = CarParams(accel_offset_mps2=0.0, mount_pitch_rad=math.radians(1.0))
    tilted = accelerometer(d, zeros, zeros, [], car, quiet, np.random.default_rng(1)).values["LongAccel"]
    assert float(np.mean(tilted)) == pytest.approx(G_MPS2 * math.sin(math.radians(1.0)), abs=0.002)
    assert car.calibration()["accel_offset_mps2"] == pytest.approx(G_MPS2 * math.sin(math.radians(1.0)))
    vib = replace(quiet, vib_idle_mps2=0.05)
    spreads = []
    for share in (0.0, 0.8):
        x = accelerometer(d, zeros, zeros, [], CarParams(accel_offset_mps2=0.0),
                          replace(vib, vib_low_share=share, vib_low_corr_s=0.5),
                          np.random.default_rng(1)).values["LongAccel"]
        slow = np.convolve(x, np.ones(100) / 100, mode="valid")  # 1 s averages
        spreads.append((float(np.std(x)), float(np.std(slow))))
    assert spreads[0][0] == pytest.approx(0.05, rel=0.1) and spreads[1][0] == pytest.approx(0.05, rel=0.15)
    assert spreads[1][1] > 3.0 * spreads[0][1]  # the same power, much more of it slow
