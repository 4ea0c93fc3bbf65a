"""presets/: every vehicle preset builds a decoder on its real DBC; the real Kona EV log replays to 4 deg.

The Kona test is the Done-when of issue 5: the 2019 Kona EV parked nose-up on about 4 % (valid LONG_ACCEL
0.64-0.91 m/s^2, mean 0.69), with LONG_ACCEL_STAT = 1 and raw 0x000/0x7FF (-10.23/+10.24 m/s^2) while the
sensor starts. Replaying it must give a steady slope near asin(0.69/9.81) = 4.0 deg once valid, and no output
row may carry a flagged sample.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest

from slope_daemon import resources
from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.decode import build_decoder
from slope_daemon.canio.logs import ReadStats, read_log
from slope_daemon.config import CalibrationConfig, ValidRule, load_config, load_preset
from slope_daemon.tools.replay import run_replay

# preset -> (real DBC, speed (id, signals), accel (id, signal), validity rule)
PRESETS = {
    "toyota": ("toyota_new_mc_pt_generated.dbc", (0xB4, ("SPEED",)), (0x24, "ACCEL_X"), None),
    "hyundai": ("hyundai_can.dbc", (0x386, ("WHL_SPD_FL", "WHL_SPD_FR", "WHL_SPD_RL", "WHL_SPD_RR")),
                (0x220, "LONG_ACCEL"), ValidRule("LONG_ACCEL_STAT", 0)),
    "vw": ("vw_mqb.dbc", (0xFD, ("ESP_v_Signal",)), (0x101, "ESP_Laengsbeschl"),
           ValidRule("ESP_QBit_Laengsbeschl", 0)),
    "honda": ("honda_civic_touring_2016_can_generated.dbc", (0x158, ("XMISSION_SPEED",)),
              (0x94, "LONG_ACCEL"), None),
    "subaru": ("subaru_global_2017_generated.dbc", (0x139, ("Speed",)), (0x13B, "Longitudinal"), None),
    "mazda": ("mazda_2017.dbc", (0x202, ("SPEED",)), (0x78, "VEHICLE_ACC_X"), None),
    "hyundai-canfd": ("hyundai_canfd.dbc", (0xA0, ("WHL_SpdFLVal", "WHL_SpdFRVal", "WHL_SpdRLVal",
                                                   "WHL_SpdRRVal")), (0xE5, "ESC_LongAccelVal"), None),
}
SIGN_UNCONFIRMED = ("toyota", "vw", "honda", "subaru", "mazda", "hyundai-canfd")

KONA_LOGS = ("230112-7-2019-pcan-ccan-power-off-on-ready-off.csv", "DERIVED_kona_ev_2019_parked.candump.log")
KONA_SLOPE_DEG = math.degrees(math.asin(0.69 / 9.81))  # what the accelerometer reads, as a slope


def kona_slope_deg(profile: str) -> float:
    """The slope the Kona's parked reading means to ``profile``: the paper's reads it as it is; ``default``
    takes off the uncalibrated body's pitch under the slope's load transfer, a gain 1 + g K on the reading
    (a parked car on a slope is held by its tyres' force m g sin(slope), like one accelerating)."""
    if profile != "default":
        return KONA_SLOPE_DEG
    gain = 1.0 + 9.80665 * CalibrationConfig().pitch_gain_rad_per_mps2
    return math.degrees(math.asin(math.sin(math.radians(KONA_SLOPE_DEG)) / gain))


def test_presets_are_package_data() -> None:
    assert resources.preset_dir().parent == Path(resources.__file__).resolve().parent
    assert set(resources.preset_names()) == {*PRESETS, "example"}


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_preset_builds_a_decoder_on_its_dbc(dbc_dir: Path, preset: str) -> None:
    dbc_name, (speed_id, speed_signals), (accel_id, accel_signal), valid = PRESETS[preset]
    cfg = load_config(None, preset=preset, overrides={"dbc": {"files": [str(dbc_dir / dbc_name)]}})
    assert cfg.preset == preset
    assert cfg.speed.signal_names == speed_signals and cfg.accel.signal_names == (accel_signal,)
    assert cfg.accel.valid == valid
    assert cfg.bus.fd is (preset == "hyundai-canfd")
    for inp in (cfg.speed, cfg.accel):  # every preset bounds its inputs (SI plausibility limits)
        assert inp.min is not None and inp.max is not None and inp.min < 0 < inp.max
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    dec = build_decoder(cfg, vehicle)
    assert sorted(dec.keys) == sorted([(speed_id, False), (accel_id, False)])
    speed, accel = dec.inputs
    assert speed.gain == pytest.approx(1 / 3.6)
    assert abs(accel.gain) in (pytest.approx(1.0), pytest.approx(9.80665))


def test_example_preset_is_the_built_in_default() -> None:
    default, example = load_config(), load_config(None, preset="example")
    assert example.speed == default.speed and example.accel == default.accel
    assert example.dbc_files == default.dbc_files
    cfg = example
    build_decoder(cfg, load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message]))


@pytest.mark.parametrize("preset", SIGN_UNCONFIRMED)
def test_unconfirmed_signs_say_so_and_point_to_check(preset: str) -> None:
    text = (resources.preset_dir() / f"{preset}.toml").read_text(encoding="utf-8").lower()
    assert "slope-daemon check" in text
    assert "not confirmed" in text or "not certain" in text or "uncertain" in text


def test_toyota_preset_warns_about_the_no_gravity_signal() -> None:
    text = (resources.preset_dir() / "toyota.toml").read_text(encoding="utf-8")
    assert "DVS0PCS" in text and "gravity" in text
    assert "DVS0PCS" not in "".join(str(v) for v in load_preset("toyota").values())


def test_a_user_file_on_top_of_a_preset(dbc_dir: Path, tmp_path: Path) -> None:
    path = tmp_path / "mycar.toml"
    path.write_text(f'preset = "toyota"\n[dbc]\nfiles = ["{dbc_dir / PRESETS["toyota"][0]}"]\n'
                    "[accel]\nscale = -1\n")
    cfg = load_config(path)
    assert cfg.accel.signal_names == ("ACCEL_X",) and cfg.accel.scale == -1.0
    dec = build_decoder(cfg, load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message]))
    assert dec.inputs[1].gain == -1.0


# --- the real Kona EV log ----------------------------------------------------------------------------------


def _flagged_esp12_frames(path: Path, channel: str) -> int:
    """ESP12 frames with LONG_ACCEL_STAT (bit 24) set on ``channel``, counted straight from the log."""
    return sum(1 for m in read_log(path, ReadStats(), channel)
               if m.arbitration_id == 0x220 and len(m.data) == 8 and m.data[3] & 0x01)


@pytest.mark.parametrize("profile", ["default", "paper"])
@pytest.mark.parametrize("channel", ["can0", "can1"])
@pytest.mark.parametrize("log_name", KONA_LOGS)
def test_kona_ev_parked_gives_four_degrees_and_never_a_flagged_sample(
        dbc_dir: Path, logs_dir: Path, log_name: str, channel: str, profile: str) -> None:
    cfg = load_config(None, preset="hyundai", overrides={"dbc": {"files": [str(dbc_dir / "hyundai_can.dbc")]},
                                                         "filter": {"profile": profile}})
    out = io.StringIO()
    result = run_replay(cfg, logs_dir / log_name, out, channel)
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert len(rows) == result.rows > 500

    # the validity flag: every flagged frame dropped and counted, none used
    flagged = _flagged_esp12_frames(logs_dir / log_name, channel)
    assert flagged > 100
    assert result.pipeline.decoder.drops["flagged invalid"] == flagged
    assert result.pipeline.stats.samples["accel"] > 400

    # not one row built from a flagged sample (those decode to about -10.23 and +10.24 m/s^2)
    used = [r for r in rows if r["status"] not in ("init", "input_timeout")]
    assert used
    for r in used:
        accel = float(r["accel_mps2"])
        assert 0.6 <= accel <= 0.95, r  # the valid LONG_ACCEL of this log: 0.64-0.91 m/s^2
        assert abs(float(r["slope_deg"])) < 10.0, r
    for r in rows:
        assert all(math.isfinite(float(r[k])) for k in ("t", "slope_deg", "grade_pct", "sigma_deg")), r

    # a steady slope near 4.0 deg nose-up once valid (the paper's profile: once converged, DEGRADED
    # "uncertain" since its sigma of 57 deg is above [output] valid_sigma_deg)
    converged = ("valid",) if profile == "default" else ("degraded",)
    valid = [r for r in rows if r["status"] in converged]
    assert len(valid) >= 300  # at least 3 s of valid output at 10 ms
    t_valid = float(valid[0]["t"])
    settled = [float(r["slope_deg"]) for r in valid if float(r["t"]) >= t_valid + 1.0]
    assert len(settled) >= 200
    expected = kona_slope_deg(profile)
    assert min(settled) > expected - 0.3 and max(settled) < expected + 0.3, (min(settled), max(settled))
    assert sum(settled) / len(settled) == pytest.approx(expected, abs=0.15)


# --- every preset end to end: a synthetic parked car on a 3 deg slope, encoded with the real DBC -----------


def _synthetic_log(path: Path, dbc_path: Path, preset: str, slope_deg: float) -> float:
    """Write a candump log of 12 s parked on ``slope_deg``: accel at 100 Hz, speed 0 at 50 Hz, encoded with
    cantools (FD frames for the FD preset). Returns the slope that the quantised accel raw values mean."""
    cfg = load_config(None, preset=preset, overrides={"dbc": {"files": [str(dbc_path)]}})
    db = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message]).databases[0][1]
    speed_msg, accel_msg = (db.get_message_by_name(str(m)) for m in (cfg.speed.message, cfg.accel.message))
    accel_sig = accel_msg.get_signal_by_name(accel_signal := cfg.accel.signal_names[0])
    unit = 9.80665 if accel_sig.unit == "g" else 1.0
    rng = np.random.default_rng(11)
    fd = cfg.bus.fd
    lines, raws = [], []
    for k in range(1200):
        t = 100.0 + k * 0.01
        noise = int(rng.integers(-2, 3))
        raw = round((9.80665 * math.sin(math.radians(slope_deg)) / unit - accel_sig.offset) / accel_sig.scale)
        raws.append(raw + noise)
        frames = [(accel_msg, {accel_signal: raw + noise})]
        if k % 2 == 0:
            frames.append((speed_msg, {}))
        for msg, raw_values in frames:
            values = {s.name: raw_values.get(s.name, 0) for s in msg.signals}
            data = msg.encode(values, scaling=False, strict=False, padding=False)
            sep = "##1" if fd else "#"
            lines.append(f"({t:.6f}) can0 {msg.frame_id:03X}{sep}{data.hex().upper()}")
    path.write_text("\n".join(lines) + "\n")
    mean_phys = (sum(raws) / len(raws) * accel_sig.scale + accel_sig.offset) * unit
    return math.degrees(math.asin(mean_phys / 9.80665))


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_end_to_end_on_a_slope(dbc_dir: Path, tmp_path: Path, preset: str) -> None:
    dbc_path = dbc_dir / PRESETS[preset][0]
    log = tmp_path / f"{preset}.log"
    want = _synthetic_log(log, dbc_path, preset, 3.0)
    cfg = load_config(None, preset=preset, overrides={"dbc": {"files": [str(dbc_path)]}})
    out = io.StringIO()
    result = run_replay(cfg, log, out, "can0")
    assert not result.pipeline.decoder.drops, result.summary()
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    late = [float(r["slope_deg"]) for r in rows if r["status"] == "valid" and float(r["t"]) > 108.0]
    assert len(late) > 300, result.summary()
    assert sum(late) / len(late) == pytest.approx(want, abs=0.2)
    assert want == pytest.approx(3.0, abs=0.3)
