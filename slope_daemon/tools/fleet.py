"""``slope-daemon benchmark --fleet N``: the scenarios driven by a randomised fleet (:mod:`.sim.fleet`).

Each vehicle is configured as its owner would (the input periods its DBC would give), calibrated on its own
``flat-calibration`` drive exactly as ``slope-daemon calibrate`` does (the fitted calibration; the fit's
speed lag is reported there, not written), and then driven over the scenarios through the daemon's own
pipeline (:func:`.benchmark.drive_table`). The table gives, per scenario and profile, the median and the
worst decile over the fleet (the 90th percentile of RMSE and max error, the 10th of the +-2 sigma
coverage) and the worst vehicle; then each vehicle's RMSE / max per scenario, and what each vehicle is.
Deterministic for a given fleet seed; the work is spread over ``jobs`` processes, one vehicle at a time.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence

import numpy as np

from slope_daemon.calibration.fit import fit
from slope_daemon.calibration.inputs import decode_frames
from slope_daemon.config import CalibrationConfig, Config, load_config
from slope_daemon.errors import UsageError
from slope_daemon.sim import SimResult, messages, simulate
from slope_daemon.sim.fleet import Vehicle, draw_vehicle
from slope_daemon.tools.benchmark import _fmt, drive_table
from slope_daemon.tools.evaluate import Metrics, evaluate
from slope_daemon.tools.runner import progress_map

FLEET_SCENARIOS = ("garage-ramp", "highway-hills", "urban-bumps", "uphill", "grade-step")
FLEET_PROFILES = ("default",)
WORST_PCT = 90.0  # the worst decile: the 90th percentile of an error over the fleet (10th of a coverage)
Row = dict[str, float]


def vehicle_config(v: Vehicle, profile: str, calibration: CalibrationConfig | None = None) -> Config:
    """The config a user of vehicle ``v`` would have: the input periods as its DBC would give them (whole
    ms, like ``GenMsgCycleTime``), the profile, and ``calibration`` if given."""
    cfg = load_config(overrides={
        "filter": {"profile": profile},
        "speed": {"period_ms": float(max(1, round(1000 * v.sensors.speed_period_s)))},
        "accel": {"period_ms": float(max(1, round(1000 * v.sensors.accel_period_s)))}})
    return cfg if calibration is None else dataclasses.replace(cfg, calibration=calibration)


def drive(v: Vehicle, scenario: str) -> SimResult:
    """Vehicle ``v`` on ``scenario``."""
    return simulate(scenario, v.sim_seed, car=v.car, sensor_params=v.sensors, bump_style=v.bump_style)


@functools.cache
def calibrate_vehicle(fleet_seed: int, index: int) -> CalibrationConfig | str:
    """The calibration ``slope-daemon calibrate`` fits on the vehicle's own ``flat-calibration`` drive, or
    why it refuses that drive (the text of its refusal)."""
    v = draw_vehicle(fleet_seed, index)
    samples = decode_frames(vehicle_config(v, "default"), messages(drive(v, "flat-calibration").frames))
    result = fit(samples)
    return "; ".join(result.problems) if result.problems else result.calibration()


Job = tuple[int, int, tuple[str, ...], tuple[str, ...], bool]
Result = tuple[dict[tuple[str, str], Metrics], str]  # the metrics per (scenario, label); a refusal or ""


def run_vehicle(job: Job) -> Result:
    """Every (scenario, profile label) of one vehicle: ``(fleet_seed, index, scenarios, profiles,
    calibrated)``; ``default`` gets the vehicle's calibration when ``calibrated`` (labelled ``+cal``; a
    vehicle whose flat drive ``calibrate`` refuses is driven uncalibrated, as its owner would have to, and
    the refusal is returned)."""
    fleet_seed, index, scenarios, profiles, calibrated = job
    v = draw_vehicle(fleet_seed, index)
    fitted = calibrate_vehicle(fleet_seed, index) if calibrated else None
    cal = fitted if isinstance(fitted, CalibrationConfig) else None
    out = {}
    for scenario in scenarios:
        sim = drive(v, scenario)
        for profile in profiles:
            use = cal if profile == "default" else None
            label = profile + (" +cal" if calibrated and profile == "default" else "")
            out[(scenario, label)] = evaluate(drive_table(sim, vehicle_config(v, profile, use)), sim.truth)
    return out, fitted if isinstance(fitted, str) else ""


def _pct(values: Sequence[float], q: float) -> float:
    have = [x for x in values if not math.isnan(x)]
    return float(np.percentile(have, q)) if have else math.nan


def summarise(per_vehicle: Sequence[Mapping[tuple[str, str], Metrics]]) -> dict[tuple[str, str], Row]:
    """Median, worst decile and the worst vehicle (1-based) of RMSE, max error and coverage per key."""
    out: dict[tuple[str, str], Row] = {}
    for key in per_vehicle[0]:
        ms = [pv[key] for pv in per_vehicle]
        rmse = [m.rmse_deg for m in ms]
        mx = [m.max_abs_deg for m in ms]
        cov = [m.sigma2_fraction for m in ms]
        worst = max(range(len(ms)), key=lambda i: -math.inf if math.isnan(mx[i]) else mx[i])
        out[key] = {"rmse_med": _pct(rmse, 50), "rmse_worst": _pct(rmse, WORST_PCT),
                    "max_med": _pct(mx, 50), "max_worst": _pct(mx, WORST_PCT),
                    "cov_med": _pct(cov, 50), "cov_worst": _pct(cov, 100 - WORST_PCT),
                    "worst_vehicle": float(worst + 1)}
    return out


def _ratio(worst: float, median: float) -> str:
    return _fmt(worst / median) + "x" if median > 0 and not math.isnan(worst) else "-"


def markdown(summary: dict[tuple[str, str], Row], results: Sequence[Result],
             vehicles: Sequence[Vehicle]) -> str:
    n = len(vehicles)
    lines = [f"Fleet of {n} vehicle(s) (fleet seed {vehicles[0].fleet_seed}), each calibrated on its own "
             "flat-calibration drive (+cal); median and worst decile over the fleet (90th percentile of the "
             "errors, 10th of the ±2σ coverage), errors after settling.", "",
             "| scenario | profile | RMSE deg median | worst decile | ratio | max deg median | worst decile "
             "| ratio | within ±2σ median | worst decile | worst vehicle (max) |",
             "|---" * 11 + "|"]
    for (scenario, label), r in summary.items():
        lines.append(
            f"| {scenario} | {label} | {_fmt(r['rmse_med'], 3)} | {_fmt(r['rmse_worst'], 3)} | "
            f"{_ratio(r['rmse_worst'], r['rmse_med'])} | {_fmt(r['max_med'])} | {_fmt(r['max_worst'])} | "
            f"{_ratio(r['max_worst'], r['max_med'])} | {_fmt(100 * r['cov_med'], 0)} % | "
            f"{_fmt(100 * r['cov_worst'], 0)} % | #{int(r['worst_vehicle'])} |")
    keys = list(summary)
    lines += ["", "Per vehicle, RMSE / max deg:", "",
              "| vehicle | " + " | ".join(f"{s} {p}" for s, p in keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for v, (pv, refused) in zip(vehicles, results, strict=True):
        cells = [f"{_fmt(pv[k].rmse_deg)} / {_fmt(pv[k].max_abs_deg)}" for k in keys]
        lines.append(f"| #{v.index}{' (uncalibrated)' if refused else ''} | " + " | ".join(cells) + " |")
    lines += ["", "Vehicles:", ""]
    for v, (_, refused) in zip(vehicles, results, strict=True):
        why = f"; calibrate refused its flat drive: {refused}" if refused else ""
        lines.append(f"- {v.describe()}{why}")
    return "\n".join(lines)


def run_fleet(n: int, scenarios: Sequence[str] = FLEET_SCENARIOS, profiles: Sequence[str] = FLEET_PROFILES,
              jobs: int = 2, calibrated: bool = True, fleet_seed: int = 1) -> str:
    """``slope-daemon benchmark --fleet N``: the markdown tables (UsageError for no vehicle or worker)."""
    if n < 1:
        raise UsageError(f"--fleet: expected at least 1 vehicle, got {n}")
    if jobs < 1:
        raise UsageError(f"--jobs: expected at least 1 worker process, got {jobs}")
    work: list[Job] = [(fleet_seed, i, tuple(scenarios), tuple(profiles), calibrated)
                       for i in range(1, n + 1)]
    results = progress_map("benchmark --fleet", run_vehicle, work, jobs)  # progress on stderr
    vehicles = [draw_vehicle(fleet_seed, i) for i in range(1, n + 1)]
    return markdown(summarise([r[0] for r in results]), results, vehicles)
