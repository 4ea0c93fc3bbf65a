"""calibrate: offset, pitch gain and sign recovered from simulated flat drives; refusals; written config."""

from __future__ import annotations

import io
import math
import sys
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from slope_daemon.calibration.fit import OFFSET_SIGMA_FLOOR_MPS2, fit
from slope_daemon.calibration.inputs import GRID_DT_S, MIN_FIT_S, Grade, decode_frames, prepare
from slope_daemon.calibration.result import FLAT_LIMIT_MPS2, USELESS_OFFSET_SIGMA_MPS2
from slope_daemon.calibration.signal import gaussian, pitch_mode
from slope_daemon.calibration.solver import DELAY_RANGE_S
from slope_daemon.calibration.write import config_toml
from slope_daemon.cli import main
from slope_daemon.config import CalibrationConfig, Config, load_config
from slope_daemon.errors import CalibrationError, LogError
from slope_daemon.estimation.prefilter import PitchModel
from slope_daemon.sim import draw_car, messages, scenarios, simulate, write_candump, write_truth
from slope_daemon.sim import road as rd
from slope_daemon.sim import vehicle as vh
from slope_daemon.sim.params import SensorParams
from slope_daemon.sim.scenarios import Plan
from slope_daemon.tools.calibrate import run_calibrate, sim_calibrator
from slope_daemon.tools.evaluate import evaluate, load_estimates, load_truth
from slope_daemon.units import G_MPS2


def effective_gain(seed: int) -> float:
    """The pitch gain the estimator needs with the speed scale left at 1: the steady accelerometer gain
    c (1 + g K) of the car (c = 1 / tyre scale) expressed as 1 + g K_eff. The tyre error and the pitch gain
    cannot be told apart on a drive without a distance reference; their sum is what the fit pins."""
    car = draw_car(seed)
    c = 1.0 / car.tyre_scale
    return (c * (1.0 + G_MPS2 * car.pitch_gain_rad_per_mps2) - 1.0) / G_MPS2


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_offset_and_gain_match_the_simulated_car(seed: int) -> None:
    sim = simulate("flat-calibration", seed)
    result = fit(decode_frames(load_config(), messages(sim.frames)))
    assert result.problems == ()
    assert result.accel_sign == 1.0
    assert result.accel_offset_mps2 == pytest.approx(sim.car.accel_offset_mps2, abs=0.004)  # 0.02 deg
    assert OFFSET_SIGMA_FLOOR_MPS2 <= result.accel_offset_sigma_mps2 < 0.02  # far below the uncalibrated 0.08
    assert abs(result.accel_offset_mps2 - sim.car.accel_offset_mps2) <= 2.0 * result.accel_offset_sigma_mps2
    assert math.degrees(result.pitch_gain_rad_per_mps2) == pytest.approx(
        math.degrees(effective_gain(seed)), abs=0.015)
    assert 0.8 < result.pitch_freq_hz < 3.0
    assert result.r2 > 0.999
    assert result.residual_rms_mps2 < 0.06
    lo, hi = result.excitation_mps2
    assert lo < -3.0 and hi > 2.0
    assert 0.015 <= result.speed_delay_s <= 0.035  # the simulated ECU's 20 ms (+ sampling)


@pytest.mark.parametrize("seed", [5, 6, 7, 8, 9, 10])
def test_offset_sigma_covers_the_true_offset(seed: int) -> None:
    """More cars: the true offset within 3 of the fitted 1-sigma (the sigma the estimator publishes)."""
    sim = simulate("flat-calibration", seed)
    result = fit(decode_frames(load_config(), messages(sim.frames)))
    assert result.problems == ()
    assert OFFSET_SIGMA_FLOOR_MPS2 <= result.accel_offset_sigma_mps2 < 0.02
    assert abs(result.accel_offset_mps2 - sim.car.accel_offset_mps2) <= 3.0 * result.accel_offset_sigma_mps2
    assert result.calibration().accel_offset_sigma_mps2 == round(result.accel_offset_sigma_mps2, 5)


def test_reversed_sensor_is_detected_and_offset_kept_in_the_sensor_frame() -> None:
    car = replace(draw_car(3), accel_sign=-1.0)
    sim = simulate("flat-calibration", 3, car=car)
    result = fit(decode_frames(load_config(), messages(sim.frames)))
    assert result.accel_sign == -1.0
    assert result.accel_offset_mps2 == pytest.approx(car.accel_offset_mps2, abs=0.004)
    assert abs(result.accel_offset_mps2 - car.accel_offset_mps2) <= 3.0 * result.accel_offset_sigma_mps2
    assert math.degrees(result.pitch_gain_rad_per_mps2) == pytest.approx(
        math.degrees(effective_gain(3)), abs=0.015)


def test_config_scale_minus_one_on_a_normal_log_gives_sign_minus_one(tmp_path: Path) -> None:
    sim = simulate("flat-calibration", 2)
    log = tmp_path / "flat.log"
    write_candump(sim.frames, log, "can0")
    src = tmp_path / "car.toml"
    src.write_text('[accel]\nscale = -1.0\n[filter]\nprofile = "paper"\n', encoding="utf-8")
    out = tmp_path / "calibrated.toml"
    report = run_calibrate(load_config(src), log, out, None)
    assert "reversed" in report
    cfg = load_config(out)
    assert cfg.calibration.accel_sign == -1.0
    assert cfg.accel.scale == -1.0  # the input config's content is kept ...
    assert cfg.filter.profile == "paper"
    # decoded = -(f + b): the estimator's sign * decoded - offset = f with the offset b of the sensor frame
    assert cfg.calibration.accel_offset_mps2 == pytest.approx(sim.car.accel_offset_mps2, abs=0.004)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_calibration_shows_its_progress_on_a_terminal(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """On a terminal, stderr shows the decoding (with its frames) and the fit as a progress line."""
    sim = simulate("flat-calibration", 1)
    log = tmp_path / "flat.log"
    write_candump(sim.frames, log, "can0")
    err = _Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    run_calibrate(load_config(), log, tmp_path / "cal.toml", "can0")
    shown = err.getvalue()
    assert "calibrate" in shown and "1/2" in shown and "2/2" in shown and "frames" in shown
    assert shown.endswith("\n")


def test_written_config_loads_back_with_the_fit_and_is_used(tmp_path: Path) -> None:
    sim = simulate("flat-calibration", 1)
    log = tmp_path / "flat.log"
    write_candump(sim.frames, log, "can0")
    out = tmp_path / "sub" / "cal.toml"
    out.parent.mkdir()
    report = run_calibrate(load_config(), log, out, "can0")
    for word in ("residual RMS", "R^2", "excitation", "samples", "deg per m/s^2", "m/s^2 (", "1 sigma"):
        assert word in report
    cfg = load_config(out)
    assert cfg.calibration.accel_offset_mps2 == pytest.approx(sim.car.accel_offset_mps2, abs=0.004)
    written = tomllib.loads(out.read_text(encoding="utf-8"))["calibration"]["accel_offset_sigma_mps2"]
    assert cfg.calibration.accel_offset_sigma_mps2 == written
    assert OFFSET_SIGMA_FLOOR_MPS2 <= written < 0.02  # the fit's own, not the uncalibrated default 0.08
    assert abs(cfg.calibration.accel_offset_mps2 - sim.car.accel_offset_mps2) <= 3.0 * written
    assert cfg.calibration.pitch_gain_rad_per_mps2 > 0.003
    assert cfg.dbc_files == load_config().dbc_files
    assert "dbc" not in tomllib.loads(out.read_text(encoding="utf-8"))  # the shipped DBC: no installed path
    assert not list(out.parent.glob("*.tmp"))


@pytest.mark.parametrize("scenario", ["uphill", "downhill"])
def test_hilly_drive_is_refused_as_not_flat_enough(tmp_path: Path, scenario: str) -> None:
    """A 5-8 deg climb: the offset would take its mean slope, and what the road leaves in it is more than an
    uncalibrated car's sigma, so the calibration would be useless."""
    sim = simulate(scenario, 1)
    log = tmp_path / "hills.log"
    write_candump(sim.frames, log, "can0")
    out = tmp_path / "cal.toml"
    with pytest.raises(CalibrationError, match="not flat enough") as exc:
        run_calibrate(load_config(), log, out, None)
    assert f"no better than an uncalibrated car (+-{USELESS_OFFSET_SIGMA_MPS2})" in str(exc.value)
    assert "\n" not in str(exc.value)
    assert not out.exists()
    result = fit(decode_frames(load_config(), messages(sim.frames)))
    assert result.accel_offset_sigma_mps2 >= max(USELESS_OFFSET_SIGMA_MPS2, result.fit_offset_sigma_mps2)
    assert result.slow is not None and result.slow.road_mps2 > 0.3  # 2-5 deg of road in the residual


def test_steady_drive_is_refused_for_too_little_excitation() -> None:
    sim = simulate("highway-hills", 2)
    result = fit(decode_frames(load_config(), messages(sim.frames)))
    assert any("too little excitation" in p for p in result.problems)


def test_short_log_is_refused() -> None:
    msgs = list(messages(simulate("flat-calibration", 1).frames))
    first = msgs[0].timestamp
    with pytest.raises(CalibrationError, match="too short"):
        fit(decode_frames(load_config(), [m for m in msgs if m.timestamp < first + 20.0]))


def test_a_log_without_readable_frames_is_a_log_error(tmp_path: Path) -> None:
    """As for replay, tune and smooth (exit 9): not a calibration the data cannot support (exit 10)."""
    log = tmp_path / "none.log"
    write_candump(simulate("flat-calibration", 1).frames[:10], log, "can0")
    want = r"no readable CAN frames on channel 'can1' \(channels in the log: can0\)"
    with pytest.raises(LogError, match=want):
        run_calibrate(load_config(), log, tmp_path / "cal.toml", "can1")
    assert not (tmp_path / "cal.toml").exists()


def test_config_toml_round_trips_defaults() -> None:
    cfg = load_config()
    cal = CalibrationConfig(accel_offset_mps2=0.1, accel_sign=-1.0)
    text = config_toml(cfg, cal, "header\nline two")
    assert text.startswith("# header\n# line two\n")
    doc = tomllib.loads(text)
    assert doc["calibration"]["accel_sign"] == -1.0
    assert doc["accel"]["valid"] == {"signal": "LongAccelValid", "equals": 1}


def test_config_toml_writes_dbc_files_only_when_not_the_shipped_default(tmp_path: Path) -> None:
    default = load_config()
    assert "dbc" not in tomllib.loads(config_toml(default, default.calibration))
    assert "example_vehicle.dbc" not in config_toml(default, default.calibration)
    own = tmp_path / "cars" / default.dbc_files[0].name  # the same name and content, the user's own file
    own.parent.mkdir()
    own.write_bytes(default.dbc_files[0].read_bytes())
    cfg = load_config(overrides={"dbc": {"files": [str(own)]}})
    doc = tomllib.loads(config_toml(cfg, cfg.calibration))
    assert doc["dbc"] == {"files": [str(own.resolve())]}
    written = tmp_path / "cal.toml"
    written.write_text(config_toml(cfg, cfg.calibration), encoding="utf-8")
    assert load_config(written).dbc_files == (own.resolve(),)
    both = load_config(overrides={"dbc": {"files": [str(default.dbc_files[0]), str(own)]}})
    assert tomllib.loads(config_toml(both, both.calibration))["dbc"]["files"] == [
        str(default.dbc_files[0].resolve()), str(own.resolve())]


def test_pitch_mode_settles_at_unit_gain_and_rings_like_a_second_order_mode() -> None:
    u = np.concatenate((np.zeros(10), np.ones(1000)))
    p = pitch_mode(u, 1.5, 0.3, 0.01)
    assert p[-1] == pytest.approx(1.0, abs=1e-6)
    overshoot = p.max() - 1.0
    assert overshoot == pytest.approx(math.exp(-math.pi * 0.3 / math.sqrt(1 - 0.09)), abs=0.01)


def test_pitch_mode_is_the_estimators_pitch_model_on_a_grid() -> None:
    """One discretisation: the calibration's array mode is the estimator's per-sample PitchModel (the
    array reports the state before the step driven by u[k])."""
    rng = np.random.default_rng(4)
    u = np.cumsum(rng.normal(0.0, 0.1, 300))
    p = pitch_mode(u, 1.4, 0.4, 0.01)
    pm = PitchModel(1.0, 1.4, 0.4)
    pm.reset(float(u[0]))
    assert p[0] == u[0]
    assert [pm.step(0.01, float(uk)) for uk in u[:-1]] == p[1:].tolist()


def test_gaussian_derivative_differentiates_a_ramp() -> None:
    t = np.arange(500) * 0.01
    k = gaussian(0.06, 0.01, derivative=True)
    d = np.convolve(3.0 * t, k, mode="same")
    assert np.allclose(d[50:-50], 3.0)
    assert gaussian(0.06, 0.01).sum() == pytest.approx(1.0)


def test_sim_calibrator_is_the_fit_of_the_seeds_flat_drive() -> None:
    cal = sim_calibrator(4)
    assert cal.accel_offset_mps2 == pytest.approx(draw_car(4).accel_offset_mps2, abs=0.004)
    assert OFFSET_SIGMA_FLOOR_MPS2 <= cal.accel_offset_sigma_mps2 < 0.02
    assert cal.speed_scale == 1.0 and cal.accel_sign == 1.0


def _there_and_back(rng: np.random.Generator) -> Plan:
    """Out over a 2-degree rolling road with accelerations and brakings, stop, back over it (reversed)."""
    pts: list[tuple[float, float]] = [(0.0, 0.0), (5.0, 0.0)]
    legs = ((50, 2.5, 5), (0, 3.0, 4), (30, 1.5, 3), (60, 2.0, 6), (20, 2.0, 3), (0, 4.0, 5))
    for v_kmh, rate, hold in legs:
        t, v = pts[-1]
        t += abs(v_kmh - v) / 3.6 / rate
        pts += [(t, v_kmh), (t + hold, v_kmh)]
    out = vh.knots(pts)
    d = vh.from_speed(np.concatenate((out, out[::-1][1:])))
    total = float(d.dist_m[-1])
    s = np.linspace(0.0, total, 2001)
    p = np.where(s <= total / 2, s, total - s)
    r = (math.radians(2.0) * np.sin(2 * np.pi * p / 350.0) * np.clip(p / 50.0, 0, 1)
         * np.clip((total / 2 - p) / 50.0, 0, 1))
    return Plan(d, rd.grade_table(s, np.tan(np.where(s <= total / 2, r, -r))))


@pytest.fixture()
def there_and_back(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setitem(scenarios.SCENARIOS, "there-and-back",
                        scenarios.Scenario("there-and-back", "test only", _there_and_back))
    return "there-and-back"


@pytest.mark.parametrize("seed", [1, 3])
def test_there_and_back_over_a_hilly_road_cancels_the_road(tmp_path: Path, there_and_back: str,
                                                          seed: int) -> None:
    sim = simulate(there_and_back, seed)
    samples = decode_frames(load_config(), messages(sim.frames))
    one_way = fit(samples)  # as a one-way drive: the road seen, and its offset far less certain
    assert one_way.flat_rms_mps2 > FLAT_LIMIT_MPS2
    log = tmp_path / "tab.log"
    write_candump(sim.frames, log, "can0")
    report = run_calibrate(load_config(), log, tmp_path / "cal.toml", None)
    assert "there-and-back, cancelled" in report
    cal = load_config(tmp_path / "cal.toml").calibration
    assert cal.accel_offset_mps2 == pytest.approx(sim.car.accel_offset_mps2, abs=0.004)
    assert abs(cal.accel_offset_mps2 - sim.car.accel_offset_mps2) <= 3.0 * cal.accel_offset_sigma_mps2
    assert math.degrees(cal.pitch_gain_rad_per_mps2) == pytest.approx(
        math.degrees(effective_gain(seed)), abs=0.04)
    result = fit(samples, there_and_back=True)
    assert result.road_max_deg == pytest.approx(2.0, abs=0.3)
    assert result.accel_offset_sigma_mps2 < 0.5 * one_way.accel_offset_sigma_mps2


def test_one_way_hilly_drive_fails_the_there_and_back_model_too() -> None:
    samples = decode_frames(load_config(), messages(simulate("urban-bumps", 2).frames))
    assert any(p.startswith("not flat") for p in fit(samples, there_and_back=True).problems)


@pytest.mark.parametrize("seed", range(6))
def test_decoded_samples_are_cut_at_clock_steps_and_ordered_in_each(seed: int) -> None:
    """Steps back and forward of generated sizes at generated places: each segment's samples are those of
    its frames decoded alone, in time order, and the fit sees the longest one (never the whole span)."""
    rng = np.random.default_rng(seed)
    msgs = list(messages(simulate("uphill", 1).frames))
    cuts = np.sort(rng.choice(np.arange(100, len(msgs) - 100), size=int(rng.integers(1, 4)), replace=False))
    shifts = rng.choice([-1, 1], size=len(cuts)) * 10.0 ** rng.uniform(0.0, 9.0, size=len(cuts))
    parts = np.split(np.arange(len(msgs)), cuts)
    offset = np.concatenate([[0.0], np.cumsum(shifts)])
    stepped = [_replace_time(msgs[i], msgs[i].timestamp + offset[k]) for k, idx in enumerate(parts)
               for i in idx]
    samples = decode_frames(load_config(), stepped)
    assert samples.segment_count == len(parts)
    for k, idx in enumerate(parts):
        alone = decode_frames(load_config(), [stepped[i] for i in idx])
        mine = samples.segment(k)
        assert np.array_equal(mine.t_speed_s, alone.t_speed_s) and np.array_equal(mine.t_accel_s,
                                                                                     alone.t_accel_s)
        assert np.all(np.diff(mine.t_accel_s) >= 0.0)
    spans = [float(np.ptp([stepped[i].timestamp for i in idx])) for idx in parts]
    longest_s = float(samples.overlaps_s()[samples.longest_index()])
    assert longest_s <= max(spans)
    if longest_s < MIN_FIT_S:
        with pytest.raises(CalibrationError, match=f"longest of its {len(parts)} clock segments"):
            prepare(samples)
    else:
        assert prepare(samples).t_s.size <= longest_s / GRID_DT_S + 2


def _replace_time(msg: can.Message, t: float) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       data=msg.data, channel=msg.channel, check=False)


def test_grade_is_known_only_between_known_rows_close_together() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 2.0, 2.1])
    slope = np.array([0.0, 0.01, math.nan, 0.03, 0.04, 0.05, 0.06])
    value, known = Grade(t, slope).on(np.array([0.05, 0.15, 0.25, 0.35, 1.0, 2.05, 3.0, -1.0]))
    assert known.tolist() == [True, False, False, True, False, True, False, False]  # a NaN row, a 1.6 s gap
    assert value[0] == pytest.approx(0.005) and value[3] == pytest.approx(0.035)
    assert value[1] == value[4] == 0.0
    assert not Grade(t[:1], slope[:1]).on(np.array([0.0]))[1].any()


@pytest.fixture(scope="module")
def bumps_drive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """urban-bumps seed 2 (grades of +-2 deg, accelerations and stops) as a log and its truth as the
    reference grade."""
    folder = tmp_path_factory.mktemp("bumps")
    sim = simulate("urban-bumps", 2)
    write_candump(sim.frames, folder / "bumps.log", "can0")
    write_truth(sim.truth, folder / "bumps.csv")
    return folder / "bumps.log", folder / "bumps.csv"


def test_calibrate_against_a_reference_writes_the_fit_and_the_speed_lag(
        tmp_path: Path, bumps_drive: tuple[Path, Path]) -> None:
    log, ref = bumps_drive
    out = tmp_path / "cal.toml"
    report = run_calibrate(load_config(), log, out, None, reference=ref)
    assert "a reference grade" in report and "road gain" in report
    assert "speed_delay_s = " in report and "written (the speed lags the accelerometer)" in report
    car = simulate("urban-bumps", 2).car
    cfg = load_config(out)
    assert cfg.calibration.accel_offset_mps2 == pytest.approx(car.accel_offset_mps2, abs=0.005)
    assert OFFSET_SIGMA_FLOOR_MPS2 <= cfg.calibration.accel_offset_sigma_mps2 < 0.02
    assert 0.015 <= cfg.filter.speed_delay_s <= 0.035  # the simulated ECU's 20 ms, written ...
    assert f"against {ref.name}" in out.read_text(encoding="utf-8").splitlines()[0]
    kept = tmp_path / "kept.toml"
    assert main(["calibrate", str(log), "--reference", str(ref), "--keep-speed-delay", "--out",
                 str(kept)]) == 0
    assert load_config(kept).filter.speed_delay_s == 0.0  # ... unless the config's is kept


def _late_accelerometer(folder: Path, lag_s: float) -> str:
    """urban-bumps seed 2 with the accelerometer ``lag_s`` later than the speed, calibrated against its
    truth: the report."""
    sim = simulate("urban-bumps", 2, sensor_params=replace(SensorParams(), speed_delay_s=-lag_s))
    write_candump(sim.frames, folder / "late.log", "can0")
    write_truth(sim.truth, folder / "late.csv")
    return run_calibrate(load_config(), folder / "late.log", folder / "cal.toml", None,
                         reference=folder / "late.csv")


def test_an_accelerometer_later_than_the_speed_is_written_as_a_negative_lag(tmp_path: Path) -> None:
    """The RAV4's accelerometer comes 45 ms after its speed (README "Calibration"): a lag below 0 is
    written as it is (it was clipped to 0), and the estimator's speed row models it."""
    report = _late_accelerometer(tmp_path, 0.03)
    assert "written (the accelerometer lags the speed)" in report and "the speed ahead" in report
    assert -0.04 <= load_config(tmp_path / "cal.toml").filter.speed_delay_s <= -0.015  # + sampling, latency
    assert "the lag may be beyond" not in report


def test_a_lag_beyond_the_search_says_so(tmp_path: Path) -> None:
    """A true 90 ms fits as about -48 ms: the search stops short of its end, so the report says so."""
    report = _late_accelerometer(tmp_path, 0.09)
    assert "ms of the end of the searched -50 .. +150 ms: the lag may be beyond" in report
    written = load_config(tmp_path / "cal.toml").filter.speed_delay_s
    assert DELAY_RANGE_S[0] <= written < DELAY_RANGE_S[0] + 0.01


@pytest.mark.parametrize(("content", "message"), [
    ("t,speed\n1,2\n", "missing column slope_deg"),
    ("t,slope_deg\n1,flat\n", "line 2: column 'slope_deg': 'flat' is not a number"),
    ("t,slope_deg\n1,nan\n2,\n", "no row with a known slope"),
    ("t,slope_deg\n1,0.5\n2,0.5\n", "do not overlap in time"),
    ("", "missing column(s) t"),
])
def test_a_bad_reference_is_one_line_and_exit_9(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  bumps_drive: tuple[Path, Path], content: str,
                                                  message: str) -> None:
    log, _ = bumps_drive
    ref = tmp_path / "ref.csv"
    ref.write_text(content, encoding="utf-8")
    out = tmp_path / "cal.toml"
    assert main(["calibrate", str(log), "--reference", str(ref), "--out", str(out)]) == 9
    err = capsys.readouterr().err.strip()
    assert err.startswith("slope-daemon: ") and message in err and "\n" not in err
    assert not out.exists()
    assert main(["calibrate", str(log), "--reference", str(tmp_path / "none.csv"), "--out", str(out)]) == 9
    assert main(["calibrate", str(log), "--reference", str(ref), "--out", str(ref)]) == 11  # an input


def _rav4(data_dir: Path, dbc_dir: Path, tmp_path: Path) -> tuple[Config, Path, Path]:
    folder = data_dir / "real" / "comma2k19_rav4"
    src = tmp_path / "rav4.toml"
    src.write_text('preset = "toyota"\n[accel]\nscale = -1.0\n', encoding="utf-8")
    cfg = load_config(src, overrides={"dbc": {"files": [str(dbc_dir / "toyota_new_mc_pt_generated.dbc")]}})
    return (cfg, folder / "DERIVED_comma2k19_rav4_seg40.candump.log",
            folder / "DERIVED_comma2k19_rav4_seg40_reference_10hz.csv")


def test_real_rav4_against_its_ins_grade(data_dir: Path, dbc_dir: Path, tmp_path: Path) -> None:
    """The real Toyota RAV4 drive (README "Calibration" has these numbers): the configured scale -1 already
    turns ACCEL_X forward, so the fitted sign is +1; the offset is -0.44 deg of slope with the road gain
    +0.02 applied (beyond the body's pitch under the climb's load transfer, g K = 0.065); the speed reads
    45 ms *ahead* of the accelerometer, written as it is (it was written as 0 before 2026-12-22), near the
    searched end, which the report says. Without the reference its 2 deg hills leave the offset no better
    known than an uncalibrated car's: refused."""
    cfg, log, ref = _rav4(data_dir, dbc_dir, tmp_path)
    out = tmp_path / "cal.toml"
    report = run_calibrate(cfg, log, out, "can0", reference=ref)
    assert "as configured (+1)" in report
    cal = load_config(out)
    assert cal.calibration.accel_sign == 1.0
    assert cal.calibration.accel_offset_mps2 == pytest.approx(-0.069, abs=0.01)
    assert cal.calibration.accel_offset_sigma_mps2 < 0.01
    assert math.degrees(cal.calibration.pitch_gain_rad_per_mps2) == pytest.approx(0.37, abs=0.1)
    assert cal.calibration.pitch_freq_hz == 0.0  # the data do not determine a pitch mode
    assert cal.filter.speed_delay_s == pytest.approx(-0.045, abs=0.002)
    assert "speed lag           -45 +- 0 ms (the speed ahead" in report and "the lag may be beyond" in report
    assert cal.accel.scale == pytest.approx(-1.0 / 1.021, abs=0.005)  # the road gain, applied
    assert cal.calibration.speed_scale == pytest.approx(-cal.accel.scale, abs=1e-5)
    with pytest.raises(CalibrationError, match="not flat enough"):
        run_calibrate(cfg, log, tmp_path / "flat.toml", "can0")
    # what the calibration is worth, on this drive, through the offline smoother (0.46 deg uncalibrated)
    est = tmp_path / "est.csv"
    assert main(["replay", str(log), "--config", str(out), "--channel", "can0", "--smooth",
                 "--out", str(est)]) == 0
    metrics = evaluate(load_estimates(est), load_truth(ref))
    assert abs(metrics.bias_deg) < 0.1 and metrics.rmse_deg < 0.25  # measured -0.02 and 0.21 (0.24 with 0 ms)
