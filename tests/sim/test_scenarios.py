"""sim.scenarios: each named scenario is the drive its name promises (checked on the truth)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from slope_daemon.errors import ConfigError
from slope_daemon.sim import SCENARIOS, available, simulate
from slope_daemon.sim.scenarios import GARAGE_DEG
from slope_daemon.sim.vehicle import CYCLES_ENV, cycle_dir

CONTRACT = {"uphill", "downhill", "garage-ramp", "highway-hills", "grade-step", "urban-bumps",
            "standstill-slope", "flat-calibration", "demo", "tsdc-trip"}


def _stops(speed: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate(([0], (speed == 0).astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def test_contract_names() -> None:
    assert set(SCENARIOS) >= CONTRACT


def test_garage_ramp_stop_and_start_on_12_percent() -> None:
    tr = simulate("garage-ramp", 1).truth
    assert float(np.max(tr["grade_pct"])) == pytest.approx(12.0, abs=0.01)
    on_ramp = [(a, b) for a, b in _stops(tr["speed_mps"]) if abs(abs(tr["slope_deg"][a]) - GARAGE_DEG) < 0.01]
    assert len(on_ramp) == 2 and all(b - a >= 500 for a, b in on_ramp)  # one up, one down, >= 5 s each
    assert {math.copysign(1, tr["slope_deg"][a]) for a, _ in on_ramp} == {1.0, -1.0}


def test_grade_step_is_sharp_at_constant_40_kmh() -> None:
    r = simulate("grade-step", 1)
    v = r.truth["speed_mps"] * 3.6
    assert float(np.min(v)) > 38.5 and float(np.max(v)) < 41.5
    s = r.steps[0]
    assert s.to_deg - s.from_deg == pytest.approx(5.0) and s.t_end_s - s.t_start_s < 0.35


def test_highway_urban_standstill_flat_demo() -> None:
    hw = simulate("highway-hills", 1).truth
    assert hw["t"][-1] - hw["t"][0] >= 180 and 90 < float(np.median(hw["speed_mps"])) * 3.6 < 110
    assert 1.5 < float(np.max(np.abs(hw["slope_deg"]))) < 3.5

    ub = simulate("urban-bumps", 1)
    assert len(ub.bump_times_s) == 8 and len(_stops(ub.truth["speed_mps"])) >= 4  # 4 bumps x 2 axles
    assert float(np.max(np.abs(ub.truth["pitch_deg"]))) > 1.0

    st = simulate("standstill-slope", 1).truth
    assert float(np.ptp(st["slope_deg"])) < 1e-9 and 4.0 <= float(st["slope_deg"][0]) <= 7.0
    assert sum(b - a for a, b in _stops(st["speed_mps"])) >= 3500

    fc = simulate("flat-calibration", 1).truth
    assert np.all(fc["slope_deg"] == 0.0)
    a = fc["accel_mps2"]
    assert float(np.max(a)) > 2.5 and float(np.min(a)) < -4.5 and len(_stops(fc["speed_mps"])) >= 4

    demo = simulate("demo", 1)
    assert 20.0 <= demo.duration_s <= 30.0
    assert float(np.max(demo.truth["slope_deg"])) > 8 and float(np.min(demo.truth["slope_deg"])) < -6
    assert any(demo.truth["slope_deg"][a] > 8 for a, _ in _stops(demo.truth["speed_mps"]))


def test_tsdc_trip_has_the_measured_grade() -> None:
    if not available("tsdc-trip"):
        pytest.skip(f"drive cycles not installed in {cycle_dir()}")
    tr = simulate("tsdc-trip", 1).truth
    assert float(np.min(tr["grade_pct"])) == pytest.approx(-4.1, abs=0.3)
    assert float(np.max(tr["grade_pct"])) == pytest.approx(5.0, abs=0.3)
    assert len(_stops(tr["speed_mps"])) == 3  # start, a stop of 24 s, end


def test_missing_cycles_are_a_config_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(CYCLES_ENV, str(tmp_path))
    assert not available("tsdc-trip") and available("uphill")
    with pytest.raises(ConfigError, match="TSDC"):
        simulate("tsdc-trip", 1)
    with pytest.raises(ConfigError, match="unknown scenario"):
        available("nope")
