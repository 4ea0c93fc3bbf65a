"""simulate(): determinism, every scenario, the log read back and decoded against the truth."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import can
import numpy as np
import pytest
from cantools.typechecking import DecodeResultType

from slope_daemon.errors import ConfigError
from slope_daemon.sim import SCENARIOS, SimResult, available, example_db, run_simulate, simulate

ACCEL_ID = 0x130
SPEED_ID = 0x1A4


Arrays = tuple[np.ndarray, dict[str, np.ndarray]]


def _numbers(signals: DecodeResultType) -> dict[str, int | float]:
    """A plain message's signals decoded with decode_choices=False: numbers only."""
    assert isinstance(signals, dict)  # not a container
    numbers = {}
    for name, value in signals.items():
        assert isinstance(value, int | float)  # no choice names (decode_choices=False)
        numbers[name] = value
    return numbers


def _decode(frames: list[tuple[float, int, bytes]], frame_id: int) -> Arrays:
    db = example_db()
    rows = [(t, _numbers(db.decode_message(fid, data, decode_choices=False)))
            for t, fid, data in frames if fid == frame_id]
    t = np.array([r[0] for r in rows])
    names = rows[0][1].keys()
    return t, {n: np.array([float(r[1][n]) for r in rows]) for n in names}


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_runs(name: str) -> None:
    if not available(name):
        pytest.skip(f"{name}: drive cycle not installed (shared/data/cycles missing)")
    r = simulate(name, 7)
    t = np.array([f[0] for f in r.frames])
    assert np.all(np.diff(t) >= 0.0)
    assert r.truth["t"][0] == r.start_time_s
    assert np.allclose(np.diff(r.truth["t"]), 0.01, rtol=0.0, atol=1e-6)  # epoch-like: ulp 0.24 us
    for col in ("slope_deg", "grade_pct", "speed_mps", "accel_mps2", "pitch_deg", "moving"):
        assert np.all(np.isfinite(r.truth[col])), col
    assert np.all(r.truth["speed_mps"] >= 0.0)
    n_acc = sum(1 for f in r.frames if f[1] == ACCEL_ID)
    n_spd = sum(1 for f in r.frames if f[1] == SPEED_ID)
    assert n_acc == pytest.approx(r.duration_s / 0.01, rel=0.01)
    assert n_spd == pytest.approx(r.duration_s / 0.02, rel=0.01)


def test_same_seed_same_bytes_other_seed_other_car() -> None:
    a, b, c = simulate("uphill", 3), simulate("uphill", 3), simulate("uphill", 4)
    assert a.frames == b.frames
    assert all(np.array_equal(a.truth[k], b.truth[k]) for k in a.truth)
    assert a.car == b.car and a.car != c.car and a.frames != c.frames


def test_one_seed_is_one_car_in_every_scenario() -> None:
    assert simulate("flat-calibration", 5).car == simulate("garage-ramp", 5).car


def test_unknown_scenario_lists_the_names() -> None:
    with pytest.raises(ConfigError, match="known: uphill, downhill"):
        simulate("moon-landing", 1)


def test_decoded_log_matches_truth(tmp_path: Path) -> None:
    r = simulate("garage-ramp", 11)
    log, truth = tmp_path / "g.log", tmp_path / "g.csv"
    run_simulate("garage-ramp", 11, log, truth, "can1")
    msgs = list(can.LogReader(log))
    assert len(msgs) == len(r.frames)
    assert all(m.channel == "can1" for m in msgs)
    frames = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in msgs]
    assert all(abs(a[0] - b[0]) < 1e-6 and a[1:] == b[1:] for a, b in zip(frames, r.frames, strict=True))
    header = truth.read_text().splitlines()[0].split(",")
    assert header[:7] == ["t", "slope_deg", "grade_pct", "speed_mps", "accel_mps2", "pitch_deg", "moving"]

    t, acc = _decode(frames, ACCEL_ID)
    ok = (acc["LongAccelValid"] == 1) & (acc["LongAccel"] > -20.48)
    expect = np.interp(t[ok], r.truth["t"], r.truth["specific_force_mps2"]) + r.car.accel_offset_mps2
    err = acc["LongAccel"][ok] - expect
    assert abs(float(np.mean(err))) < 0.005  # noise is zero-mean
    assert float(np.std(err)) < 0.06  # noise + idle/low-speed vibration + 0.01 quantisation

    t, spd = _decode(frames, SPEED_ID)
    ok = spd["VehicleSpeed"] < 655.35
    v = np.interp(t[ok] - r.sensors.speed_delay_s, r.truth["t"], r.truth["speed_mps"])
    moving = v > 1.0
    ratio = spd["VehicleSpeed"][ok][moving] / 3.6 / v[moving]
    scale = r.car.tyre_scale * (1 + np.mean(r.car.wheel_scatter))
    assert float(np.median(ratio)) == pytest.approx(scale, abs=2e-3)


def test_clean_variant_is_exact_up_to_quantisation() -> None:
    r = simulate("demo", 2, clean=True)
    t, acc = _decode(r.frames, ACCEL_ID)
    assert np.all(acc["LongAccelValid"] == 1)
    f = np.interp(t, r.truth["t"], r.truth["specific_force_mps2"])
    assert np.max(np.abs(acc["LongAccel"] - f)) <= 0.005 + 1e-3  # half a step + interpolation
    assert np.all(r.truth["pitch_deg"] == 0.0)
    t, spd = _decode(r.frames, SPEED_ID)
    v = np.interp(t, r.truth["t"], r.truth["speed_mps"]) * 3.6
    assert np.max(np.abs(spd["VehicleSpeed"] - v)) <= 0.005 + 0.02


def test_wheel_speed_drops_out_below_2_kmh() -> None:
    r = simulate("standstill-slope", 1)
    t, spd = _decode(r.frames, SPEED_ID)
    ok = spd["VehicleSpeed"] < 655.35
    v_kmh = np.interp(t[ok] - r.sensors.speed_delay_s, r.truth["t"], r.truth["speed_mps"]) * 3.6
    reported = spd["VehicleSpeed"][ok]
    assert np.all(reported[v_kmh < 1.99] == 0.0)
    assert np.all(reported[v_kmh > 2.01] > 0.0)
    assert np.sum((v_kmh > 0.05) & (reported == 0.0)) >= 10  # moving, yet reading 0: twice per pull-away/stop


def test_sna_and_loss_at_the_configured_rate() -> None:
    r = simulate("wltc-hills", 1) if available("wltc-hills") else simulate("urban-cycle", 1)
    t, acc = _decode(r.frames, ACCEL_ID)
    after = t > r.start_time_s + r.sensors.startup_invalid_s + 0.01
    n = int(np.sum(after))
    sna = int(np.sum(acc["LongAccel"][after] == -20.48))
    expect = n * r.sensors.sna_prob
    assert abs(sna - expect) < 4 * math.sqrt(expect)
    sent = r.duration_s / 0.01
    lost = sent - len(t)
    assert abs(lost - sent * r.sensors.loss_prob) < 4 * math.sqrt(sent * r.sensors.loss_prob) + 2
    assert np.all(acc["LongAccelValid"][~after[: len(t)]][:5] == 0)  # start-up: invalid


def test_steps_and_metadata() -> None:
    r: SimResult = simulate("grade-step", 1)
    assert [(round(s.from_deg, 6), round(s.to_deg, 6)) for s in r.steps] == [(0.0, 5.0), (5.0, 0.0)]
    s = r.steps[0]
    assert 14.0 < s.t_start_s - r.start_time_s < s.t_end_s - r.start_time_s < 16.0
    assert r.pitch_gain_rad_per_mps2 == r.car.pitch_gain_rad_per_mps2
    assert math.radians(0.2) <= r.pitch_gain_rad_per_mps2 <= math.radians(0.4)
    assert 0.05 <= abs(r.accel_offset_mps2) <= 0.15


def test_grade_load_factor_pitches_the_body_on_a_slope() -> None:
    default = simulate("standstill-slope", 2, clean=True)
    assert default.car.grade_load_factor == 1.0  # physics: the load transfer of a + g sin(slope)
    car = dataclasses.replace(default.car, pitch_gain_rad_per_mps2=math.radians(0.3))
    r = simulate("standstill-slope", 2, clean=True, car=car)
    slope = math.radians(float(r.truth["slope_deg"][0]))
    assert float(r.truth["pitch_deg"][100]) == pytest.approx(0.3 * 9.80665 * math.sin(slope), rel=1e-6)
    off = simulate("standstill-slope", 2, clean=True, car=dataclasses.replace(car, grade_load_factor=0.0))
    assert float(off.truth["pitch_deg"][100]) == 0.0
