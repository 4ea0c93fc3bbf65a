"""``slope-daemon batch MANIFEST_OR_DIR --out DIR``: replay a whole archive of logs, on every core or on a
Dask cluster, resumable, with one summary table.

The logs: a folder (every file below it ending in :data:`LOG_SUFFIXES`, replayed with the command line's
``--config``/``--preset``/``--dbc``; a reference beside a log ``X.log`` is ``X.reference.csv`` or
``X.truth.csv``), or a manifest (:mod:`.manifest`, read with ``batch=True``: each drive's config, DBC,
channel and optional reference; a drive without a config gets the command line's). ``--profile`` replaces
every config's profile. Each log is one :func:`.batchjob.run_job` (resumable; a broken log is its own
line), run by :func:`.runner.run_map` on ``--jobs`` processes or the ``--scheduler``'s workers, with the
progress display of :mod:`.progress` on stderr (a line per log when stderr is not a terminal).

The summary (``DIR/summary.csv``, and the markdown printed) has a row per log: state, frames, duration, the
fraction VALID, the slope's 5th/50th/95th percentiles over the VALID rows, the drops by reason, the metrics
against the reference where there is one (:func:`.realbench.stats`: RMSE, RMSE with the mean removed,
max, within 2 sigma, lag), with ``--compare`` the change against a previous run's estimates
(:func:`.batchjob.compare`), and the error of a log that failed.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from slope_daemon.errors import ConfigError, LogError, OutputError
from slope_daemon.outputs import atomic_output
from slope_daemon.tools.batchjob import BatchJob, LogResult, crashed, run_job
from slope_daemon.tools.manifest import DriveSpec, load_manifest
from slope_daemon.tools.progress import Progress
from slope_daemon.tools.runner import check_scheduler, run_map

LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".mf4")  # not .csv: references and estimates are CSV too
REFERENCE_SUFFIXES = (".reference.csv", ".truth.csv")
SUMMARY = "summary.csv"
RESERVED = "summary"  # the drive name whose CSV would be the summary's
CSV_HEAD = ("log", "state", "frames", "duration_s", "valid_pct", "slope_p5_deg", "slope_p50_deg",
            "slope_p95_deg", "drops", "ref_n", "ref_bias_deg", "ref_rmse_deg", "ref_rmse_bias_deg",
            "ref_p95_deg", "ref_max_deg", "ref_within_2sigma_pct", "ref_lag_s", "cmp_n", "cmp_rms_deg",
            "cmp_max_deg", "cmp_valid_change_pct", "replay_cpu_s", "error")


@dataclass(frozen=True)
class Settings:
    """The command line's config layers: for a folder's logs, and a manifest's drives without a config."""

    config: Path | None = None
    preset: str | None = None
    dbc: tuple[Path, ...] = ()
    profile: str | None = None


@dataclass(frozen=True)
class BatchRun:
    results: list[LogResult]
    wall_s: float
    out_dir: Path

    @property
    def failed(self) -> list[LogResult]:
        return [r for r in self.results if r.state == "failed"]


def _reference(log: Path) -> Path | None:
    stem = log.name[: -len(log.suffix)]
    return next((p for s in REFERENCE_SUFFIXES if (p := log.with_name(stem + s)).is_file()), None)


def discover(source: Path, settings: Settings, out_dir: Path | None = None) -> list[DriveSpec]:
    """The drives of a folder or a manifest (see the module docstring)."""
    if source.is_dir():
        skip = os.path.realpath(out_dir) + os.sep if out_dir is not None else None  # realpath: no raise
        logs = [p for p in sorted(source.rglob("*")) if p.suffix.lower() in LOG_SUFFIXES and p.is_file()
                and not any(part.startswith(".") for part in p.relative_to(source).parts)
                and (skip is None or not os.path.realpath(p).startswith(skip))]
        if not logs:
            raise LogError(f"{source}: no logs in this folder (files ending in {', '.join(LOG_SUFFIXES)}; "
                           "list other files in a manifest)")
        return [DriveSpec(name=p.relative_to(source).as_posix(), config=settings.config, log=p,
                          reference=_reference(p), dbc=settings.dbc, preset=settings.preset) for p in logs]
    drives = load_manifest(source, batch=True).drives
    if any(d.name == RESERVED for d in drives):  # its CSV would be the summary's
        raise ConfigError(f"{source}: drive {RESERVED!r}: name: reserved for the summary table in batch "
                          f"({SUMMARY}); rename the drive")
    return [d if d.config is not None else
            dataclasses.replace(d, config=settings.config, preset=settings.preset, dbc=d.dbc or settings.dbc)
            for d in drives]


def line(r: LogResult) -> str:
    """One log's outcome for the progress lines."""
    if r.state == "failed":
        return f"{r.name}: failed: {r.error}"
    valid = f"{100 * r.valid:.0f} % VALID" if math.isfinite(r.valid) else "no rows"
    return f"{r.name}: {r.state}, {r.frames} frames, {_f(r.duration_s, '.0f')} s, {valid}"


def run_batch(source: Path, out_dir: Path, settings: Settings = Settings(), jobs: int = 1,
              scheduler: str | None = None, compare_dir: Path | None = None,
              progress: Progress | None = None) -> BatchRun:
    """Every log of ``source`` (see the module docstring); the summary CSV written to ``out_dir``."""
    if scheduler is not None:
        check_scheduler(scheduler)
    if compare_dir is not None and not compare_dir.is_dir():
        raise LogError(f"--compare: {compare_dir}: no such folder")
    drives = discover(source, settings, out_dir)  # its errors before anything is written
    try:  # the folder, not its parents (like every output: a missing folder is not created)
        out_dir.mkdir(exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out: {out_dir}: cannot create the folder: {exc.strerror}") from exc
    work = [BatchJob(d, out_dir, settings.profile, compare_dir) for d in drives]
    sizes = [_size(d) for d in drives]
    bar = progress or Progress("batch", len(work), total_weight=sum(sizes) or len(work), plain_every_s=0)

    def done(i: int, r: LogResult) -> None:
        skipped = r.state == "skipped"
        bar.advance(frames=0 if skipped else r.frames, weight=sizes[i] if sum(sizes) else 1, note=line(r),
                    skipped=skipped)

    t0 = time.perf_counter()
    with bar:
        results = run_map(run_job, work, jobs, scheduler=scheduler, on_done=done, on_crash=crashed)
    run = BatchRun(results, time.perf_counter() - t0, out_dir)
    with atomic_output(out_dir / SUMMARY) as f:
        f.write(summary_csv(results))
    return run


def _size(d: DriveSpec) -> int:
    src = d.log if d.log is not None else d.table
    try:
        return src.stat().st_size if src is not None else 0
    except OSError:
        return 0


def _f(x: float, spec: str = ".3f", scale: float = 1.0) -> str:
    return "" if not math.isfinite(x) else f"{x * scale:{spec}}"


def _drops(r: LogResult) -> str:
    return "; ".join(f"{k} {v}" for k, v in r.drops.items())


def _cells(r: LogResult) -> list[str]:
    m, c, p = r.metrics, r.compare, r.slope_pct_deg or (math.nan,) * 3
    nan = math.nan
    return [r.name, r.state, str(r.frames) if r.state != "failed" else "", _f(r.duration_s, ".2f"),
            _f(r.valid, ".1f", 100), *(_f(x, ".2f") for x in p), _drops(r),
            _f(m.get("n", nan), ".0f"), _f(m.get("bias", nan)), _f(m.get("rmse", nan)),
            _f(m.get("rmse_c", nan)), _f(m.get("p95", nan)), _f(m.get("max", nan)),
            _f(m.get("sigma2", nan), ".1f", 100), _f(m.get("lag", nan), ".2f"),
            _f(c.get("n", nan), ".0f"), _f(c.get("rms", nan), ".4f"), _f(c.get("max", nan), ".4f"),
            _f(c.get("valid_change", nan), ".2f", 100), _f(r.replay_s, ".2f"), r.error]


def summary_csv(results: Sequence[LogResult]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_HEAD)
    w.writerows(_cells(r) for r in results)
    return buf.getvalue()


def markdown(run: BatchRun) -> str:
    """The run's totals and a table of the logs."""
    rs = run.results
    count = {s: sum(r.state == s for r in rs) for s in ("done", "skipped", "failed")}
    fresh = [r for r in rs if r.state == "done"]
    frames = sum(r.frames for r in fresh)
    cpu = sum(r.replay_s for r in fresh if math.isfinite(r.replay_s))
    rate = f", {frames / run.wall_s:,.0f} frames/s" if fresh and run.wall_s > 0 else ""
    lines = [f"batch: {len(rs)} logs: {count['done']} replayed, {count['skipped']} skipped (unchanged), "
             f"{count['failed']} failed; {frames:,} frames replayed in {run.wall_s:.1f} s{rate} "
             f"(replay CPU {cpu:.1f} s); summary: {run.out_dir / SUMMARY}", ""]
    refs = any(r.metrics for r in rs)
    cmp = any(r.compare for r in rs)
    head = ["log", "state", "frames", "duration s", "VALID", "slope p5 / p50 / p95 deg", "drops"]
    head += ["ref RMSE / RMSE-bias / max deg", "ref ±2σ", "ref lag s"] if refs else []
    head += ["Δslope rms / max deg", "ΔVALID"] if cmp else []
    head.append("error")
    lines += ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for r in rs:
        c = _cells(r)
        pct = " / ".join(c[5:8]) if r.slope_pct_deg else ""
        cells = [*c[:4], c[4] + " %" if c[4] else "", pct, (c[8] or "none") if r.state != "failed" else ""]
        if refs:
            cells += [f"{c[11]} / {c[12]} / {c[14]}" if r.metrics else "",
                      c[15] + " %" if c[15] else "", c[16]]
        if cmp:
            cells += [f"{c[18]} / {c[19]}" if r.compare else "", f"{c[20]} pp" if c[20] else ""]
        cells.append(r.error.replace("|", "\\|"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)

