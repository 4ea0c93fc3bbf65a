"""One log of ``slope-daemon batch``: replay it (:func:`.drives.replay_drive`), write its estimates, and
what the summary says of it.

Outputs, per log ``NAME`` under the output folder: ``NAME.csv`` (replay's estimate CSV) and ``NAME.json``
(the :class:`LogResult` and the key it was made with), each written to a temporary file and renamed
(:func:`.outputs.atomic_output`), the JSON last: a log whose JSON is there is complete, and an interrupted
run (Ctrl-C, a worker that died, a full disk) leaves every finished log as it was and nothing half-written.

Resuming: a log is skipped, its stored result used, when its JSON's key matches: the SHA-256 of the log
(or table) file, of the effective config (every value after the layers, without file paths) with the
contents of its DBC files and the channel read, of the reference file with its masks, and the package
version with a hash of the package's own code (:func:`code_hash`: a change of the filter between two runs
of the same version runs every log again). Any change of these runs it again. A failed log stores
nothing, so it is tried again. The old JSON goes before a log's CSV is replaced, so a run that stops in
between never pairs an old key with a new CSV.

A log that fails (unreadable, a bad config or DBC, no signals, a reference that does not fit) is a result
with its one-line error (:mod:`slope_daemon.errors`), never an exception: the run goes on.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from slope_daemon import __version__
from slope_daemon.config import Config
from slope_daemon.errors import EXIT_BUG, LogError, OutputError, SlopeError
from slope_daemon.outputs import atomic_output
from slope_daemon.tools.benchmark import columns
from slope_daemon.tools.drives import DriveReplay, has_reference, reference_of, replay_drive
from slope_daemon.tools.evaluate import load_estimates
from slope_daemon.tools.manifest import DriveSpec
from slope_daemon.tools.realbench import score, stats
from slope_daemon.tools.reference import Table

PERCENTILES = (5.0, 50.0, 95.0)  # of the slope over the VALID rows
METRICS = ("n", "bias", "rmse", "rmse_c", "p95", "max", "sigma2", "lag")  # of realbench.stats
_CHUNK = 2**20

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BatchJob:
    drive: DriveSpec
    out_dir: Path
    profile: str | None = None  # None: each config's own
    compare_dir: Path | None = None


@dataclass(frozen=True)
class LogResult:
    """One log's line of the summary."""

    name: str
    state: str  # "done", "skipped" (a stored result, see the module docstring) or "failed"
    frames: int = 0
    rows: int = 0  # published estimates
    duration_s: float = math.nan  # first to last published row
    valid: float = math.nan  # fraction of the published rows (the output period's grid) that say valid
    slope_pct_deg: tuple[float, ...] = ()  # the slope's PERCENTILES over the VALID rows
    drops: dict[str, int] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)  # against the reference (realbench.stats)
    compare: dict[str, float] = field(default_factory=dict)  # against --compare (:func:`compare`)
    error: str = ""
    exit_code: int = 0  # the error's (:mod:`.errors`)
    replay_s: float = math.nan  # CPU time of the replay (not stored: a skipped log has none)
    size_bytes: int = 0


def _sha256(path: Path, h: Any = None) -> str:
    h = hashlib.sha256() if h is None else h
    try:
        with open(path, "rb") as f:
            while chunk := f.read(_CHUNK):
                h.update(chunk)
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({exc.strerror})") from exc
    return str(h.hexdigest())


@functools.cache
def code_hash() -> str:
    """SHA-256 (16 hex digits) of the package's Python files and data it ships (DBC, presets, cycles),
    by path within the package: what a result was computed by, whatever the version string says."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.suffix in (".py", ".dbc", ".toml", ".csv") and "__pycache__" not in p.parts:
            h.update(p.relative_to(root).as_posix().encode() + b"\0")
            _sha256(p, h)
    return h.hexdigest()[:16]


def job_key(drive: DriveSpec, cfg: Config) -> dict[str, str]:
    """What a stored result must have been made with to be used again (see the module docstring)."""
    source = drive.log if drive.log is not None else drive.table
    assert source is not None
    h = hashlib.sha256(repr(dataclasses.replace(cfg, dbc_files=(), source="", input_sources=())).encode())
    h.update(f"\0channel={drive.channel_of(cfg)}\0".encode())
    for dbc in cfg.dbc_files:
        _sha256(dbc, h)
    ref = hashlib.sha256(repr(drive.masks).encode())
    if drive.reference is not None:
        _sha256(drive.reference, ref)
    return {"version": f"{__version__}+{code_hash()}", "log": _sha256(source), "config": h.hexdigest(),
            "reference": ref.hexdigest() if has_reference(drive) else ""}


def outputs(job: BatchJob) -> tuple[Path, Path]:
    """The log's estimate CSV and result JSON."""
    base = job.out_dir / job.drive.name
    return base.with_name(base.name + ".csv"), base.with_name(base.name + ".json")


def describe(drive: DriveSpec, replay: DriveReplay, ref: Table | None, profile: str,
             size_bytes: int) -> LogResult:
    """The summary of a fresh replay (``state`` "done")."""
    est = columns(replay.rows)
    t = np.asarray(est["t"], dtype=np.float64)
    slope = np.asarray(est["slope_deg"], dtype=np.float64)
    valid = np.asarray(est["status"]).astype(str) == "valid"
    metrics: dict[str, float] = {}
    if ref is not None:
        s = stats([score(drive.name, profile, est, ref)])
        metrics = {k: s[k] for k in METRICS}
    return LogResult(
        name=drive.name, state="done", frames=replay.frames, rows=len(t),
        duration_s=float(t[-1] - t[0]) if len(t) else math.nan,
        valid=float(np.mean(valid)) if len(t) else math.nan,
        slope_pct_deg=(tuple(float(x) for x in np.percentile(slope[valid], PERCENTILES)) if valid.any()
                       else ()),
        drops=dict(sorted(replay.drops.items())), metrics=metrics, size_bytes=size_bytes)


def compare(current: Path, previous: Path) -> dict[str, float]:
    """How much the estimate changed against a previous run's CSV of the same log: ``n`` common times
    (rows whose ``t`` agree to the microsecond, both slopes known), the ``rms`` and ``max`` of the slope
    difference (deg, this run minus the previous) there, and ``valid_change``: the change of the VALID
    fraction of the rows (this run's minus the previous run's)."""
    a, b = load_estimates(current), load_estimates(previous)
    ta = np.round(np.asarray(a["t"], dtype=np.float64) * 1e6)
    tb = np.round(np.asarray(b["t"], dtype=np.float64) * 1e6)
    _, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    d = np.asarray(a["slope_deg"], dtype=np.float64)[ia] - np.asarray(b["slope_deg"], dtype=np.float64)[ib]
    d = d[np.isfinite(d)]

    def valid(t: Table) -> float:
        return float(np.mean(np.asarray(t["status"]).astype(str) == "valid"))

    return {"n": float(d.size), "rms": float(np.sqrt(np.mean(d**2))) if d.size else math.nan,
            "max": float(np.max(np.abs(d))) if d.size else math.nan, "valid_change": valid(a) - valid(b)}


def _stored(json_path: Path, csv_path: Path, key: dict[str, str]) -> LogResult | None:
    try:
        doc = json.loads(json_path.read_text(encoding="utf-8"))
        if doc.get("key") != key or not csv_path.is_file():
            return None
        fields = {f.name for f in dataclasses.fields(LogResult)}
        res = {k: v for k, v in doc["result"].items() if k in fields}
        res["slope_pct_deg"] = tuple(res.get("slope_pct_deg", ()))
        return dataclasses.replace(LogResult(**res), state="skipped")
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None  # none, or not ours: run it again


def _run(job: BatchJob, cfg: Config, key: dict[str, str]) -> LogResult:
    csv_path, json_path = outputs(job)
    drive = job.drive
    ref = reference_of(drive) if has_reference(drive) else None  # its errors before any replay
    source = drive.log if drive.log is not None else drive.table
    assert source is not None
    t0 = time.process_time()
    json_path.unlink(missing_ok=True)  # before the CSV changes: no old key may stand beside a new CSV
    with atomic_output(csv_path, [source]) as out:
        replay = replay_drive(drive, cfg, out)
        result = describe(drive, replay, ref, cfg.filter.profile, source.stat().st_size)
    result = dataclasses.replace(result, replay_s=time.process_time() - t0)
    stored = dataclasses.asdict(result)
    del stored["replay_s"], stored["compare"]
    with atomic_output(json_path, [source]) as out:
        json.dump({"key": key, "result": stored}, out, indent=1)
    return result


def run_job(job: BatchJob) -> LogResult:
    """One log (see the module docstring); never raises for a problem of the log."""
    name = job.drive.name
    try:
        cfg = job.drive.load_config(job.profile)
        key = job_key(job.drive, cfg)
        csv_path, json_path = outputs(job)
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        result = _stored(json_path, csv_path, key) or _run(job, cfg, key)
        if job.compare_dir is not None:
            previous = job.compare_dir / csv_path.relative_to(job.out_dir)
            if previous.is_file():  # else a log new in this run: nothing to compare with
                result = dataclasses.replace(result, compare=compare(csv_path, previous))
        return result
    except SlopeError as exc:
        return LogResult(name, "failed", error=str(exc), exit_code=exc.exit_code)
    except OSError as exc:
        return LogResult(name, "failed", error=f"{exc.filename or name}: {exc.strerror or exc}",
                         exit_code=OutputError.exit_code)
    except Exception as exc:  # a bug with one log must not end the run: its line says so, the log has it all
        log.exception("batch: %s: internal error (a bug)", name)
        return LogResult(name, "failed", error=f"internal error (a bug): {type(exc).__name__}: {exc}",
                         exit_code=EXIT_BUG)


def crashed(job: BatchJob, exc: BaseException) -> LogResult:
    """The result of a job whose worker died (:func:`.runner.run_map`'s ``on_crash``)."""
    return LogResult(job.drive.name, "failed", error=f"worker died: {type(exc).__name__}: {exc}; run the "
                     "batch again to resume", exit_code=EXIT_BUG)
