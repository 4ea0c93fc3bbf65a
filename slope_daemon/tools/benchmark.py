"""The accuracy benchmark: the scenario suite over several seeds, per estimator profile.

Every run goes through the daemon's own pipeline (:func:`replay.estimates`) on frames from the simulator,
so the numbers are those of the published frames, and are deterministic for given seeds. With
``calibrated=True`` the ``default`` profile gets the calibration fitted on the same car's
``flat-calibration`` drive (one seed is one car in every scenario), as a user would do once per vehicle.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from slope_daemon.config import CalibrationConfig, Config, load_config
from slope_daemon.errors import UsageError
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.records import Estimate
from slope_daemon.sim import SimResult, messages, simulate
from slope_daemon.tools.evaluate import Metrics, evaluate
from slope_daemon.tools.replay import estimates
from slope_daemon.tools.runner import progress_map

SUITE = ("uphill", "downhill", "garage-ramp", "highway-hills", "grade-step", "urban-bumps",
         "standstill-slope", "tsdc-trip")
PROFILES = ("paper-fixed", "paper", "default")
FIELDS = ("rmse_deg", "p95_deg", "max_abs_deg", "t90_s", "overshoot_pct", "delay_s", "err_min_deg",
          "err_max_deg", "err_var_deg2", "standstill_err_deg", "sigma2_fraction")


@dataclass(frozen=True)
class Case:
    scenario: str
    seed: int
    profile: str
    calibrated: bool = False


Calibrator = Callable[[int], CalibrationConfig]


def columns(rows: Sequence[Estimate]) -> dict[str, np.ndarray]:
    """Published estimates as the columns :func:`metrics.evaluate` takes."""
    return {
        "t": np.array([e.t for e in rows]),
        "slope_deg": np.array([e.slope_deg for e in rows]),
        "sigma_deg": np.array([e.sigma_deg for e in rows]),
        "status": np.array([e.status.word for e in rows]),
    }


def drive_table(sim: SimResult, cfg: Config) -> dict[str, np.ndarray]:
    """One simulated drive through the daemon's pipeline with ``cfg``; the estimates as columns."""
    return columns(list(estimates(build_pipeline(cfg), messages(sim.frames))))


def case_config(case: Case, calibration: CalibrationConfig | None = None,
                filter_overrides: Mapping[str, object] | None = None) -> Config:
    cfg = load_config(overrides={"filter": {"profile": case.profile, **(filter_overrides or {})}})
    return cfg if calibration is None else dataclasses.replace(cfg, calibration=calibration)


def estimate_table(case: Case, calibration: CalibrationConfig | None = None) -> dict[str, np.ndarray]:
    """Run the case's simulated drive through the pipeline; the estimates as columns."""
    return drive_table(simulate(case.scenario, case.seed), case_config(case, calibration))


def run_case(case: Case, calibrator: Calibrator | None = None) -> Metrics:
    calibration = calibrator(case.seed) if (case.calibrated and calibrator is not None) else None
    sim = simulate(case.scenario, case.seed)  # once: the frames and the truth
    return evaluate(drive_table(sim, case_config(case, calibration)), sim.truth)


def _run(args: tuple[Case, Calibrator | None]) -> Metrics:
    return run_case(*args)


def check_counts(seeds: int, jobs: int) -> None:
    """UsageError unless there is at least one seed and one worker (an empty table says nothing)."""
    if seeds < 1:
        raise UsageError(f"--seeds: expected at least 1 seed, got {seeds}")
    if jobs < 1:
        raise UsageError(f"--jobs: expected at least 1 worker process, got {jobs}")


def run_suite(cases: Sequence[Case], calibrator: Calibrator | None = None, jobs: int = 2) -> list[Metrics]:
    """Every case, on ``jobs`` processes, with the progress display on stderr (:mod:`.progress`)."""
    return progress_map("benchmark", _run, [(c, calibrator) for c in cases], jobs)


def _mean(values: Sequence[float]) -> float:
    """Mean over the seeds that have the metric (NaN: not applicable, e.g. no step in the drive)."""
    have = [v for v in values if not math.isnan(v)]
    return float(np.mean(have)) if have else math.nan


def _never(values: Sequence[float]) -> float:
    """How many seeds never reached the level (t90 = inf)."""
    return float(sum(1 for v in values if math.isinf(v)))


def summarise(cases: Sequence[Case], results: Sequence[Metrics]) -> dict[tuple[str, str], dict[str, float]]:
    """Mean over seeds of each metric, keyed by (scenario, profile label)."""
    groups: dict[tuple[str, str], list[Metrics]] = {}
    for case, m in zip(cases, results, strict=True):
        label = case.profile + (" +cal" if case.calibrated else "")
        groups.setdefault((case.scenario, label), []).append(m)
    out = {}
    for key, ms in groups.items():
        row = {f: _mean([getattr(m, f) for m in ms]) for f in FIELDS}
        t90 = [m.t90_s for m in ms]
        row["t90_s"] = _mean([v for v in t90 if not math.isinf(v)])
        row["t90_never"] = _never(t90)
        out[key] = row
    return out


def _fmt(value: float, digits: int = 2) -> str:
    if math.isnan(value):
        return "-"
    if math.isinf(value):
        return "never"
    return f"{value:.{digits}f}"


def _t90(m: Mapping[str, float]) -> str:
    never = int(m["t90_never"])
    if never == 0:
        return _fmt(m["t90_s"])
    return f"{_fmt(m['t90_s'])} ({never}× never)" if not math.isnan(m["t90_s"]) else "never"


def markdown(summary: dict[tuple[str, str], dict[str, float]], seeds: int) -> str:
    head = ("| scenario | profile | RMSE deg | p95 deg | max deg | t90 s | overshoot % | delay s | "
            "error range deg | error var deg² | standstill deg | within ±2σ |")
    lines = [f"Mean over {seeds} seed(s); errors after settling; t90 over the seeds that reach 90 % of the "
             "step (\"never\": a seed whose estimate never got there, e.g. an offset against the step).", "",
             head, "|---" * 12 + "|"]
    for (scenario, label), m in summary.items():
        lines.append(
            f"| {scenario} | {label} | {_fmt(m['rmse_deg'], 3)} | {_fmt(m['p95_deg'])} | "
            f"{_fmt(m['max_abs_deg'])} | {_t90(m)} | {_fmt(m['overshoot_pct'], 0)} | "
            f"{_fmt(m['delay_s'])} | [{_fmt(m['err_min_deg'])}, {_fmt(m['err_max_deg'])}] | "
            f"{_fmt(m['err_var_deg2'], 3)} | {_fmt(m['standstill_err_deg'], 3)} | "
            f"{_fmt(100 * m['sigma2_fraction'], 0)} % |")
    return "\n".join(lines)


def run_benchmark(scenarios: Sequence[str], seeds: int, profiles: Sequence[str], jobs: int = 2,
                  calibrator: Calibrator | None = None) -> str:
    check_counts(seeds, jobs)
    cases = [Case(s, seed, p) for s in scenarios for p in profiles for seed in range(1, seeds + 1)]
    if calibrator is not None and "default" in profiles:
        cases += [Case(s, seed, "default", True) for s in scenarios for seed in range(1, seeds + 1)]
        cases.sort(key=lambda c: (scenarios.index(c.scenario), c.calibrated))
    results = run_suite(cases, calibrator, jobs)
    return markdown(summarise(cases, results), seeds)
