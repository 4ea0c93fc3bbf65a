"""metrics: each definition on a synthetic case whose answer is known in closed form."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from slope_daemon.errors import LogError
from slope_daemon.tools.evaluate import evaluate, find_steps, load_estimates, load_truth, run_evaluate

DT = 0.01
T0 = 1_765_000_000.0


def _truth(slope: np.ndarray, speed: np.ndarray | None = None) -> dict[str, np.ndarray]:
    t = T0 + np.arange(len(slope)) * DT
    return {"t": t, "slope_deg": slope, "speed_mps": np.full(len(t), 10.0) if speed is None else speed}


def _est(truth: dict[str, np.ndarray], slope: np.ndarray, sigma: float = 0.5,
         status: np.ndarray | None = None) -> dict[str, np.ndarray]:
    n = len(slope)
    return {"t": truth["t"].copy(), "slope_deg": slope, "sigma_deg": np.full(n, sigma),
            "status": np.array(["valid"] * n) if status is None else status}


def _hills(n: int) -> np.ndarray:
    t = np.arange(n) * DT
    return 3.0 * np.sin(2 * np.pi * t / 17.0) + 1.5 * np.sin(2 * np.pi * t / 6.3 + 1.0)


@pytest.mark.parametrize("delay_s", [0.5, 0.237, 0.0])
def test_pure_delay_is_measured(delay_s: float) -> None:
    n = 6000
    truth = _truth(_hills(n))
    t = np.arange(n) * DT
    shifted = np.interp(t - delay_s, t, truth["slope_deg"])
    m = evaluate(_est(truth, shifted), truth)
    assert m.delay_s == pytest.approx(delay_s, abs=0.004)


def test_estimates_at_their_own_times_are_interpolated() -> None:
    truth = _truth(_hills(3000))
    t_est = truth["t"] + 0.0037  # e.g. published on accelerometer frames, a few ms after the truth grid
    u = t_est - T0
    est = _est(truth, 3.0 * np.sin(2 * np.pi * u / 17.0) + 1.5 * np.sin(2 * np.pi * u / 6.3 + 1.0))
    est["t"] = t_est
    m = evaluate(est, truth)
    assert m.max_abs_deg < 1e-3 and m.delay_s == pytest.approx(0.0, abs=0.002)


def test_constant_bias() -> None:
    truth = _truth(_hills(3000))
    m = evaluate(_est(truth, truth["slope_deg"] + 0.3), truth)
    assert m.rmse_deg == pytest.approx(0.3)
    assert m.bias_deg == pytest.approx(0.3)
    assert m.p95_deg == pytest.approx(0.3) and m.max_abs_deg == pytest.approx(0.3)
    assert (m.err_min_deg, m.err_max_deg) == pytest.approx((0.3, 0.3))
    assert m.err_var_deg2 == pytest.approx(0.0, abs=1e-12)
    assert m.delay_s == pytest.approx(0.0, abs=0.005)
    assert m.sigma2_fraction == 1.0 and m.coverage == 1.0 and m.n == 3000


def _step_truth() -> dict[str, np.ndarray]:
    slope = np.zeros(2000)
    slope[500:] = 5.0
    return _truth(slope)


def test_first_order_step_t90() -> None:
    truth = _step_truth()
    tau = 0.15
    t = np.arange(2000) * DT
    resp = np.where(t >= 5.0, 5.0 * (1 - np.exp(-(t - 5.0) / tau)), 0.0)
    m = evaluate(_est(truth, resp), truth)
    assert len(m.steps) == 1 and m.steps[0].size_deg == pytest.approx(5.0)
    assert m.t90_s == pytest.approx(tau * math.log(10), abs=DT)
    assert m.overshoot_pct == pytest.approx(0.0, abs=1e-9)


def test_second_order_overshoot_and_never_reaching() -> None:
    truth = _step_truth()
    t = np.arange(2000) * DT - 5.0
    zeta, wn = 0.4, 2 * np.pi * 1.0
    wd = wn * math.sqrt(1 - zeta**2)
    resp = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    m = evaluate(_est(truth, np.where(t >= 0, 5.0 * resp, 0.0)), truth)
    expect = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert m.overshoot_pct == pytest.approx(expect, rel=0.01)
    assert evaluate(_est(truth, np.where(t >= 0, 4.0, 0.0)), truth).t90_s == math.inf


def test_only_valid_or_degraded_rows_count_and_settling_is_the_first_of_them() -> None:
    """Settled from the first valid or degraded row (a converged estimate: a profile whose sigma stays above
    ``[output] valid_sigma_deg`` is DEGRADED "uncertain" from then on, never VALID)."""
    truth = _truth(_hills(1000))
    y = truth["slope_deg"].copy()
    y[:200] += 50.0  # junk while init
    y[600:650] -= 50.0  # junk while the input timed out
    status = np.array(["init"] * 200 + ["degraded"] * 100 + ["valid"] * 300 + ["input_timeout"] * 50
                      + ["valid"] * 350)
    m = evaluate(_est(truth, y, status=status), truth)
    assert m.settle_time_s == pytest.approx(2.0)
    assert m.max_abs_deg == pytest.approx(0.0, abs=1e-9)
    assert m.n == 750 and m.coverage == pytest.approx(750 / 800)
    never_valid = np.where(status == "valid", "degraded", status)
    assert evaluate(_est(truth, y, status=never_valid), truth).n == 750


def test_integer_status_is_accepted() -> None:
    truth = _truth(_hills(500))
    m = evaluate(_est(truth, truth["slope_deg"], status=np.array([0] * 100 + [1] * 400)), truth)
    assert m.n == 400


def test_standstill_error_from_two_seconds_after_stopping() -> None:
    n = 3000
    speed = np.where((np.arange(n) >= 1000) & (np.arange(n) < 2000), 0.0, 5.0)
    truth = _truth(np.full(n, 4.0), speed)
    y = np.full(n, 4.0)
    y[1000:1200] += 1.0  # the first 2 s after stopping do not count
    y[1200:2000] -= 0.04
    m = evaluate(_est(truth, y), truth)
    assert m.standstill_err_deg == pytest.approx(-0.04, abs=1e-3)
    moving = _truth(np.ones(500))
    assert math.isnan(evaluate(_est(moving, np.ones(500)), moving).standstill_err_deg)


def test_sigma_coverage_of_an_honest_gaussian() -> None:
    rng = np.random.default_rng(1)
    truth = _truth(_hills(20000))
    m = evaluate(_est(truth, truth["slope_deg"] + rng.normal(0.0, 0.5, 20000), sigma=0.5), truth)
    assert m.sigma2_fraction == pytest.approx(0.954, abs=0.01)
    assert m.err_var_deg2 == pytest.approx(0.25, rel=0.05)


def test_find_steps_on_a_ramp_like_transition() -> None:
    slope = np.concatenate((np.zeros(500), np.linspace(0, -6, 30), np.full(500, -6.0), np.linspace(-6, 1, 80),
                            np.ones(400)))
    truth = _truth(slope)
    steps = find_steps(truth["t"], slope)
    assert [(round(a, 6), round(b, 6)) for _, _, a, b in steps] == [(0.0, -6.0), (-6.0, 1.0)]


def test_csv_round_trip_and_errors(tmp_path: Path) -> None:
    est, truth = tmp_path / "est.csv", tmp_path / "truth.csv"
    est.write_text("t,slope_deg,grade_pct,sigma_deg,status,speed_mps,accel_mps2\n"
                   + "".join(f"{T0 + i * DT:.6f},1.0,1.7,0.2,{'init' if i < 10 else 'valid'},5,0\n"
                             for i in range(300)))
    rows = "".join(f"{T0 + i * DT:.6f},0.9,5\n" for i in range(300))
    truth.write_text("\ufefft,slope_deg,speed_mps\n" + rows)
    assert load_estimates(est)["status"][0] == "init"
    assert load_truth(truth)["slope_deg"][0] == pytest.approx(0.9)
    table = run_evaluate(est, truth)
    assert "RMSE" in table and "0.100 deg" in table
    with pytest.raises(LogError, match="missing column"):
        load_estimates(truth)
    with pytest.raises(LogError, match="no such CSV file"):
        load_truth(tmp_path / "nope.csv")
    assert table.startswith(f"reference {truth}: 300 rows,")


def test_without_sigma_coverage_is_nan() -> None:
    truth = _truth(_hills(500))
    est = _est(truth, truth["slope_deg"])
    del est["sigma_deg"]
    m = evaluate(est, truth)
    assert math.isnan(m.sigma2_fraction) and m.rmse_deg == 0.0


def test_row_order_does_not_matter() -> None:
    truth = _truth(_hills(800))
    est = _est(truth, truth["slope_deg"] + 0.2)
    perm = np.random.default_rng(0).permutation(800)
    shuffled = {k: v[perm] for k, v in est.items()}
    assert evaluate(shuffled, truth) == evaluate(est, truth)


@pytest.mark.parametrize("shift_s", [-30.0, -10.0001, 10.0001, 1e6])
def test_spans_that_do_not_overlap_are_refused(shift_s: float) -> None:
    truth = _truth(_hills(1000))  # 10 s
    est = _est(truth, truth["slope_deg"])
    est["t"] = est["t"] + shift_s
    with pytest.raises(LogError, match=r"^the estimate \(t .* s\) and the truth \(t .* s\) do not overlap"):
        evaluate(est, truth)
    est["t"] = truth["t"] + math.copysign(9.9, shift_s)  # a tenth of a second in common
    assert evaluate(est, truth).n == 10  # evaluated on the ten truth samples in common


def test_without_estimates_nothing_is_covered() -> None:
    truth = _truth(_hills(500))
    m = evaluate({"t": np.array([]), "slope_deg": np.array([]), "status": np.array([], dtype=str)}, truth)
    assert (m.n, m.coverage) == (0, 0.0) and math.isnan(m.rmse_deg) and "n/a" in m.format()


def test_load_truth_logs_what_it_repaired(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "truth.csv"
    path.write_text("t,slope_deg\n2,1\n1,nan\n2,3\n")
    table = load_truth(path)
    assert table["t"].tolist() == [1.0, 2.0] and table["slope_deg"][1] == 1.0
    assert (f"reference {path}: 3 rows, t 1.000 .. 2.000 s; 1 out of time order (sorted); "
            "1 with a repeated time (dropped, the first kept); 1 with an unknown slope") in caplog.text
