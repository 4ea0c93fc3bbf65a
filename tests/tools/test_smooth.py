"""smooth: the offline RTS smoother beats the causal default on simulated drives, with no delay."""

from __future__ import annotations

import dataclasses
import io
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from slope_daemon.calibration.fit import fit
from slope_daemon.calibration.inputs import Samples, decode_frames
from slope_daemon.config import CalibrationConfig, load_config
from slope_daemon.estimation.model import DIM_X, DefaultModel, S
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.records import CSV_COLUMNS
from slope_daemon.sim import messages, simulate, write_candump
from slope_daemon.tools.benchmark import columns
from slope_daemon.tools.evaluate import evaluate, load_estimates
from slope_daemon.tools.replay import estimates
from slope_daemon.tools.smooth import run_smooth, smooth_samples, smoothed_estimates
from slope_daemon.units import G_MPS2


@pytest.mark.parametrize(("scenario", "seed"), [("uphill", 1), ("garage-ramp", 2), ("urban-bumps", 3)])
def test_smoother_beats_the_causal_default_without_delay(scenario: str, seed: int) -> None:
    flat = simulate("flat-calibration", seed)
    cal = fit(decode_frames(load_config(), messages(flat.frames))).calibration()
    cfg = dataclasses.replace(load_config(), calibration=cal)
    sim = simulate(scenario, seed)
    frames = list(messages(sim.frames))
    smooth = evaluate(columns(smoothed_estimates(cfg, frames)), sim.truth)
    causal = evaluate(columns(list(estimates(build_pipeline(cfg), iter(frames)))), sim.truth)
    assert smooth.rmse_deg < causal.rmse_deg
    assert smooth.rmse_deg < 0.2
    # urban-bumps seed 3: 1.20 against 1.13 deg since the slope noise was chosen on the real drives (the
    # smoother follows the body over a long bump a little more); garage-ramp 0.24 against 0.96
    assert smooth.max_abs_deg < causal.max_abs_deg + 0.1
    assert smooth.delay_s <= 0.05
    assert smooth.sigma2_fraction > 0.85


def test_standstill_on_a_slope_gives_the_slope() -> None:
    slope = math.radians(4.0)
    t_v = np.arange(0.0, 20.0, 0.02)
    t_a = np.arange(0.005, 20.0, 0.01)
    v = np.zeros(len(t_v))
    rng = np.random.default_rng(5)
    a = G_MPS2 * math.sin(slope) + 0.03 * rng.standard_normal(len(t_a)) + 0.2
    sm = smooth_samples(Samples(t_v, v, t_a, a, 0, Counter()),  # a body that does not pitch
                        CalibrationConfig(accel_offset_mps2=0.2, pitch_gain_rad_per_mps2=0.0))
    still = sm.t_s > 1.0
    assert np.degrees(np.arcsin(sm.x[still, 2])) == pytest.approx(4.0, abs=0.05)
    assert np.all(np.isfinite(sm.var_s))


def test_the_smoother_runs_the_default_model_with_its_three_named_differences() -> None:
    """The smoother's state is the default model's (4 states); it differs from the causal model only in
    the three smoother values the model names, and a model passed in is the model used."""
    base = DefaultModel()
    ours = base.for_smoother()
    differ = {f.name for f in dataclasses.fields(base) if getattr(base, f.name) != getattr(ours, f.name)}
    assert differ == {"q_slope_per_s", "sigma_floor_rad", "r_zupt_c"}
    assert (ours.q_slope_per_s, ours.sigma_floor_rad, ours.r_zupt_c) == (
        base.q_slope_per_s_smoother, base.sigma_floor_smoother_rad, base.r_zupt_c_smoother)
    rng = np.random.default_rng(2)
    t_v = np.arange(0.0, 10.0, 0.02)
    t_a = np.arange(0.005, 10.0, 0.01)
    v = 5.0 + 0.5 * t_v  # accelerating up a 2 deg slope
    a = 0.5 + G_MPS2 * math.sin(math.radians(2.0)) + 0.03 * rng.standard_normal(len(t_a))
    samples = Samples(t_v, v, t_a, a, 0, Counter())
    level = CalibrationConfig(pitch_gain_rad_per_mps2=0.0)  # the data have no body pitch
    sm = smooth_samples(samples, level)
    assert sm.x.shape == (len(t_v) + len(t_a), DIM_X)
    stiff = smooth_samples(samples, level, model=dataclasses.replace(ours, q_jerk=1e-6))
    assert not np.array_equal(stiff.x, sm.x)
    assert np.degrees(np.arcsin(sm.x[sm.t_s > 2.0, S])) == pytest.approx(2.0, abs=0.1)


def test_run_smooth_writes_replay_rows(tmp_path: Path) -> None:
    sim = simulate("grade-step", 1)
    log = tmp_path / "step.log"
    write_candump(sim.frames, log, "can0")
    out = io.StringIO()
    summary = run_smooth(load_config(), log, out, "can0")
    assert "smoothed estimates" in summary
    text = out.getvalue()
    assert text.splitlines()[0] == ",".join(CSV_COLUMNS)
    path = tmp_path / "est.csv"
    path.write_text(text, encoding="utf-8")
    est = load_estimates(path)
    replayed = list(estimates(build_pipeline(load_config()), messages(sim.frames)))
    assert len(est["t"]) == len(replayed)
    m = evaluate(est, sim.truth)
    assert m.delay_s <= 0.05
    assert m.rmse_deg < 1.0  # uncalibrated: the car's 0.1 m/s^2 offset is a 0.56 deg bias


def test_a_car_braking_below_the_wheel_speed_threshold_is_not_standing_yet() -> None:
    """Braking at 0.7 m/s^2 to a stop on a level road: the speed reads 0 for the last 0.8 s of the stop
    while the car still decelerates, smoothly (a quiet accelerometer). It stands only once the estimated
    acceleration is small too (the causal filter's rule, :class:`.standstill.Standstill`); a quiet
    accelerometer alone had put a = 0 on the moving car, and the braking went into the slope (the
    simulator's tsdc-trip: 0.76 deg at the slope noise of then, 2.7 at the causal filter's)."""
    decel, v0, t_brake = 0.7, 5.0, 2.0
    t_stop = t_brake + v0 / decel
    rng = np.random.default_rng(8)
    t_v = np.arange(0.0, t_stop + 5.0, 0.02)
    t_a = np.arange(0.005, t_stop + 5.0, 0.01)
    v = np.clip(v0 - decel * np.clip(t_v - t_brake, 0.0, None), 0.0, None)
    v_read = np.where(v < DefaultModel().dropout_mps, 0.0, v)  # a wheel-speed sensor's threshold
    braking = (t_a > t_brake) & (t_a < t_stop)
    a = np.where(braking, -decel, 0.0) + 0.005 * rng.standard_normal(len(t_a))
    sm = smooth_samples(Samples(t_v, v_read, t_a, a, 0, Counter()),
                        CalibrationConfig(pitch_gain_rad_per_mps2=0.0))  # a body that does not pitch
    slope_deg = np.degrees(np.arcsin(sm.x[:, S]))
    assert np.max(np.abs(slope_deg[sm.t_s > 0.5])) < 0.1  # 0.010; 2.3 deg with a quiet accelerometer alone
    assert sm.used + sm.rejected == len(t_a)  # each accelerometer sample once, pseudo-measurements apart
