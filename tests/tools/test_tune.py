"""tune: the paper's R1 both ways, the grid replayed through the pipeline, the paper's trade-off."""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from slope_daemon.calibration.inputs import Samples, decode_frames
from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.config import load_config
from slope_daemon.sim import messages, simulate, write_candump, write_truth
from slope_daemon.tools.tune import raw_slope, replay_setting, run_tune, settings, variances


def test_grid_is_the_papers_and_the_adaptive_rules() -> None:
    grid = settings(load_config().filter)
    fixed = [(s.filter.fixed_r_scale, s.filter.fixed_q_scale) for s in grid
             if s.filter.profile == "paper-fixed"]
    assert fixed == [(1.0, 1.0), (1e2, 1.0), (1e4, 1.0), (1e6, 1.0), (1e4, 0.01), (1e4, 100.0)]
    adaptive = {(s.filter.window, s.filter.gain) for s in grid if s.filter.profile == "paper"}
    assert adaptive == {(n, p) for n in (25, 50, 100, 200) for p in (1e2, 1e3, 1e4, 1e5)}
    assert grid[-1].filter.profile == "default"


def test_variances_as_the_paper_and_noise_only() -> None:
    rng = np.random.default_rng(7)
    t_v = np.arange(0.0, 120.0, 0.02)
    t_a = np.arange(0.0, 120.0, 0.01)
    v = 10.0 + 5.0 * np.sin(2 * np.pi * t_v / 30.0) + 0.01 * rng.standard_normal(len(t_v))
    a = np.cos(2 * np.pi * t_a / 30.0) + 0.05 * rng.standard_normal(len(t_a))
    (pv, pa), (nv, na) = variances(Samples(t_v, v, t_a, a, 0, Counter()))
    assert pv == pytest.approx(np.var(v))
    assert pa == pytest.approx(np.var(a))
    assert nv == pytest.approx(0.01**2, rel=0.25)
    assert na == pytest.approx(0.05**2, rel=0.25)


def test_papers_tradeoff_on_a_simulated_uphill_run() -> None:
    """R1 is noisy, R3 the best fixed choice, R4 late (the paper's section 3.2)."""
    cfg = load_config()
    sim = simulate("uphill", 1)
    frames = list(messages(sim.frames))
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    samples = decode_frames(cfg, frames, vehicle)
    raw = raw_slope(samples)
    grid = {s.label: s for s in settings(cfg.filter)}
    truth: dict[str, NDArray[np.generic]] = dict(sim.truth)  # the parameter's type (a dict is invariant)
    out = {k: replay_setting(cfg, vehicle, frames, grid[k], truth, raw)
           for k in ("paper-fixed R=1*R1 Q=I", "paper-fixed R=10000*R1 Q=I", "paper-fixed R=1e+06*R1 Q=I")}
    r1, r3, r4 = out.values()
    assert r1.metrics and r3.metrics and r4.metrics
    assert r3.metrics.rmse_deg < r1.metrics.rmse_deg
    assert r3.metrics.err_var_deg2 < r1.metrics.err_var_deg2
    assert r4.metrics.delay_s > r3.metrics.delay_s > r1.metrics.delay_s
    assert r1.noise_deg > r3.noise_deg > r4.noise_deg  # measurable without a truth ...
    assert r1.lag_s < r3.lag_s < r4.lag_s  # ... and so is the lag
    same = replay_setting(cfg, vehicle, frames, grid["paper-fixed R=1e4*R1 Q=100*I"], None, raw)
    scaled = out["paper-fixed R=1*R1 Q=I"]
    assert same.metrics is None
    assert np.isfinite(same.noise_deg) and np.isfinite(scaled.noise_deg)


def test_run_tune_report(tmp_path: Path) -> None:
    sim = simulate("grade-step", 2)
    log, truth = tmp_path / "step.log", tmp_path / "truth.csv"
    write_candump(sim.frames, log, "can0")
    write_truth(sim.truth, truth)
    cfg = dataclasses.replace(load_config())
    text = run_tune(cfg, log, truth, "can0")
    assert "R1 as the paper computed it" in text and "noise-only variance" in text
    assert text.count("\n") > 25
    assert "suggested (lowest RMSE against the truth): " in text
    assert "best of the paper's (lowest RMSE against the truth): paper" in text
    blind = run_tune(cfg, log, None, None)
    assert "suggested (quietest with a lag of at most 1 s): " in blind
