"""The real-drive benchmark: ``slope-daemon benchmark --real MANIFEST``.

Each drive of the manifest (:mod:`.manifest`) is run once per estimator profile through the daemon's own
pipeline by :func:`.drives.replay_drive`, the per-log replay of ``slope-daemon batch`` (a CAN log exactly as
``slope-daemon replay`` runs it, a recorded table as the CAN frames :func:`.signaltable.encode_frames`
makes of it, through the same loop), the cases spread by the batch runner (:func:`.runner.run_map`).
The published estimates are aligned with the reference by :func:`.evaluate.align` (the counted
samples of ``slope-daemon evaluate``: known reference, after the first VALID or DEGRADED row, usable
rows at most 0.1 s away); masked times count as unknown. ``error = estimate - reference`` (deg); the
calibration is the config's (none in the development configs: uncalibrated).

Columns, per drive and pooled:

* ``n``: counted samples; ``VALID``: the fraction of the published rows (the output period's grid) that
  say ``valid``, over the time where the reference is known (start-up included);
* ``bias``: the mean error; ``RMSE``; ``RMSE-bias``: the RMSE with the drive's mean error removed (the
  unknown mounting offset); ``p95``, ``max``: of ``|error|``; ``max-bias``: of ``|error - bias|``;
* ``±2σ``: the fraction of samples with ``|error| <= 2 sigma`` (the published sigma; 95 % if honest);
* ``lag``: :func:`.evaluate.evaluate`'s response delay, the shift in 0-3 s that best aligns the estimate
  with the reference (NaN on a drive whose reference varies by less than 0.2 deg).

Pooled rows (per ``group``, drives with ``pooled = false`` left out): every counted sample of the group's
drives together (each drive's own mean removed for ``RMSE-bias`` and ``max-bias``); ``lag`` is the mean of
the drives' lags weighted by their samples.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slope_daemon.config import Config
from slope_daemon.errors import UsageError
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.records import Estimate
from slope_daemon.tools.benchmark import columns
from slope_daemon.tools.drives import reference_of, replay_drive
from slope_daemon.tools.evaluate import align, evaluate
from slope_daemon.tools.manifest import DriveSpec, Manifest
from slope_daemon.tools.reference import Table
from slope_daemon.tools.runner import progress_map

FloatArray = NDArray[np.float64]
PROFILES = ("default", "paper-fixed", "plain-kf")
MAX_AGE_S = 0.1  # evaluate's default: a row older than this does not count at a reference time
FIELDS = ("n", "valid", "bias", "rmse", "rmse_c", "p95", "max", "max_c", "sigma2", "lag")


@dataclass(frozen=True)
class DriveRun:
    """One drive with one profile: the counted errors and what the table needs of them."""

    drive: str
    profile: str
    err_deg: FloatArray  # counted samples only
    sigma_deg: FloatArray
    valid: int  # published rows where the reference is known (:func:`valid_rows`) that say VALID
    known: int  # published rows where the reference is known
    lag_s: float


def drive_estimates(drive: DriveSpec, cfg: Config) -> list[Estimate]:
    """What the daemon publishes for the drive with ``cfg``."""
    return replay_drive(drive, cfg).rows


def valid_rows(est: Table, ref: Table) -> tuple[int, int]:
    """(VALID rows, rows) over the published rows that fall where the reference is known: the row's time
    is at most one reference period after a known reference sample (the time fraction of VALID, start-up
    included, since the rows come on the output period's grid)."""
    te = np.asarray(est["t"], dtype=np.float64)
    tr = np.asarray(ref["t"], dtype=np.float64)
    known = np.isfinite(np.asarray(ref["slope_deg"], dtype=np.float64))
    if not len(te) or not len(tr):
        return 0, 0
    period = float(np.median(np.diff(tr))) if len(tr) > 1 else math.inf
    i = np.searchsorted(tr, te, side="right") - 1
    j = np.clip(i, 0, len(tr) - 1)
    where = (i >= 0) & known[j] & (te - tr[j] <= period)
    valid = np.asarray(est["status"]).astype(str) == "valid"
    return int(np.sum(valid & where)), int(where.sum())


def score(drive: str, profile: str, est: Table, ref: Table) -> DriveRun:
    """The counted errors of estimates ``est`` (``t, slope_deg, sigma_deg, status``) against ``ref``."""
    a = align(est, ref, MAX_AGE_S)
    lag = evaluate(est, ref, max_age_s=MAX_AGE_S).delay_s
    valid, rows = valid_rows(est, ref)
    return DriveRun(drive, profile, a.err_deg[a.counted], a.sigma_deg[a.counted], valid, rows, lag)


def run_case(case: tuple[DriveSpec, str]) -> DriveRun:
    drive, profile = case
    est = columns(drive_estimates(drive, drive.load_config(profile)))
    return score(drive.name, profile, est, reference_of(drive))


def run_all(cases: Sequence[tuple[DriveSpec, str]], jobs: int = 2) -> list[DriveRun]:
    """Every (drive, profile), in ``jobs`` worker processes, with the progress display on stderr."""
    return progress_map("benchmark --real", run_case, cases, jobs)


def stats(runs: Sequence[DriveRun]) -> dict[str, float]:
    """The table's figures for one run, or pooled over several (see the module docstring)."""
    e = np.concatenate([r.err_deg for r in runs]) if runs else np.zeros(0)
    centred = np.concatenate([r.err_deg - np.mean(r.err_deg) for r in runs if r.err_deg.size]
                             or [np.zeros(0)])
    sig = np.concatenate([r.sigma_deg for r in runs]) if runs else np.zeros(0)
    known = sum(r.known for r in runs)
    lags = [(r.lag_s, r.err_deg.size) for r in runs if math.isfinite(r.lag_s) and r.err_deg.size]
    nan = math.nan
    have = e.size > 0
    return {
        "n": float(e.size),
        "valid": sum(r.valid for r in runs) / known if known else nan,
        "bias": float(np.mean(e)) if have else nan,
        "rmse": float(np.sqrt(np.mean(e**2))) if have else nan,
        "rmse_c": float(np.sqrt(np.mean(centred**2))) if have else nan,
        "p95": float(np.percentile(np.abs(e), 95)) if have else nan,
        "max": float(np.max(np.abs(e))) if have else nan,
        "max_c": float(np.max(np.abs(centred))) if have else nan,
        "sigma2": float(np.mean(np.abs(e) <= 2.0 * sig)) if have else nan,
        "lag": sum(lag * n for lag, n in lags) / sum(n for _, n in lags) if lags else nan,
    }


def _f(value: float, spec: str = ".3f", scale: float = 1.0, unit: str = "") -> str:
    return "n/a" if math.isnan(value) else f"{value * scale:{spec}}{unit}"


def _row(label: str, profile: str, s: dict[str, float]) -> str:
    cells = [label, profile, f"{int(s['n'])}", _f(s["valid"], ".0f", 100, " %"), _f(s["bias"]), _f(s["rmse"]),
             _f(s["rmse_c"]), _f(s["p95"], ".2f"), _f(s["max"], ".2f"), _f(s["max_c"], ".2f"),
             _f(s["sigma2"], ".0f", 100, " %"), _f(s["lag"], ".2f")]
    return "| " + " | ".join(cells) + " |"


def pools(drives: Iterable[DriveSpec]) -> dict[str, list[str]]:
    """Group -> the names of its pooled drives, in manifest order."""
    out: dict[str, list[str]] = {}
    for d in drives:
        if d.pooled:
            out.setdefault(d.group, []).append(d.name)
    return out


def markdown(manifest: Manifest, profiles: Sequence[str], runs: Sequence[DriveRun]) -> str:
    by = {(r.drive, r.profile): r for r in runs}
    groups = pools(manifest.drives)
    pooled = {(g, p): stats([by[(n, p)] for n in names]) for g, names in groups.items() for p in profiles}
    head = ("| drive | profile | n | VALID | bias deg | RMSE deg | RMSE-bias deg | p95 deg | max deg | "
            "max-bias deg | within ±2σ | lag s |")
    lines = [f"Real drives of {manifest.path.name}, uncalibrated unless a drive's config says otherwise; "
             "errors = estimate - reference after the first VALID or DEGRADED row, masked times left out.",
             "", head,
             "|---" * 12 + "|"]
    for d in manifest.drives:
        mark = "" if d.pooled else " (not pooled)"
        lines += [_row(d.name + mark, p, stats([by[(d.name, p)]])) for p in profiles]
    for g, names in groups.items():
        lines += [_row(f"**pooled {g}** ({len(names)} drives)", p, pooled[(g, p)]) for p in profiles]
    lines += ["", "RMSE with each drive's mean error removed (deg):", "",
              "| drive | " + " | ".join(profiles) + " |", "|---" * (len(profiles) + 1) + "|"]
    for d in manifest.drives:
        mark = "" if d.pooled else " (not pooled)"
        lines.append(f"| {d.name}{mark} | " + " | ".join(_f(stats([by[(d.name, p)]])["rmse_c"])
                                                           for p in profiles) + " |")
    for g, names in groups.items():
        lines.append(f"| **pooled {g}** ({len(names)}) | "
                     + " | ".join(_f(pooled[(g, p)]["rmse_c"]) for p in profiles) + " |")
    notes = [f"- {d.name}: {d.note}" for d in manifest.drives if d.note]
    if any(d.masks for d in manifest.drives):
        notes += [f"- {d.name}: masked " + ", ".join(f"{a:g}-{b:g} s" for a, b in d.masks)
                  for d in manifest.drives if d.masks]
    return "\n".join(lines + (["", *notes] if notes else []))


def run_real_benchmark(manifest: Manifest, profiles: Sequence[str] = PROFILES, jobs: int = 2) -> str:
    """The markdown tables for every drive of ``manifest`` and ``profiles``."""
    if jobs < 1:
        raise UsageError(f"--jobs: expected at least 1 worker process, got {jobs}")
    for d in manifest.drives:  # a config or DBC error: one line before any drive runs
        build_pipeline(d.load_config(profiles[0]))
    cases = [(d, p) for d in manifest.drives for p in profiles]
    return markdown(manifest, profiles, run_all(cases, jobs))
