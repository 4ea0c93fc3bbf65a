"""Ablation of the ``default`` profile: each feature of issue 6 switched one at a time (off, or on for the two
that are off by default since the real drives showed they hurt there: the grade-change detector and the
slope-rate state).

The accuracy suite (:data:`.benchmark.SUITE`) over several seeds, ``default`` with the calibration fitted on
the same car's ``flat-calibration`` drive (:func:`.calibrate.sim_calibrator`), once as configured by default
and once per variant in :data:`VARIANTS`: a :class:`.config.FilterConfig` switch flipped, or the calibration's
mounting offset zeroed (everything else of the calibration kept), or no calibration at all (``default``
uncalibrated: no offset, no pitch model). Every run goes through the daemon's own pipeline on the
simulator's frames, like :mod:`.benchmark`, so the numbers are comparable with the benchmark's.

:func:`run_ablation` returns markdown: RMSE / max error per scenario and variant, then the metrics each
feature targets, then per feature where switching it off makes things worse or better.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from slope_daemon.config import CalibrationConfig
from slope_daemon.sim import simulate
from slope_daemon.tools.benchmark import (
    SUITE,
    Case,
    _fmt,
    _t90,
    case_config,
    check_counts,
    drive_table,
    summarise,
)
from slope_daemon.tools.calibrate import sim_calibrator
from slope_daemon.tools.evaluate import Metrics, evaluate
from slope_daemon.tools.runner import progress_map

FITTED, NO_OFFSET, UNCALIBRATED = "fitted", "no offset", "none"


@dataclass(frozen=True)
class Variant:
    label: str
    switches: Mapping[str, bool] = field(default_factory=dict)  # FilterConfig fields set (flipped)
    calibration: str = FITTED  # FITTED, NO_OFFSET (the fitted one with accel_offset_mps2 = 0), UNCALIBRATED


BASELINE = Variant("default")
VARIANTS: tuple[Variant, ...] = (
    BASELINE,
    Variant("uncalibrated", calibration=UNCALIBRATED),
    Variant("no offset", calibration=NO_OFFSET),
    Variant("no pitch comp.", {"pitch_compensation": False}),
    Variant("no dropout handling", {"dropout_handling": False}),
    Variant("no bump rejection", {"bump_rejection": False}),
    Variant("no standstill mode", {"standstill_mode": False}),
    Variant("with grade-change detector", {"grade_change_detector": True}),
    Variant("with slope-rate state", {"slope_rate_state": True}),
    Variant("no vibration noise (fixed R)", {"vibration_noise": False}),
)

Job = tuple[str, int, Mapping[str, bool], CalibrationConfig | None]


def variant_calibration(variant: Variant, fitted: CalibrationConfig) -> CalibrationConfig | None:
    if variant.calibration == UNCALIBRATED:
        return None
    if variant.calibration == NO_OFFSET:
        return dataclasses.replace(fitted, accel_offset_mps2=0.0)
    return fitted


def run_variant(scenario: str, seed: int, switches: Mapping[str, bool],
                calibration: CalibrationConfig | None) -> Metrics:
    """One simulated drive through the pipeline with ``default`` and the given filter switches."""
    sim = simulate(scenario, seed)
    cfg = case_config(Case(scenario, seed, "default"), calibration, switches)
    m = evaluate(drive_table(sim, cfg), sim.truth)
    return dataclasses.replace(m, standstill_err_deg=abs(m.standstill_err_deg))  # a mean of |error|


def _run(job: Job) -> Metrics:
    return run_variant(*job)


def _rel(off: float, on: float) -> float:
    """How much worse (+) or better (-) ``off`` is than ``on``, in %."""
    if math.isnan(off) or math.isnan(on) or on <= 0.0:
        return math.nan
    return 100.0 * (off - on) / on


# the metrics each feature targets: (column title, scenario, metric field, digits)
TARGETS = (
    ("grade-step t90 s", "grade-step", "t90_s", 2),
    ("grade-step overshoot %", "grade-step", "overshoot_pct", 0),
    ("urban-bumps max deg", "urban-bumps", "max_abs_deg", 2),
    ("garage-ramp RMSE deg", "garage-ramp", "rmse_deg", 3),
    ("garage-ramp max deg", "garage-ramp", "max_abs_deg", 2),
    ("standstill-slope |standstill err| deg", "standstill-slope", "standstill_err_deg", 3),
    ("highway-hills RMSE deg", "highway-hills", "rmse_deg", 3),
    ("tsdc-trip RMSE deg", "tsdc-trip", "rmse_deg", 3),
)


def markdown(summary: Mapping[tuple[str, str], Mapping[str, float]], scenarios: Sequence[str],
             variants: Sequence[Variant], seeds: int) -> str:
    labels = [v.label for v in variants]
    lines = [f"Ablation of `default +cal`, mean over {seeds} seed(s); errors after settling (deg). "
             "Each row switches one feature (\"uncalibrated\": no calibration at all).", "",
             "RMSE / max error:", "",
             "| variant | " + " | ".join(scenarios) + " |", "|---" * (len(scenarios) + 1) + "|"]
    for label in labels:
        cells = [f"{_fmt(summary[(s, label)]['rmse_deg'], 3)} / {_fmt(summary[(s, label)]['max_abs_deg'])}"
                 for s in scenarios]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    targets = [t for t in TARGETS if t[1] in scenarios]
    lines += ["", "Targeted metrics (t90 over the seeds that reach the step; min ±2σ coverage over the "
              "scenarios):", "",
              "| variant | " + " | ".join(t[0] for t in targets) + " | min within ±2σ |",
              "|---" * (len(targets) + 2) + "|"]
    for label in labels:
        cells = [_t90(summary[(s, label)]) if f == "t90_s" else _fmt(summary[(s, label)][f], d)
                 for _, s, f, d in targets]
        cover = min(summary[(s, label)]["sigma2_fraction"] for s in scenarios)
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {_fmt(100 * cover, 0)} % |")
    lines += ["", "Switched vs default (RMSE or max error changed by more than 5 %):", ""]
    base = labels[0]
    for label in labels[1:]:
        worse, better = [], []
        for s in scenarios:
            for f, name in (("rmse_deg", "RMSE"), ("max_abs_deg", "max")):
                r = _rel(summary[(s, label)][f], summary[(s, base)][f])
                if r > 5.0:
                    worse.append(f"{s} {name} +{r:.0f} %")
                elif r < -5.0:
                    better.append(f"{s} {name} {r:.0f} %")
        lines.append(f"- {label}: worse: {', '.join(worse) or 'nowhere'}; "
                     f"better: {', '.join(better) or 'nowhere'}")
    return "\n".join(lines)


def run_ablation(seeds: int = 5, jobs: int = 2, scenarios: Sequence[str] = SUITE,
                 variants: Sequence[Variant] = VARIANTS) -> str:
    """``slope-daemon benchmark --ablation``: the markdown tables of the ablation over ``seeds`` seeds
    (1..seeds)."""
    check_counts(seeds, jobs)
    fitted = {seed: sim_calibrator(seed) for seed in range(1, seeds + 1)}
    cases = [Case(s, seed, v.label) for v in variants for s in scenarios for seed in fitted]
    by_label = {v.label: v for v in variants}
    work: list[Job] = [(c.scenario, c.seed, by_label[c.profile].switches,
                        variant_calibration(by_label[c.profile], fitted[c.seed])) for c in cases]
    results = progress_map("benchmark --ablation", _run, work, jobs)  # progress on stderr
    # summarise groups by (scenario, Case.profile): here the profile field carries the variant's label
    return markdown(summarise(cases, results), scenarios, variants, seeds)
