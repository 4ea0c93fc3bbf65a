"""sim.vehicle: smooth consistent kinematics, stops that stay stops, drive cycles with and without a BOM."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slope_daemon.errors import ConfigError
from slope_daemon.sim import vehicle as vh
from slope_daemon.sim.scenarios import SCENARIOS, available


def test_knots_kinematics_are_consistent_and_stops_exact() -> None:
    v = vh.knots([(0, 0), (2, 0), (8, 36), (12, 36), (16, 0), (20, 0)])
    d = vh.from_speed(v)
    assert d.t_s[-1] == pytest.approx(20.0)
    assert np.all(d.speed_mps[: int(1.5 / vh.DT_S)] == 0.0)
    assert np.all(d.speed_mps[-int(3.5 / vh.DT_S):] == 0.0)
    assert float(np.max(d.speed_mps)) == pytest.approx(10.0, abs=1e-9)
    assert float(np.max(d.accel_mps2)) == pytest.approx(10.0 / 6.0, rel=0.02)
    v_back = np.concatenate(([0.0], np.cumsum(d.accel_mps2[:-1] * vh.DT_S)))
    assert v_back == pytest.approx(d.speed_mps, abs=0.02)
    assert d.dist_m[-1] == pytest.approx(10.0 * (3 + 4 + 2), rel=1e-3)
    assert d.time_at_distance(d.dist_m[-1] + 1.0) == d.t_s[-1]


def test_fluctuation_keeps_stops() -> None:
    v = vh.knots([(0, 0), (3, 0), (10, 50), (30, 50), (36, 0), (40, 0)])
    w = vh.fluctuate(v, np.random.default_rng(2), 0.1)
    assert np.all(w[v == 0.0] == 0.0) and np.all(w >= 0.0)
    assert 0.02 < float(np.std((w - v)[v > 10])) < 0.2


def test_cycles_with_bom_and_crlf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    bom = b"\xef\xbb\xbf"
    body = b"cycSecs,cycMps,cycGrade,cycRoadType\r\n0,0,0,0\r\n1,2,0.01,0\r\n"
    (tmp_path / "a.csv").write_bytes(bom + body)
    (tmp_path / "b.csv").write_text("time_s,mps,grade\n0.0,1.0,-0.02\n1.0,1.5,-0.02\n2.0,1.0,0.0\n")
    (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
    monkeypatch.setenv(vh.CYCLES_ENV, str(tmp_path))
    t, v, g = vh.load_cycle("a.csv")
    assert list(t) == [0, 1] and list(v) == [0, 2] and list(g) == [0, 0.01]
    t, v, g = vh.load_cycle("b.csv")
    assert list(g) == [-0.02, -0.02, 0.0]
    trace = vh.cycle_speed(t, v)
    assert len(trace) == round((2.0 + 2 * vh.CYCLE_LEAD_S) / vh.DT_S) + 1 and trace[0] == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="not a drive cycle"):
        vh.load_cycle("bad.csv")
    with pytest.raises(ConfigError, match="not readable"):
        vh.load_cycle("missing.csv")


def test_synthetic_urban_cycle_has_stops() -> None:
    pts = vh.synthetic_urban(np.random.default_rng(0), 200.0)
    speeds = [p[1] for p in pts]
    assert pts[-1][0] >= 200.0 and speeds.count(0.0) >= 6 and 30.0 <= max(speeds) <= 50.0


def test_the_suites_cycles_are_package_data_with_their_notice(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(vh.CYCLES_ENV, raising=False)
    assert vh.cycle_dir() == vh.PACKAGED_CYCLES
    needed = {sc.cycle_file for sc in SCENARIOS.values() if sc.cycle_file is not None}
    assert needed == {"wltc_3b.csv", "us06.csv", "TSDC_tripno_42648_cycle.csv"}
    shipped = {p.name for p in vh.PACKAGED_CYCLES.glob("*.csv")}
    assert shipped == needed  # nothing unused is shipped
    for name in sorted(needed):
        assert available(next(s.name for s in SCENARIOS.values() if s.cycle_file == name))
        t, v, _ = vh.load_cycle(name)
        assert len(t) >= 300 and float(np.max(v)) > 15.0
    notice = (vh.PACKAGED_CYCLES / "NOTICE").read_text(encoding="utf-8")
    for word in ("NREL/fastsim", "bd9111bb", "Apache License, Version 2.0", "LICENSE-Apache-2.0.txt",
                 *sorted(needed)):
        assert word in notice
    licence = (vh.PACKAGED_CYCLES / "LICENSE-Apache-2.0.txt").read_text(encoding="utf-8")
    assert "TERMS AND CONDITIONS FOR USE, REPRODUCTION, AND DISTRIBUTION" in licence
    assert "END OF TERMS AND CONDITIONS" in licence


def test_packaged_cycles_are_the_shared_data_files(data_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shared = data_dir / "cycles"
    for p in sorted(vh.PACKAGED_CYCLES.glob("*.csv")):
        assert p.read_bytes() == (shared / p.name).read_bytes(), p.name
    monkeypatch.setenv(vh.CYCLES_ENV, str(shared))  # the variable still wins over the package data
    assert vh.cycle_dir() == shared and vh.load_cycle("udds.csv")[0].size > 0
