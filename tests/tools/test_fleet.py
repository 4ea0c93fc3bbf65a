"""tools.fleet (``benchmark --fleet N``): the median and the worst decile over a randomised fleet, each
vehicle calibrated on its own flat drive and configured with its own input periods."""

from __future__ import annotations

import math

import pytest

from slope_daemon.errors import UsageError
from slope_daemon.sim.fleet import draw_vehicle
from slope_daemon.tools.evaluate import Metrics
from slope_daemon.tools.fleet import markdown, run_fleet, run_vehicle, summarise, vehicle_config


def _metrics(rmse: float, max_abs: float, cov: float) -> Metrics:
    nan = math.nan
    return Metrics(n=100, coverage=1.0, settle_time_s=1.0, delay_s=nan, err_min_deg=-max_abs,
                   err_max_deg=max_abs, err_var_deg2=rmse**2, bias_deg=0.0, rmse_deg=rmse, p95_deg=rmse,
                   max_abs_deg=max_abs, t90_s=nan, overshoot_pct=nan, standstill_err_deg=nan,
                   sigma2_fraction=cov)


def test_summary_is_the_median_and_the_worst_decile() -> None:
    key = ("garage-ramp", "default +cal")
    fleet = [{key: _metrics(0.1 * i, 1.0 * i, 1.0 - 0.05 * i)} for i in range(1, 11)]  # vehicles 1..10
    row = summarise(fleet)[key]
    assert row["rmse_med"] == pytest.approx(0.55) and row["rmse_worst"] == pytest.approx(0.91)
    assert row["max_med"] == pytest.approx(5.5) and row["max_worst"] == pytest.approx(9.1)
    assert row["cov_med"] == pytest.approx(0.725) and row["cov_worst"] == pytest.approx(0.545)  # 10th pct
    assert row["worst_vehicle"] == 10.0
    vehicles = [draw_vehicle(1, i) for i in range(1, 11)]
    text = markdown(summarise(fleet), [(m, "not flat" if i == 3 else "") for i, m in enumerate(fleet, 1)],
                    vehicles)
    assert ("| garage-ramp | default +cal | 0.550 | 0.910 | 1.65x | 5.50 | 9.10 | 1.65x | 72 % | 55 % | #10 |"
            in text)
    assert "| #3 (uncalibrated) | 0.30 / 3.00 |" in text
    assert "calibrate refused its flat drive: not flat" in text and vehicles[0].describe() in text


def test_a_vehicle_is_configured_with_its_own_input_periods() -> None:
    v = draw_vehicle(1, 1)
    cfg = vehicle_config(v, "default")
    assert cfg.speed.period_ms == round(1000 * v.sensors.speed_period_s)
    assert cfg.accel.period_ms == round(1000 * v.sensors.accel_period_s)
    assert cfg.filter.profile == "default"


def test_counts_are_checked_before_anything_runs() -> None:
    with pytest.raises(UsageError, match="--fleet"):
        run_fleet(0)
    with pytest.raises(UsageError, match="--jobs"):
        run_fleet(1, jobs=0)


def test_one_vehicle_calibrated_and_driven() -> None:
    metrics, refused = run_vehicle((1, 2, ("grade-step",), ("default", "paper-fixed"), True))
    assert refused == ""  # vehicle 2's flat drive calibrates
    assert set(metrics) == {("grade-step", "default +cal"), ("grade-step", "paper-fixed")}
    assert metrics[("grade-step", "default +cal")].rmse_deg < 1.0


def test_the_fleet_vehicle_that_diverged_stays_near_the_truth() -> None:
    """Vehicle 7 of fleet 1 (a 0.5 km/h speed signal at 26 Hz; its other values in the fleet's normal
    range), calibrated on its own flat drive, on garage-ramp: each time it stopped on a ramp the estimate
    climbed away, up to +34 deg on the -6.8 deg descent, DEGRADED and wrong by more than 5 deg for about
    12 s each time (RMSE 12 deg, max 41 deg). Each 0.5 km/h step of the speed was a 12 sigma jump to the
    filter (its speed noise was the fine signal's), so braking read as grade changes that wound up the
    slope rate; the slope rate carried the slope on through the stop; and the accelerometer, de-weighted
    after its first outlier, never got the gate re-opened."""
    metrics, refused = run_vehicle((1, 7, ("garage-ramp",), ("default",), True))
    m = metrics[("garage-ramp", "default +cal")]
    assert refused == "" and draw_vehicle(1, 7).sensors.speed_quantum_mps == pytest.approx(0.5 / 3.6)
    assert m.max_abs_deg < 4.0 and m.rmse_deg < 1.0
    assert m.sigma2_fraction > 0.6
