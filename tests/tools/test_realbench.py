"""realbench: the metrics on synthetic estimates with a known error (offset-removed RMSE, the 2-sigma
fraction, the lag, VALID, pooling), a synthetic manifest end to end (table, masks, plot, command line), and
the development manifest on the RAV4 and one KITTI drive (skipped only without ../shared/data)."""

from __future__ import annotations

import math
import re
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from slope_daemon.cli import main
from slope_daemon.tools import realbench as rb
from slope_daemon.tools.drives import reference_of
from slope_daemon.tools.manifest import load_manifest
from slope_daemon.tools.reference import Table

WriteOxts = Callable[..., Path]  # the write_oxts fixture of conftest.py
REPO = Path(__file__).resolve().parents[2]
DEV = REPO / "tests" / "data" / "real" / "dev.toml"
COLUMNS = ("n", "VALID", "bias deg", "RMSE deg", "RMSE-bias deg", "p95 deg", "max deg", "max-bias deg",
           "within ±2σ", "lag s")


def _truth(duration_s: float = 60.0) -> Table:
    t = np.round(np.arange(0.0, duration_s, 0.1), 6)
    return {"t": t, "slope_deg": 3.0 * np.sin(2 * math.pi * t / 20.0)}


def _est(t: np.ndarray, slope: np.ndarray, sigma: float, init_s: float = 0.0) -> Table:
    status = np.where(t < t[0] + init_s, "init", "valid")
    return {"t": t, "slope_deg": slope, "sigma_deg": np.full(len(t), sigma), "status": status}


def test_offset_noise_and_two_sigma_on_the_reference_grid() -> None:
    truth = _truth()
    noise = np.random.default_rng(3).normal(0.0, 0.2, len(truth["t"]))
    slope = np.asarray(truth["slope_deg"], dtype=np.float64)  # a Table's column is an NDArray[np.generic]
    run = rb.score("d", "p", _est(truth["t"], slope + 0.5 + noise, 0.25), truth)
    s = rb.stats([run])
    e = 0.5 + noise  # every sample counts: rows at the reference's own times, VALID from the first
    assert s["n"] == len(e)
    assert s["bias"] == pytest.approx(np.mean(e))
    assert s["rmse"] == pytest.approx(math.sqrt(np.mean(e**2)))
    assert s["rmse_c"] == pytest.approx(np.std(noise))
    assert s["p95"] == pytest.approx(np.percentile(np.abs(e), 95))
    assert s["max"] == pytest.approx(np.max(np.abs(e)))
    assert s["max_c"] == pytest.approx(np.max(np.abs(noise - noise.mean())))
    assert s["sigma2"] == pytest.approx(np.mean(np.abs(e) <= 0.5))
    assert 0.4 < s["sigma2"] < 0.6  # half of the samples: an offset the sigma does not cover
    assert s["valid"] == 1.0


def test_lag_and_valid_fraction_on_the_output_grid() -> None:
    truth = _truth()
    t = np.round(np.arange(0.0, 60.0, 0.01), 6)
    est = _est(t, 3.0 * np.sin(2 * math.pi * (t - 0.4) / 20.0) - 0.2, 0.1, init_s=6.0)
    s = rb.stats([rb.score("d", "p", est, truth)])
    assert s["lag"] == pytest.approx(0.4, abs=0.02)
    assert s["valid"] == pytest.approx(0.9, abs=0.002)  # INIT for the first 6 of 60 s
    assert s["n"] == pytest.approx(0.9 * len(truth["t"]), abs=2)  # counted from the first VALID row
    assert s["rmse_c"] < s["rmse"]  # the lag leaves an error around the -0.2 deg offset


def test_pooled_rows_remove_each_drives_own_mean() -> None:
    def run(name: str, err: list[float]) -> rb.DriveRun:
        e = np.array(err)
        return rb.DriveRun(name, "p", e, np.ones(len(e)), len(e), 2 * len(e), 0.1 * len(e))

    a, b = run("a", [1.0, 1.2, 0.8]), run("b", [-2.0, -2.5, -1.5, -2.0])
    s = rb.stats([a, b])
    centred = np.array([0.0, 0.2, -0.2, 0.0, -0.5, 0.5, 0.0])
    assert s["rmse_c"] == pytest.approx(math.sqrt(np.mean(centred**2)))
    assert s["rmse"] == pytest.approx(math.sqrt(np.mean(np.concatenate([a.err_deg, b.err_deg]) ** 2)))
    assert s["max_c"] == pytest.approx(0.5)
    assert s["valid"] == pytest.approx(0.5)
    assert s["lag"] == pytest.approx((0.3 * 3 + 0.4 * 4) / 7)  # weighted by the drives' samples
    assert s["sigma2"] == pytest.approx(6 / 7)  # sigma 1: only -2.5 is beyond 2 sigma
    empty = rb.stats([run("c", [])])
    assert empty["n"] == 0 and all(math.isnan(empty[k]) for k in ("rmse", "rmse_c", "sigma2", "lag"))


def _rows(table: str) -> dict[tuple[str, str], dict[str, str]]:
    """The first markdown table's rows: (drive, profile) -> {column: cell}."""
    lines = [ln for ln in table.splitlines() if ln.startswith("| ")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    out = {}
    for ln in lines[1:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        if len(cells) != len(head):
            break  # the second table
        out[(cells[0], cells[1])] = dict(zip(head, cells, strict=True))
    return out


def test_a_synthetic_manifest_end_to_end(tmp_path: Path, write_oxts: WriteOxts,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    write_oxts(tmp_path / "up_oxts.csv", n=300, grade=0.05)
    write_oxts(tmp_path / "down_oxts.csv", n=300, grade=-0.03, seed=8)
    (tmp_path / "kitti.toml").write_text((DEV.parent / "kitti.toml").read_text())
    manifest = tmp_path / "m.toml"
    manifest.write_text(textwrap.dedent("""\
        [[drive]]
        name = "up"
        group = "synthetic"
        table = "up_oxts.csv"
        format = "kitti-oxts"
        config = "kitti.toml"
        masks = [[10.0, 15.0]]
        plot = true

        [[drive]]
        name = "down"
        group = "synthetic"
        table = "down_oxts.csv"
        format = "kitti-oxts"
        config = "kitti.toml"
        pooled = false
        note = "kept aside"
        """))
    png = tmp_path / "up.png"
    assert main(["benchmark", "--real", str(manifest), "--jobs", "1", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    rows = _rows(out)
    for profile in rb.PROFILES:
        up = rows[("up", profile)]
        assert all(up[c] != "n/a" for c in COLUMNS if c != "lag s")  # a steady grade: no lag to find
        assert rows[("**pooled synthetic** (1 drives)", profile)]["RMSE deg"] == up["RMSE deg"]
        assert ("down (not pooled)", profile) in rows
    plain = rows[("up", "plain-kf")]
    assert abs(float(plain["bias deg"])) < 0.3 and float(plain["RMSE-bias deg"]) < 0.3
    masked = reference_of(load_manifest(manifest).drives[0])
    t = np.asarray(masked["t"], dtype=np.float64)
    assert np.isnan(np.asarray(masked["slope_deg"])[(t >= 10.0) & (t <= 15.0)]).all()
    assert 200 < int(plain["n"]) <= 300 - 10 - 51  # the window's edges and the mask are not counted
    assert "- down: kept aside" in out and "- up: masked 10-15 s" in out
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_the_development_manifest_on_the_rav4_and_one_kitti_drive(data_dir: Path) -> None:
    manifest = load_manifest(DEV).select(("rav4-seg40", "2011_09_26_drive_0029"))
    table = rb.run_real_benchmark(manifest, jobs=2)
    rows = _rows(table)
    for drive in ("rav4-seg40", "2011_09_26_drive_0029", "**pooled rav4** (1 drives)",
                  "**pooled kitti** (1 drives)"):
        for profile in rb.PROFILES:
            row = rows[(drive, profile)]
            assert all(re.fullmatch(r"-?\d+(\.\d+)?( %)?", row[c]) for c in COLUMNS), row
            assert int(row["n"]) > 150
    assert "RMSE with each drive's mean error removed" in table


def test_the_full_development_manifest_loads(data_dir: Path) -> None:
    m = load_manifest(DEV)
    names = [d.name for d in m.drives]
    assert len(names) == 10 and names[0] == "rav4-seg40"
    assert [d.name for d in m.drives if not d.pooled] == ["2011_09_28_drive_0043"]
    assert [d.masks for d in m.drives if d.masks] == [((70.0, 135.0),)]
    assert [d.name for d in m.drives if d.plot] == ["2011_09_30_drive_0033"]
    rav4 = m.drives[0].load_config("default")
    assert rav4.preset == "toyota" and rav4.accel.scale == -1.0 and m.drives[0].channel == "can0"


def test_default_meets_its_real_drive_pins(data_dir: Path) -> None:
    """Issue 14's targets, pinned with some slack on the development drives (uncalibrated): measured
    RAV4 0.430 deg offset-removed (max 2.04), KITTI pooled 0.348 (0.360 before the converter left out the
    packets the recording filled in; with the body's pitch under the load transfer of a + g sin: before it
    0.460 and 0.373); default no worse than plain-kf on any drive and the
    truth inside ±2 sigma >= 90 % of the time on every drive. (The issue's KITTI target of 0.33 and the
    RAV4's max <= 2 are not met: see README "Real drives".)"""
    manifest = load_manifest(DEV)
    profiles = ("default", "plain-kf")
    runs = {(r.drive, r.profile): r for r in rb.run_all([(d, p) for d in manifest.drives for p in profiles])}
    for d in manifest.drives:
        if not d.pooled:
            continue
        ours, plain = rb.stats([runs[(d.name, "default")]]), rb.stats([runs[(d.name, "plain-kf")]])
        assert ours["rmse_c"] <= plain["rmse_c"], d.name
        assert ours["sigma2"] >= 0.9, d.name
    rav4 = rb.stats([runs[("rav4-seg40", "default")]])
    assert rav4["rmse_c"] <= 0.44 and rav4["max_c"] <= 2.1
    kitti = [d.name for d in manifest.drives if d.group == "kitti" and d.pooled]
    assert rb.stats([runs[(n, "default")] for n in kitti])["rmse_c"] <= 0.36
