"""signaltable: recorded tables -> CAN frames (decoded back by the daemon's own decoder), the KITTI path grade
over its window (checked against sums written out by hand), masks, the files and the command line."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest

from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.decode import build_decoder
from slope_daemon.canio.logs import ReadStats, read_log
from slope_daemon.config import Config, load_config
from slope_daemon.errors import LogError
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.records import Kind, Status
from slope_daemon.tools import signaltable as st
from slope_daemon.tools.reference import load_reference
from slope_daemon.tools.replay import estimates

WriteOxts = Callable[..., Path]  # the write_oxts fixture of conftest.py
KMH = 1 / 3.6
SPEED_STEP_MPS = 0.01 * KMH  # VehicleSpeed: 0.01 km/h per raw step
ACCEL_STEP_MPS2 = 0.01  # LongAccel: 0.01 m/s^2 per raw step


def _table(n: int = 200, seed: int = 1) -> st.SignalTable:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.095, 0.105, n))
    return st.SignalTable(t, rng.uniform(0.0, 40.0, n), rng.uniform(-6.0, 6.0, n))


def _decoded(frames: list[can.Message], cfg: Config | None = None) -> dict[Kind, list[tuple[float, float]]]:
    cfg = cfg or load_config()
    decoder = build_decoder(cfg, load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message]))
    out: dict[Kind, list[tuple[float, float]]] = {Kind.SPEED: [], Kind.ACCEL: []}
    for m in frames:
        for dec in decoder.samples(m) or ():
            out[dec.kind].append((m.timestamp, dec.value))
    assert not decoder.drops, decoder.drops
    return out


def test_round_trip_within_quantisation() -> None:
    table = _table()
    frames = st.encode_frames(table)
    assert len(frames) == 2 * len(table.t_s)
    assert all(m.channel == "can0" for m in frames)
    assert [m.timestamp for m in frames] == sorted(m.timestamp for m in frames)
    assert [m.arbitration_id for m in frames[:2]] == [0x1A4, 0x130]  # a row's speed, then its accelerometer
    got = _decoded(frames)
    for kind, values, step in ((Kind.SPEED, table.speed_mps, SPEED_STEP_MPS),
                               (Kind.ACCEL, table.accel_mps2, ACCEL_STEP_MPS2)):
        t, v = (np.array(c) for c in zip(*got[kind], strict=True))
        np.testing.assert_array_equal(t, table.t_s)
        err = np.abs(v - values)
        assert err.max() <= step / 2 + 1e-9
        assert err.max() > step / 10  # really quantised, not passed through


def test_values_beyond_the_dbc_are_clipped_never_sna() -> None:
    t = np.array([0.0, 0.1, 0.2])
    frames = st.encode_frames(st.SignalTable(t, np.array([-1.0, 0.0, 200.0]), np.array([-30.0, 0.0, 30.0])))
    got = _decoded(frames, load_config(overrides={"speed": {"max": 1000.0}}))
    # raw +2047 (20.47) is the decoder's SNA pattern for a signed field (its extremes), so 20.46 is the top
    assert [v for _, v in got[Kind.ACCEL]] == pytest.approx([-20.47, 0.0, 20.46])
    assert [v for _, v in got[Kind.SPEED]] == pytest.approx([0.0, 0.0, 655.34 * KMH])  # the DBC's top


def test_a_config_with_another_unit_and_scale_is_inverted() -> None:
    cfg = load_config(overrides={"accel": {"scale": -1.0}})  # what a reversed sensor's config says
    table = _table(20)
    got = _decoded(st.encode_frames(table, cfg, channel="vcan3"), cfg)
    np.testing.assert_allclose([v for _, v in got[Kind.ACCEL]], table.accel_mps2, atol=ACCEL_STEP_MPS2 / 2)


def test_path_grade_window_by_hand() -> None:
    t = np.arange(12, dtype=np.float64) * 0.1
    vn = np.full(12, 4.0)
    ve = np.full(12, 3.0)  # horizontal 5 m/s
    vu = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1])
    got = st.path_grade_deg(t, vn, ve, vu, window_s=1.0, min_speed_mps=3.0)
    # the centred 1 s window of sample 5 (t 0.5) is samples 0..10: sum vu 5.5 over 11 * 5 m/s
    assert got[5] == pytest.approx(math.degrees(math.atan2(5.5, 55.0)))
    assert got[6] == pytest.approx(math.degrees(math.atan2(6.6, 55.0)))  # samples 1..11
    assert np.isnan(got[:4]).all() and np.isnan(got[8:]).all()  # the window reaches beyond the table
    half = st.path_grade_deg(t, vn, ve, vu, window_s=0.2)  # samples 4..6 around 5
    assert half[5] == pytest.approx(math.degrees(math.atan2(1.5, 15.0)))


def test_path_grade_needs_speed_in_the_whole_window() -> None:
    t = np.arange(30, dtype=np.float64) * 0.1
    vn = np.full(30, 5.0)
    vn[20] = 2.9  # one slow sample
    got = st.path_grade_deg(t, vn, np.zeros(30), np.full(30, 0.5))
    slow = np.isnan(got)
    assert slow[15:26].all() and not slow[6:15].any() and not slow[26:25].any()
    assert got[10] == pytest.approx(math.degrees(math.atan2(0.5, 5.0)))


def test_masks() -> None:
    t = np.arange(10.0)
    out = st.apply_masks(t, np.ones(10), [(2.0, 3.0), (7.5, 8.0)])
    assert np.isnan(out).tolist() == [False, False, True, True, False, False, False, False, True, False]


def test_read_kitti_oxts(tmp_path: Path, write_oxts: WriteOxts) -> None:
    write_oxts(tmp_path / "d_oxts.csv")
    rec = st.read_kitti_oxts(tmp_path / "d_oxts.csv")
    assert rec.signals.speed_mps[[0, 10]] == pytest.approx(np.array([10.0, 10.3]) * math.sqrt(1.0025))
    assert rec.signals.accel_mps2.mean() == pytest.approx(0.3 + 9.81 * math.sin(math.atan(0.05)), abs=0.01)
    assert rec.signals.period_s() == pytest.approx(0.1)
    ok = np.isfinite(rec.reference_deg)
    assert ok.sum() == 110 and rec.reference_deg[ok] == pytest.approx(math.degrees(math.atan(0.05)))


def test_a_filled_in_packet_is_no_frame(tmp_path: Path, write_oxts: WriteOxts) -> None:
    """posmode = velmode = -1: the recording filled the packet in; the bus would have carried nothing."""
    filled = set(range(40, 55)) | {80}
    write_oxts(tmp_path / "d_oxts.csv", filled=filled)
    rec = st.read_kitti_oxts(tmp_path / "d_oxts.csv")
    assert rec.signals.measured is not None
    assert np.flatnonzero(~rec.signals.measured).tolist() == sorted(filled)
    assert np.isnan(rec.reference_deg[sorted(filled)]).all()
    kept = np.isfinite(rec.reference_deg)
    assert kept.sum() == 110 - len(filled) and rec.reference_deg[kept] == pytest.approx(math.degrees(
        math.atan(0.05)))
    frames = st.encode_frames(rec.signals)
    assert len(frames) == 2 * (120 - len(filled))
    stamps = {round(m.timestamp, 6) for m in frames}
    assert not stamps & {round(float(rec.signals.t_s[i]), 6) for i in filled}
    decoded = _decoded(frames)
    assert len(decoded[Kind.SPEED]) == len(decoded[Kind.ACCEL]) == 120 - len(filled)


def test_a_table_with_almost_nothing_measured_is_a_log_error(tmp_path: Path, write_oxts: WriteOxts) -> None:
    write_oxts(tmp_path / "d_oxts.csv", n=10, filled=set(range(1, 10)))
    with pytest.raises(LogError, match=r"d_oxts\.csv: fewer than 2 measured rows"):
        st.read_kitti_oxts(tmp_path / "d_oxts.csv")


def test_a_real_drive_starts_where_its_packets_do(data_dir: Path) -> None:
    """2011_09_30_drive_0028's first 1.4 s are filled in (a speed rising at exactly 0.554 m/s^2 beside a
    ramping ``ax``): its first frame is its first measured packet."""
    rec = st.read_kitti_oxts(data_dir / "real" / "kitti" / "DERIVED_2011_09_30_drive_0028_oxts.csv")
    frames = st.encode_frames(rec.signals)
    assert rec.signals.measured is not None and not rec.signals.measured[:14].any()
    assert frames[0].timestamp == pytest.approx(float(rec.signals.t_s[14])) and rec.signals.t_s[14] > 1.3
    dv = np.diff(rec.signals.speed_mps[:14]) / np.diff(rec.signals.t_s[:14])
    assert np.ptp(dv) < 0.01  # the straight line that was left out


def test_export_writes_a_replayable_drive(tmp_path: Path, write_oxts: WriteOxts) -> None:
    write_oxts(tmp_path / "DERIVED_d_oxts.csv")
    out = tmp_path / "out"
    out.mkdir()
    assert st.main([str(tmp_path / "DERIVED_d_oxts.csv"), "--out-dir", str(out), "--mask", "3:4.5"]) == 0
    log, ref_path, cfg_path = (out / n for n in ("d.candump.log", "d_reference.csv", "d.toml"))
    ref = load_reference(ref_path)
    t = ref.t_s
    assert np.isnan(ref.columns["slope_deg"][(t >= 3) & (t <= 4.5)]).all()
    assert ref.unknown == 10 + 16
    cfg = load_config(cfg_path)
    assert cfg.speed.period_ms == 100 and cfg.accel.period_ms == 100 and cfg.bus.channel == "can0"
    frames = list(read_log(log, ReadStats(), "can0"))
    assert len(frames) == 240
    rows = list(estimates(build_pipeline(cfg), frames))
    # 10 Hz inputs with the written periods: never an input timeout (today's default says DEGRADED "accel
    # missing" between 10 Hz samples: its staleness limit is 50 ms)
    assert {r.status for r in rows if r.t > 1.0} <= {Status.VALID, Status.DEGRADED}
    assert Status.VALID in {r.status for r in rows}
    assert rows[-1].slope_deg == pytest.approx(math.degrees(math.atan(0.05)), abs=0.5)


def test_command_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert st.main([str(tmp_path / "missing.csv"), "--out-dir", str(tmp_path)]) == 9
    err = capsys.readouterr().err.strip()
    assert err.startswith("slope-daemon: ") and "missing.csv" in err and "\n" not in err
    assert st.main([str(tmp_path / "missing.csv"), "--out-dir", str(tmp_path / "nope")]) == 2
    (tmp_path / "bad_oxts.csv").write_text("t_s,vn\n0,1\n")
    assert st.main([str(tmp_path / "bad_oxts.csv"), "--out-dir", str(tmp_path)]) == 9
    assert "missing column" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        st.main([str(tmp_path / "bad_oxts.csv"), "--out-dir", str(tmp_path), "--mask", "5:1"])
