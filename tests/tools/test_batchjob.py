"""batchjob: the resume key follows the log's content, every effective config value, the DBC's content,
the channel, the reference and the version, and not the files' paths; compare() on estimates with a known
difference; a stored result that is not ours is run again."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import pytest

from slope_daemon import resources
from slope_daemon.records import CSV_COLUMNS
from slope_daemon.sim import run_simulate
from slope_daemon.tools import batchjob
from slope_daemon.tools.batchjob import BatchJob, compare, job_key, run_job
from slope_daemon.tools.manifest import DriveSpec


@pytest.fixture
def drive(tmp_path: Path) -> DriveSpec:
    run_simulate("uphill", 1, tmp_path / "a.log", tmp_path / "a.truth.csv")
    dbc = tmp_path / "car.dbc"
    shutil.copy(resources.dbc_path("example_vehicle.dbc"), dbc)
    cfg = tmp_path / "car.toml"
    cfg.write_text('[dbc]\nfiles = ["car.dbc"]\n[speed]\ntimeout_periods = 10\n')  # input_sources: this path
    return DriveSpec(name="a", config=cfg, log=tmp_path / "a.log", reference=tmp_path / "a.truth.csv")


def test_the_key_follows_contents_not_paths(drive: DriveSpec, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    assert drive.config is not None and drive.log is not None
    key = job_key(drive, drive.load_config(None))
    assert key == job_key(drive, drive.load_config(None))
    moved = tmp_path / "moved"
    shutil.copytree(tmp_path, moved, ignore=shutil.ignore_patterns("moved"))
    there = DriveSpec(name="a", config=moved / "car.toml", log=moved / "a.log",
                      reference=moved / "a.truth.csv")
    assert job_key(there, there.load_config(None)) == key  # the same files elsewhere (another worker's mount)
    changes = {
        "profile": (drive, drive.load_config("paper-fixed")),
        "channel": (dataclasses.replace(drive, channel="can1"), drive.load_config(None)),
        "masks": (dataclasses.replace(drive, masks=((1.0, 2.0),)), drive.load_config(None)),
    }
    for what, (d, cfg) in changes.items():
        assert job_key(d, cfg) != key, what
    dbc = drive.config.parent / "car.dbc"
    dbc.write_text(dbc.read_text() + "\n")  # one byte more in the DBC
    assert job_key(drive, drive.load_config(None))["config"] != key["config"]
    with open(drive.log, "a") as f:
        f.write("\n")
    assert job_key(drive, drive.load_config(None))["log"] != key["log"]
    monkeypatch.setattr(batchjob, "__version__", "9.9.9")
    assert job_key(drive, drive.load_config(None))["version"] == f"9.9.9+{batchjob.code_hash()}"


def test_the_key_follows_the_code_not_only_the_version(drive: DriveSpec,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """A change of the filter between two runs of the same version string must run every log again."""
    key = job_key(drive, drive.load_config(None))
    assert len(batchjob.code_hash()) == 16 and key["version"].endswith(batchjob.code_hash())
    monkeypatch.setattr(batchjob, "code_hash", lambda: "0123456789abcdef")
    assert job_key(drive, drive.load_config(None))["version"] != key["version"]


def _estimates(path: Path, rows: list[tuple[float, float, str]]) -> Path:
    lines = [",".join(CSV_COLUMNS)]
    lines += [f"{t:.6f},{s:.4f},0,0.1,{status},10,0" for t, s, status in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_compare_on_common_times(tmp_path: Path) -> None:
    now = _estimates(tmp_path / "now.csv", [(0.0, 1.0, "init"), (0.01, 1.5, "valid"), (0.02, 2.0, "valid"),
                                            (0.03, 2.0, "valid")])
    before = _estimates(tmp_path / "before.csv", [(0.01, 1.0, "valid"), (0.02, 2.0, "init"),
                                                  (0.03, 1.0, "valid"), (0.5, 9.0, "valid")])
    c = compare(now, before)
    assert c["n"] == 3  # 0.01, 0.02, 0.03: the others are in one run only
    assert c["rms"] == pytest.approx(math.sqrt((0.25 + 0.0 + 1.0) / 3))
    assert c["max"] == pytest.approx(1.0)
    assert c["valid_change"] == pytest.approx(3 / 4 - 3 / 4)
    apart = _estimates(tmp_path / "apart.csv", [(7.0, 1.0, "valid")])
    assert compare(now, apart)["n"] == 0 and math.isnan(compare(now, apart)["rms"])


def test_a_stored_result_that_is_not_ours_is_run_again(drive: DriveSpec, tmp_path: Path) -> None:
    job = BatchJob(drive, tmp_path / "out")
    first = run_job(job)
    assert first.state == "done" and math.isfinite(first.replay_s)
    assert run_job(job).state == "skipped"
    csv_path, json_path = batchjob.outputs(job)
    doc = json.loads(json_path.read_text())
    doc["key"]["config"] = "0" * 64
    json_path.write_text(json.dumps(doc))
    assert run_job(job).state == "done"
    json_path.write_text("{ not json")
    assert run_job(job).state == "done"
    def half_written(*args: object, **kwargs: object) -> None:  # the run stops after the CSV, before the JSON
        raise KeyboardInterrupt

    json_path.write_text(json.dumps({**doc, "key": job_key(drive, drive.load_config(None))}))  # a good key
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(json, "dump", half_written)  # the json module, batchjob's too
        with pytest.raises(KeyboardInterrupt):
            run_job(BatchJob(dataclasses.replace(drive, masks=((1.0, 2.0),)), tmp_path / "out"))
    assert not json_path.exists()  # the old key went before the CSV changed: never paired with it
    assert run_job(job).state == "done"
    csv_path.unlink()  # the estimates gone: the result alone is not enough
    again = run_job(job)
    assert again.state == "done" and csv_path.is_file()
    assert dataclasses.replace(again, replay_s=0.0) == dataclasses.replace(first, replay_s=0.0)
