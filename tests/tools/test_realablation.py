"""realablation: the variants are the simulator ablation's switches, each applied to the drive's own
config, and on a real KITTI drive the typical body pitch that default assumes uncalibrated is worth
something (skipped only without ../shared/data)."""

from __future__ import annotations

from pathlib import Path

import pytest

from slope_daemon.cli import main
from slope_daemon.tools.ablation import VARIANTS
from slope_daemon.tools.manifest import load_manifest
from slope_daemon.tools.realablation import REAL_VARIANTS, run_real_ablation, variant_config

DEV = Path(__file__).resolve().parents[2] / "tests" / "data" / "real" / "dev.toml"


def test_the_variants_are_the_simulator_ablations_switches() -> None:
    assert REAL_VARIANTS[0] == ("default", {}, {})
    assert [label for label, _, _ in REAL_VARIANTS[1:]] == [v.label for v in VARIANTS if v.switches]


def test_a_variant_flips_its_switch_on_the_drives_config(data_dir: Path) -> None:
    drive = load_manifest(DEV).select(("rav4-seg40",)).drives[0]
    base = drive.load_config("default")
    cfg = variant_config(drive, {"grade_change_detector": True}, {"pitch_gain_rad_per_mps2": 0.0})
    assert cfg.filter.grade_change_detector is True and base.filter.grade_change_detector is False
    assert cfg.calibration.pitch_gain_rad_per_mps2 == 0.0 != base.calibration.pitch_gain_rad_per_mps2
    assert cfg.accel == base.accel and cfg.dbc_files == base.dbc_files  # the drive's own config otherwise


def _rmse(table: str, label: str) -> float:
    row = next(line for line in table.splitlines() if line.startswith(f"| {label} |"))
    return float(row.split("|")[2])


def test_the_typical_body_pitch_helps_on_a_real_drive(data_dir: Path) -> None:
    table = run_real_ablation(load_manifest(DEV).select(("2011_09_26_drive_0029",)), jobs=2)
    for label, _, _ in REAL_VARIANTS:
        assert f"| {label} |" in table
    assert _rmse(table, "no pitch comp.") > 1.2 * _rmse(table, "default")  # measured 0.350 against 0.225


def test_the_measured_vibration_noise_helps_on_the_rav4(data_dir: Path) -> None:
    """On the simulator it no longer shows; on the real RAV4 (83 Hz, coloured vibration) a fixed R is worse
    (measured 0.437 against 0.430 deg; 0.493 against 0.460 before the load-transfer pitch; on KITTI's 10 Hz
    INS accelerometer it costs 0.005 deg pooled)."""
    table = run_real_ablation(load_manifest(DEV).select(("rav4-seg40",)), jobs=2)
    assert _rmse(table, "no vibration noise (fixed R)") > 1.01 * _rmse(table, "default")


def test_ablation_with_real_refuses_profiles(data_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["benchmark", "--real", str(DEV), "--ablation", "--profiles", "default"]) == 2
    assert "--profiles" in capsys.readouterr().err
