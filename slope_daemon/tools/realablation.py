"""The ablation of ``default`` on real drives: ``slope-daemon benchmark --real MANIFEST --ablation``.

The simulator's ablation (:mod:`.ablation`) flips one feature at a time on simulated cars; here the
same switches (:data:`.ablation.VARIANTS`, those that are a :class:`.config.FilterConfig` switch) are
flipped on every drive of a manifest (on an uncalibrated drive "no pitch comp." removes the typical car's
body pitch that ``default`` assumes without a calibration). Every run goes through
:func:`.realbench.drive_estimates` and is scored by :func:`.realbench.score` / :func:`.realbench.stats`, so
the figures are the real-drive benchmark's.

It prints, per variant, the offset-removed RMSE of every pooled group and the worst ±2σ coverage over the
drives, and the offset-removed RMSE per drive.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from slope_daemon.config import Config
from slope_daemon.errors import UsageError
from slope_daemon.tools.ablation import BASELINE, VARIANTS
from slope_daemon.tools.benchmark import columns
from slope_daemon.tools.drives import reference_of
from slope_daemon.tools.manifest import DriveSpec, Manifest
from slope_daemon.tools.realbench import DriveRun, _f, drive_estimates, pools, score, stats
from slope_daemon.tools.runner import progress_map

# (label, FilterConfig switches, calibration fields): the default and every switch variant
REAL_VARIANTS: tuple[tuple[str, Mapping[str, bool], Mapping[str, float]], ...] = (
    (BASELINE.label, {}, {}),
    *((v.label, v.switches, {}) for v in VARIANTS if v.switches),
)

Job = tuple[DriveSpec, str, Mapping[str, bool], Mapping[str, float]]


def variant_config(drive: DriveSpec, switches: Mapping[str, bool],
                   calibration: Mapping[str, float]) -> Config:
    """The drive's ``default`` config with the variant's switches and calibration fields."""
    return drive.load_config("default", switches, calibration)


def run_job(job: Job) -> DriveRun:
    drive, label, switches, calibration = job
    est = columns(drive_estimates(drive, variant_config(drive, switches, calibration)))
    return score(drive.name, label, est, reference_of(drive))  # the profile field carries the label


def markdown(manifest: Manifest, labels: Sequence[str], runs: Sequence[DriveRun]) -> str:
    by = {(r.drive, r.profile): r for r in runs}
    groups = pools(manifest.drives)
    scored = [d for d in manifest.drives if d.pooled]
    lines = [f"Ablation of `default` on the real drives of {manifest.path.name} (uncalibrated): "
             "RMSE with each drive's mean error removed, deg; the worst ±2σ coverage over the pooled drives.",
             "", "| variant | " + " | ".join(f"pooled {g} ({len(n)})" for g, n in groups.items())
             + " | min within ±2σ |", "|---" * (len(groups) + 2) + "|"]
    for label in labels:
        pooled = [_f(stats([by[(n, label)] for n in names])["rmse_c"]) for names in groups.values()]
        cover = min((stats([by[(d.name, label)]])["sigma2"] for d in scored), default=float("nan"))
        lines.append(f"| {label} | " + " | ".join(pooled) + f" | {_f(cover, '.0f', 100, ' %')} |")
    lines += ["", "Per drive (RMSE-bias deg):", "", "| drive | " + " | ".join(labels) + " |",
              "|---" * (len(labels) + 1) + "|"]
    for d in scored:
        lines.append(f"| {d.name} | " + " | ".join(_f(stats([by[(d.name, x)]])["rmse_c"]) for x in labels)
                     + " |")
    return "\n".join(lines)


def run_real_ablation(manifest: Manifest, jobs: int = 2) -> str:
    """The markdown of the real-drive ablation over every drive of ``manifest``."""
    if jobs < 1:
        raise UsageError(f"--jobs: expected at least 1 worker process, got {jobs}")
    work: list[Job] = [(d, label, sw, cal) for label, sw, cal in REAL_VARIANTS for d in manifest.drives]
    runs = progress_map("benchmark --real --ablation", run_job, work, jobs)  # progress on stderr
    return markdown(manifest, [label for label, _, _ in REAL_VARIANTS], runs)
