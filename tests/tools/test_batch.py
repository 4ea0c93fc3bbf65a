"""batch: a folder of simulated logs end to end through the command line (the estimates are replay's,
byte for byte; a broken log is its line and exit 12), resuming (unchanged logs are not rewritten, a changed
one runs again), an interrupted run keeps what it finished, --compare, a manifest with configs, channels,
tables, references and missing files, and the same outputs on a real Dask cluster."""

from __future__ import annotations

import csv
import shutil
import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest

from slope_daemon.cli import main
from slope_daemon.sim import run_simulate
from slope_daemon.tools.batch import SUMMARY, Settings, run_batch
from slope_daemon.tools.progress import Progress

WriteOxts = Callable[..., Path]
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two simulated drives (one with its truth beside it as ``X.truth.csv``) in a folder tree."""
    root = tmp_path_factory.mktemp("archive")
    (root / "day2").mkdir()
    run_simulate("uphill", 1, root / "a.log", root / "a.truth.csv")
    run_simulate("uphill", 2, root / "day2" / "b.log", root / "unrelated.csv")
    return root


def _summary(out: Path) -> dict[str, dict[str, str]]:
    with open(out / SUMMARY, newline="") as f:
        return {row["log"]: row for row in csv.DictReader(f)}


def _copy(archive: Path, dest: Path) -> Path:
    shutil.copytree(archive, dest)
    return dest


def test_a_folder_end_to_end_resumed_and_compared(archive: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    logs = _copy(archive, tmp_path / "logs")
    (logs / "broken.log").write_text("not a candump line\n")
    out = tmp_path / "run1"
    assert main(["batch", str(logs), "--out", str(out), "--jobs", "2"]) == 12
    cap = capsys.readouterr()
    assert "slope-daemon: batch: 1 of 3 logs failed" in cap.err
    assert "| a.log | done |" in cap.out and "| day2/b.log | done |" in cap.out
    rows = _summary(out)
    assert list(rows) == ["a.log", "broken.log", "day2/b.log"]
    broken = rows["broken.log"]
    assert broken["state"] == "failed" and "broken.log" in broken["error"] and broken["frames"] == ""
    assert not list(out.glob("broken.log*")) and not list(out.rglob("*.tmp"))  # nothing half-written
    # the estimates are replay's own CSV, byte for byte, and the frame count replay's
    assert main(["replay", str(logs / "a.log"), "--out", str(tmp_path / "a.csv")]) == 0
    assert f"replay: {rows['a.log']['frames']} frames" in capsys.readouterr().err
    assert (out / "a.log.csv").read_bytes() == (tmp_path / "a.csv").read_bytes()
    a, b = rows["a.log"], rows["day2/b.log"]
    assert float(a["ref_rmse_deg"]) < 2.0 and int(a["ref_n"]) > 1000  # its truth beside it
    assert b["ref_rmse_deg"] == ""  # no X.truth.csv / X.reference.csv beside it
    for r in (a, b):
        assert 40.0 < float(r["duration_s"]) < 50.0 and 80.0 < float(r["valid_pct"]) <= 100.0
        p5, p50, p95 = (float(r[k]) for k in ("slope_p5_deg", "slope_p50_deg", "slope_p95_deg"))
        assert p5 <= p50 <= p95 and r["error"] == ""

    (logs / "broken.log").unlink()
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.log.*")}
    assert main(["batch", str(logs), "--out", str(out), "--jobs", "1"]) == 0
    assert "0 replayed, 2 skipped (unchanged)" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.log.*")} == before  # not rewritten
    assert _summary(out)["a.log"]["ref_rmse_deg"] == a["ref_rmse_deg"]  # the stored result

    run_simulate("uphill", 3, logs / "day2" / "b.log", tmp_path / "t.csv")  # a changed log runs again
    assert main(["batch", str(logs), "--out", str(out), "--jobs", "1", "--compare", str(out)]) == 0
    text = capsys.readouterr().out
    assert "1 replayed, 1 skipped" in text
    again = _summary(out)
    assert float(again["a.log"]["cmp_rms_deg"]) == 0.0 and float(again["a.log"]["cmp_n"]) > 1000

    other = tmp_path / "run2"  # another profile, compared with the first run
    assert main(["batch", str(logs), "--out", str(other), "--jobs", "1", "--profile", "paper-fixed",
                 "--compare", str(out)]) == 0
    assert "Δslope rms / max deg" in capsys.readouterr().out
    changed = _summary(other)["a.log"]
    assert 0.0 < float(changed["cmp_rms_deg"]) <= float(changed["cmp_max_deg"])
    assert changed["cmp_valid_change_pct"] != ""


class _Interrupt(Progress):
    def advance(self, *args: object, **kwargs: object) -> None:
        super().advance(*args, **kwargs)  # type: ignore[arg-type]
        raise KeyboardInterrupt  # Ctrl-C after the first log


def test_an_interrupted_run_keeps_what_it_finished_and_resumes(archive: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_batch(archive, out, jobs=1, progress=_Interrupt("batch", 2, tty=False))
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == ["a.log.csv", "a.log.json"]
    run = run_batch(archive, out, jobs=1, progress=Progress("batch", 2, tty=False))
    assert [(r.name, r.state) for r in run.results] == [("a.log", "skipped"), ("day2/b.log", "done")]


def test_a_manifest_with_configs_channels_tables_and_missing_files(archive: Path, tmp_path: Path,
                                                                   write_oxts: WriteOxts) -> None:
    write_oxts(tmp_path / "up_oxts.csv", n=300, grade=0.05)
    shutil.copy(REPO / "tests" / "data" / "real" / "kitti.toml", tmp_path / "kitti.toml")
    (tmp_path / "car.toml").write_text('[bus]\nchannel = "can0"\n')
    manifest = tmp_path / "m.toml"
    manifest.write_text(textwrap.dedent(f"""\
        data_dir = "{archive}"
        [[drive]]
        name = "a"
        log = "a.log"
        config = "{tmp_path / 'car.toml'}"
        reference = "a.truth.csv"
        [[drive]]
        name = "b-other-channel"
        log = "day2/b.log"
        channel = "can9"
        [[drive]]
        name = "up"
        table = "{tmp_path / 'up_oxts.csv'}"
        format = "kitti-oxts"
        config = "{tmp_path / 'kitti.toml'}"
        [[drive]]
        name = "moved"
        log = "gone.log"
        """))
    run = run_batch(manifest, tmp_path / "out", Settings(profile="default"), jobs=2,
                    progress=Progress("batch", 4, tty=False))
    by = {r.name: r for r in run.results}
    assert by["a"].state == "done" and by["a"].metrics["rmse"] < 2.0
    assert by["up"].state == "done" and by["up"].metrics["n"] > 100  # a table's own reference
    assert by["b-other-channel"].state == "failed" and by["b-other-channel"].exit_code == 9
    assert "can9" in by["b-other-channel"].error  # no frame on that channel: one line
    assert by["moved"].state == "failed" and "gone.log" in by["moved"].error
    assert by["moved"].exit_code == 9


def test_a_manifest_error_or_a_bad_command_line_config_stops_before_any_log(archive: Path, tmp_path: Path,
                                                                            capsys: pytest.CaptureFixture[str]
                                                                            ) -> None:
    bad = tmp_path / "m.toml"
    bad.write_text("[[drive]]\nname = 'x'\nlog = 'a.log'\ncolour = 'red'\n")
    assert main(["batch", str(bad), "--out", str(tmp_path / "o")]) == 3
    assert "unknown key 'colour'" in capsys.readouterr().err
    assert main(["batch", str(archive), "--out", str(tmp_path / "o"), "--config", str(tmp_path / "no")]) == 3
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["batch", str(empty), "--out", str(tmp_path / "o")]) == 9
    assert "no logs in this folder" in capsys.readouterr().err
    log = next(archive.rglob("*.log"))
    for name, said in (("summary", "reserved for the summary table"), (".", "not only dots"),
                       ("..", "not only dots")):  # out/summary.csv, or the CSV beside --out
        bad.write_text(f"[[drive]]\nname = '{name}'\nlog = '{log}'\n")
        assert main(["batch", str(bad), "--out", str(tmp_path / "o")]) == 3, name
        assert said in capsys.readouterr().err


def test_on_a_dask_cluster_the_same_outputs(archive: Path, tmp_path: Path, cluster: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    local, dask = tmp_path / "local", tmp_path / "dask"
    assert main(["batch", str(archive), "--out", str(local), "--jobs", "1"]) == 0
    assert main(["batch", str(archive), "--out", str(dask), "--scheduler", cluster]) == 0
    assert "2 replayed" in capsys.readouterr().out
    for name in ("a.log.csv", "day2/b.log.csv"):
        assert (dask / name).read_bytes() == (local / name).read_bytes()
    drop = ("replay_cpu_s",)
    strip = [{k: v for k, v in r.items() if k not in drop} for r in _summary(local).values()]
    assert [{k: v for k, v in r.items() if k not in drop} for r in _summary(dask).values()] == strip
