"""Offline replay: same pipeline as live, timer slots in log time, CSV columns, damaged input."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest

from slope_daemon.config import load_config
from slope_daemon.errors import LogError
from slope_daemon.records import CSV_COLUMNS
from slope_daemon.sim import simulate, write_candump
from slope_daemon.tools.replay import MAX_SILENT_ROWS_S, run_replay


@pytest.fixture(scope="module")
def drive_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "drive.log"
    write_candump(simulate("uphill", 3).frames, path, "can0")
    return path


def _rows(text: str) -> list[list[str]]:
    lines = text.strip().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS)
    return [ln.split(",") for ln in lines[1:]]


def test_one_row_per_published_frame_at_the_output_period(drive_log: Path) -> None:
    out = io.StringIO()
    result = run_replay(load_config(), drive_log, out)
    rows = _rows(out.getvalue())
    assert result.rows == len(rows)
    t = np.array([float(r[0]) for r in rows])
    gaps = np.diff(t)
    assert abs(float(np.median(gaps)) - 0.01) < 0.001
    assert gaps.max() < 0.03 + 1e-9
    assert {r[4] for r in rows} <= {"init", "valid", "degraded", "input_timeout"}
    assert sum(r[4] == "valid" for r in rows) > 0.8 * len(rows)
    assert all(math.isfinite(float(r[1])) and math.isfinite(float(r[3])) for r in rows)


def test_channel_filter_keeps_only_that_bus(drive_log: Path, tmp_path: Path) -> None:
    two = tmp_path / "two.log"
    lines = drive_log.read_text().splitlines()
    # the same IDs on can1 carry garbage: replaying can0 must not see them
    garbage = [ln.replace(" can0 ", " can1 ").split("#")[0] + "#FFFFFFFFFFFFFFFF" for ln in lines]
    two.write_text("\n".join(x for pair in zip(lines, garbage, strict=True) for x in pair) + "\n")
    a, b = io.StringIO(), io.StringIO()
    run_replay(load_config(), drive_log, a)
    run_replay(load_config(), two, b, channel="can0")
    assert a.getvalue() == b.getvalue()
    with pytest.raises(LogError, match="channel 'can7'"):
        run_replay(load_config(), two, io.StringIO(), channel="can7")


def test_damaged_lines_are_skipped_and_counted(drive_log: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.log"
    text = drive_log.read_text()
    lines = text.splitlines()
    lines.insert(100, "this is not a frame")
    lines.insert(200, "(17650000x) can0 130#00")
    bad.write_text("\n".join(lines) + "\n" + lines[-1][:20])  # truncated last line
    result = run_replay(load_config(), bad, io.StringIO())
    assert result.read.skipped_lines == 3
    assert "3 unreadable lines skipped" in result.summary()


def test_silence_in_the_log_reports_timeout_then_stops_writing(drive_log: Path, tmp_path: Path) -> None:
    lines = drive_log.read_text().splitlines()
    head, tail = lines[:1500], lines[1500:]
    t0 = float(tail[0].split(")")[0][1:])
    shifted = [f"({float(ln.split(')')[0][1:]) + 3600.0:.6f}){ln.split(')', 1)[1]}" for ln in tail]
    gap = tmp_path / "gap.log"
    gap.write_text("\n".join(head + shifted) + "\n")
    out = io.StringIO()
    run_replay(load_config(), gap, out)
    rows = _rows(out.getvalue())
    t = np.array([float(r[0]) for r in rows])
    in_gap = [r for r, ti in zip(rows, t, strict=True) if t0 - 0.0 < ti < t0 + 3600.0 - 1e-6]
    assert in_gap and all(r[4] == "input_timeout" for r in in_gap[12:])
    assert len(in_gap) <= MAX_SILENT_ROWS_S / 0.01 + 2


def test_error_frames_in_the_log_go_through_the_bus_adapter(drive_log: Path, tmp_path: Path) -> None:
    """A bus-off error frame in the log is a fault until the controller-restarted one, as live."""
    lines = drive_log.read_text().splitlines()

    def stamp(line: str) -> str:
        return line.split(")")[0][1:]

    t_off, t_on = float(stamp(lines[2000])), float(stamp(lines[2300]))
    lines.insert(2300, f"({stamp(lines[2300])}) can0 20000100#0000000000000000")  # CAN_ERR_RESTARTED
    lines.insert(2000, f"({stamp(lines[2000])}) can0 20000040#0000000000000000")  # CAN_ERR_BUSOFF
    faulty = tmp_path / "busoff.log"
    faulty.write_text("\n".join(lines) + "\n")
    out = io.StringIO()
    result = run_replay(load_config(), faulty, out)
    rows = _rows(out.getvalue())
    status = {float(r[0]): r[4] for r in rows}
    assert {s for t, s in status.items() if t_off < t < t_on} == {"fault"}
    assert "fault" not in {s for t, s in status.items() if t < t_off or t > t_on}
    stats = result.pipeline.stats
    assert (stats.error_frames, stats.bus_off, stats.restarts) == (2, 1, 1)
