"""check.py: the ``slope-daemon check`` report on simulated logs (normal, reversed, no gravity, stuck) and the
real Kona EV log."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from slope_daemon.canio.logs import ReadStats, read_log
from slope_daemon.config import load_config
from slope_daemon.errors import DbcError, LogError
from slope_daemon.tools.check import run_check

if TYPE_CHECKING:
    from slope_daemon.sim import SimResult

sim = pytest.importorskip("slope_daemon.sim")

Frame = tuple[float, int, bytes]
KONA_CSV = "230112-7-2019-pcan-ccan-power-off-on-ready-off.csv"


def _rewrite_accel(frames: list[Frame], value: object) -> list[Frame]:
    """Re-encode every good accelerometer frame with ``value(t, long_accel)`` (SNA/invalid frames kept)."""
    msg = sim.example_db().get_message_by_name("Accelerometer")
    out = []
    for t, fid, data in frames:
        if fid == msg.frame_id:
            sig = msg.decode(data, decode_choices=False)
            if sig["LongAccel"] > -20.475 and sig["LongAccelValid"] == 1:
                sig["LongAccel"] = round(float(value(t, sig["LongAccel"])), 2)  # type: ignore[operator]
                data = msg.encode(sig)
        out.append((t, fid, data))
    return out


@pytest.fixture(scope="module")
def uphill() -> SimResult:
    result: SimResult = sim.simulate("uphill", 5)  # sim: a module from importorskip, untyped to mypy
    return result


def _log(tmp_path: Path, frames: list[Frame], name: str) -> Path:
    path = tmp_path / f"{name}.log"
    sim.write_candump(frames, path, "can0")
    return path


def _warnings(report: str) -> list[str]:
    return [line for line in report.splitlines() if line.startswith("WARNING ")]


def test_normal_log_has_no_warnings(tmp_path: Path, uphill: SimResult) -> None:
    report = run_check(load_config(), _log(tmp_path, uphill.frames, "normal"), "can0")
    assert _warnings(report) == [], report
    assert "sign: OK" in report and report.endswith("no problems found")
    assert "[speed] WheelSpeeds (0x1A4) VehicleSpeed: DBC unit 'km/h'" in report
    assert "[accel] Accelerometer (0x130) LongAccel: DBC unit 'm/s^2'" in report
    assert "valid when LongAccelValid = 1" in report
    assert "(expected 50.0 Hz)" in report and "(expected 100.0 Hz)" in report
    assert "estimate (default profile)" in report


def test_reversed_accelerometer_is_reported(tmp_path: Path, uphill: SimResult) -> None:
    path = _log(tmp_path, _rewrite_accel(uphill.frames, lambda t, a: -a), "reversed")
    report = run_check(load_config(), path, "can0")
    (warning,) = _warnings(report)
    assert warning.startswith("WARNING SIGN REVERSED") and "scale = -1" in warning
    corr = float(warning.split("correlation ")[1].split(")")[0])
    assert corr < -0.7
    fixed = run_check(load_config(None, overrides={"accel": {"scale": -1}}), path, "can0")
    assert _warnings(fixed) == [] and "sign: OK" in fixed and "(scale -1)" in fixed


def test_dvdt_without_gravity_is_reported(tmp_path: Path, uphill: SimResult) -> None:
    truth = uphill.truth

    def dvdt(t: float, _a: float) -> float:
        return float(np.interp(t, truth["t"], truth["accel_mps2"]))

    path = _log(tmp_path, _rewrite_accel(uphill.frames, dvdt), "nograv")
    report = run_check(load_config(), path, "can0")
    (warning,) = _warnings(report)
    assert warning.startswith("WARNING NO GRAVITY") and "probably" in warning
    assert "sign: OK" in report  # the sign of dv/dt is right; it is just not an accelerometer


def test_stuck_accelerometer_is_reported(tmp_path: Path, uphill: SimResult) -> None:
    truth = uphill.truth
    t, v = truth["t"], truth["speed_mps"]
    dv6 = np.interp(t + 6.0, t, v) - v
    k = int(np.argmax((v > 2.0) & (np.abs(dv6) > 1.5)))  # 6 s while the car changes speed
    assert v[k] > 2.0 and abs(dv6[k]) > 1.5
    t0 = float(t[k])
    t1 = t0 + 6.0

    def frozen(t: float, a: float) -> float:
        return 0.37 if t0 <= t <= t1 else a

    path = _log(tmp_path, _rewrite_accel(uphill.frames, frozen), "stuck")
    report = run_check(load_config(), path, "can0")
    stuck = [w for w in _warnings(report) if w.startswith("WARNING STUCK: [accel]")]
    assert len(stuck) == 1 and "0.370 m/s^2" in stuck[0]
    assert "longest constant run: 6.0 s at 0.370 m/s^2" in report or "longest constant run: 5.9 s" in report


def test_kona_report(dbc_dir: Path, logs_dir: Path) -> None:
    files = [str(dbc_dir / "hyundai_can.dbc")]
    cfg = load_config(None, preset="hyundai", overrides={"dbc": {"files": files}})
    log = logs_dir / KONA_CSV
    flagged = sum(1 for m in read_log(log, ReadStats(), "can1")
                  if m.arbitration_id == 0x220 and m.data[3] & 0x01)
    report = run_check(cfg, log, "can1")
    assert f"validity flag LONG_ACCEL_STAT != 0 in {flagged} frames" in report
    assert "range 0.640 .. 0.910 m/s^2, mean 0.690" in report
    assert "(preset hyundai)" in report and "WHL_SPD_FL, WHL_SPD_FR, WHL_SPD_RL, WHL_SPD_RR (mean)" in report
    assert "too short to check" in report  # parked: no sign verdict from a log without driving
    assert _warnings(report) == []
    median = float(report.split("median ")[-1].split(" deg")[0])
    assert median == pytest.approx(math.degrees(math.asin(0.69 / 9.81)), abs=0.3)


def test_kona_with_a_dbc_that_marks_every_message_fd(tmp_path: Path, dbc_dir: Path, logs_dir: Path) -> None:
    """Was: with the Hyundai DBC as a maker shares it between platforms (``VFrameFormat`` = FD on every
    message) every classic frame of the real Kona log was dropped and check reported NO SAMPLES. Now the
    report is the plain file's, plus a note per input on the format; the verdict is not touched."""
    text = (dbc_dir / "hyundai_can.dbc").read_text(errors="replace")
    formats = ["StandardCAN", "ExtendedCAN", "reserved", "J1939PG", *["reserved"] * 10, "StandardCAN_FD",
               "ExtendedCAN_FD"]
    marked = tmp_path / "hyundai_can_fd.dbc"
    marked.write_text(text + '\nBA_DEF_ BO_ "VFrameFormat" ENUM ' + ",".join(f'"{f}"' for f in formats)
                      + ";\n" + "".join(f'BA_ "VFrameFormat" BO_ {fid} 14;\n'
                                        for fid in re.findall(r"^BO_ (\d+) ", text, re.MULTILINE)))
    reports = [run_check(load_config(None, preset="hyundai", overrides={"dbc": {"files": [str(path)]}}),
                         logs_dir / KONA_CSV, "can1")
               for path in (dbc_dir / "hyundai_can.dbc", marked)]
    plain, fd = ([line for line in r.splitlines()[1:] if "note:" not in line] for r in reports)
    assert plain == fd, reports[1]
    notes = [line for line in reports[1].splitlines() if "note:" in line]
    frames = {name: int(reports[1].split(f"] {name} ")[1].split("frames ")[1].split(",")[0])
              for name in ("WHL_SPD11", "ESP12")}
    assert notes == [f"  note: {frames[name]} classic frames of a message the DBC marks CAN FD "
                     "(VFrameFormat): decoded all the same (the payload layout is the same)"
                     for name in ("WHL_SPD11", "ESP12")]
    assert reports[1].endswith("no problems found") and "note:" not in reports[0]


def test_frames_of_another_length_are_noted_or_dropped_with_a_hint(small_dbc: Path, tmp_path: Path) -> None:
    cfg = load_config(None, overrides={"dbc": {"files": [str(small_dbc)]},
                                       "speed": {"message": "Speedo", "signal": "SpeedKph"},
                                       "accel": {"message": "FdFrame", "signal": "FdAccel"}})
    speed = (3600).to_bytes(2, "big") + bytes(6)  # 36 km/h
    accel = bytearray(32)
    accel[25:27] = (32768 + 500).to_bytes(2, "little")  # FdAccel 0.05 g
    lines = []
    for k in range(100):
        t = 1000 + k * 0.01
        lines.append(f"({t:.6f}) can0 100##0{(speed + bytes(4 if k % 2 else 0)).hex()}\n")  # FD, 12 B half
        lines.append(f"({t:.6f}) can0 200#{bytes(accel[:8]).hex()}\n" if k % 4 == 0 else
                     f"({t:.6f}) can0 200##0{bytes(accel).hex()}\n")
    log = tmp_path / "mixed.log"
    log.write_text("".join(lines))
    report = run_check(cfg, log, "can0")
    assert "  note: 100 CAN FD frames of a classic message: decoded all the same" in report, report
    assert "  note: frames 50 of 12 bytes, not the DBC's 8: decoded from their first 8 bytes" in report
    assert "dropped: too short for its signals 25 (25.0 %)" in report
    assert ("  25 frames too short for the signals, which use the first 27 bytes of the DBC's 32-byte "
            "FdFrame (an FD message on a classic bus?)") in report
    assert "samples 100 good (100.0 %)" in report and "samples 75 good (75.0 %)" in report
    bus_note = ("  note: the signals use the first 27 bytes, more than a classic frame has: on a live bus "
                "the daemon receives such frames only with [bus] fd = true")
    assert report.count(bus_note) == 1  # the accelerometer's, not the speed's
    fd_bus = load_config(None, overrides={"dbc": {"files": [str(small_dbc)]}, "bus": {"fd": True},
                                          "speed": {"message": "Speedo", "signal": "SpeedKph"},
                                          "accel": {"message": "FdFrame", "signal": "FdAccel"}})
    assert bus_note not in run_check(fd_bus, log, "can0")


def test_wrong_channel_and_wrong_validity_rule(dbc_dir: Path, logs_dir: Path) -> None:
    files = {"files": [str(dbc_dir / "hyundai_can.dbc")]}
    cfg = load_config(None, preset="hyundai", overrides={"dbc": files})
    report = run_check(cfg, logs_dir / KONA_CSV, "can7")
    assert "WARNING NO FRAMES: [speed] WHL_SPD11" in report and "WARNING NO FRAMES: [accel] ESP12" in report
    assert "channels in the log: can0, can1" in report
    inverted = load_config(None, preset="hyundai", overrides={
        "dbc": files, "accel": {"valid": {"signal": "LONG_ACCEL_STAT", "equals": 1}}})
    report = run_check(inverted, logs_dir / KONA_CSV, "can0")
    assert any(w.startswith("WARNING NO SAMPLES: [accel]") for w in _warnings(report)), report


def test_rate_mismatch(tmp_path: Path, uphill: SimResult) -> None:
    cfg = load_config(None, overrides={"accel": {"period_ms": 50}})
    report = run_check(cfg, _log(tmp_path, uphill.frames, "rate"), "can0")
    assert any(w.startswith("WARNING RATE: [accel]") and "expected 20.0 Hz" in w for w in _warnings(report))


def test_errors_are_slope_errors(tmp_path: Path) -> None:
    with pytest.raises(LogError):
        run_check(load_config(), tmp_path / "nope.log", None)
    with pytest.raises(DbcError):
        run_check(load_config(None, overrides={"dbc": {"files": [str(tmp_path / "none.dbc")]}}),
                  tmp_path / "nope.log", None)


def test_hostile_log_gives_a_report(tmp_path: Path, uphill: SimResult) -> None:
    frames = list(uphill.frames)
    half = len(frames) // 2
    jumped = frames[:half] + [(t - 3600.0, fid, data) for t, fid, data in frames[half:]]  # clock back 1 h
    path = _log(tmp_path, jumped, "hostile")
    with path.open("a") as fh:
        fh.write("(" + "9" * 400 + ") can0 130#0000000000000000\n")  # a timestamp beyond a float
        fh.write("(1765000010.0) can0 130#00\n")  # wrong length
        fh.write("(1765000010.0) can0 130#R\n")  # remote
        fh.write("garbage\n")
    report = run_check(load_config(), path, "can0")
    assert "unreadable lines skipped" in report and "bad timestamp 1" in report
    assert "wrong dlc 1" in report and "remote frame 1" in report
    assert "frames 4695, 100.0 Hz over 47.0 s of traffic" in report  # the rate ignores the jump
    assert "WARNING CLOCK: the log's time goes back 1 time " in report
    assert "time: 3 segments of the log's clock (1 step back, 1 forward or silences over 1 s)" in report
    assert not any(w.startswith("WARNING RATE") for w in _warnings(report))


def test_a_dropped_frame_counts_once_for_each_input_of_its_message(small_dbc: Path, tmp_path: Path) -> None:
    """Was: check swapped the decoder's drop counter, and the second input of a message got the first's
    whole count added again on every dropped frame (1 + 2 + ... + 10 = 55 here)."""
    cfg = load_config(None, overrides={"dbc": {"files": [str(small_dbc)]}, "bus": {"fd": True},
                                       "speed": {"message": "FdFrame", "signal": "FdSpeed"},
                                       "accel": {"message": "FdFrame", "signal": "FdAccel"}})
    good = bytearray(32)
    good[8:10] = (3600).to_bytes(2, "little")  # FdSpeed 36 km/h
    good[25:27] = (32768 + 500).to_bytes(2, "little")  # FdAccel 0.05 g
    log = tmp_path / "fd.log"
    payloads = [bytes(24) if k % 10 == 0 else bytes(good) for k in range(100)]  # every 10th too short
    log.write_text("".join(f"({1000 + k * 0.01:.6f}) can0 200##0{d.hex()}\n" for k, d in enumerate(payloads)))
    report = run_check(cfg, log, "can0")
    assert report.count("dropped: wrong dlc 10 (10.0 %)") == 2, report
    assert report.count("samples 90 good (90.0 %)") == 2, report


@pytest.mark.parametrize("share", [0.0, 0.2, 0.45, 0.55, 0.8, 0.95])
def test_the_verdict_follows_the_findings(tmp_path: Path, uphill: SimResult, share: float) -> None:
    """Was: "no problems found" with 90 % of the frames implausible or the estimate never valid. The
    plausibility limit ``[accel] max`` is put at the quantile that drops ``share`` of the accelerometer
    frames: more than half dropped is a DROPPED warning, and the last line says "no problems found" only
    when there is no warning at all."""
    from slope_daemon.calibration.inputs import decode_frames

    path = _log(tmp_path, uphill.frames, "share")
    accel = decode_frames(load_config(), sim.messages(uphill.frames)).accel_mps2
    cfg = load_config(None, overrides={"accel": {"max": float(np.quantile(accel, 1.0 - share)) if share
                                                 else 20.0}})
    report = run_check(cfg, path, "can0")
    warnings = _warnings(report)
    last = report.splitlines()[-1]
    assert any(w.startswith("WARNING DROPPED: [accel]") for w in warnings) == (share > 0.5), report
    assert (last == "no problems found") == (not warnings), report
    if warnings:
        assert last.startswith(f"{len(warnings)} problem") and all(
            w.removeprefix("WARNING ").split(":")[0] in last for w in warnings)
    if "never valid" in report:
        assert "NEVER VALID" in last


def test_a_log_never_valid_is_a_problem(tmp_path: Path, uphill: SimResult) -> None:
    frames = [(uphill.frames[0][0], fid, data) for _, fid, data in uphill.frames]
    report = run_check(load_config(), _log(tmp_path, frames, "frozen"), "can0")  # all timestamps equal
    assert "never valid" in report and report.splitlines()[-1].startswith("1 problem found: NEVER VALID")


def _every(frames: list[Frame], n: int) -> list[Frame]:
    """Every ``n``-th frame of each message: the same drive from ECUs ``n`` times slower."""
    count: dict[int, int] = {}
    out = []
    for frame in frames:
        count[frame[1]] = count.get(frame[1], 0) + 1
        if count[frame[1]] % n == 0:
            out.append(frame)
    return out


def test_the_paper_profiles_period_against_their_T(tmp_path: Path, uphill: SimResult) -> None:
    """A paper profile reports the period its filter ran at: the paper's T at 100 Hz (no warning), a PERIOD
    warning (and the verdict naming it) at 10 Hz; ``default`` does not use T: no PERIOD warning."""
    fast = _log(tmp_path, uphill.frames, "100hz")
    report = run_check(load_config(None, overrides={"filter": {"profile": "paper-fixed"}}), fast, "can0")
    # the paper's sigma (57 deg) is above [output] valid_sigma_deg: DEGRADED "uncertain", never VALID
    assert [w.split(":")[0] for w in _warnings(report)] == ["WARNING NEVER VALID"], report
    paper: dict[str, dict[str, object]] = {"filter": {"profile": "paper-fixed"},
                                           "output": {"valid_sigma_deg": 90.0}}  # the check off
    report = run_check(load_config(None, overrides=paper), fast, "can0")
    assert _warnings(report) == [] and report.endswith("no problems found"), report
    assert "step: the paper's T = 10 ms ([filter] period_s), the accelerometer's measured period 10.0" \
        in report
    slow = _log(tmp_path, _every(uphill.frames, 10), "10hz")
    periods = {"accel": {"period_ms": 100}, "speed": {"period_ms": 200}}  # what the DBC of such a car says
    report = run_check(load_config(None, overrides={**paper, **periods}), slow, "can0")
    (warning,) = _warnings(report)
    assert warning.startswith("WARNING PERIOD: [accel] comes every 100.") and "T = 10 ms" in warning, report
    assert "paper-fixed runs at the measured period" in warning
    assert report.endswith("1 problem found: PERIOD (see the WARNING lines)")
    assert "N = 10 samples (1.00 s)" in report
    told = load_config(None, overrides={**paper, "filter": {"profile": "paper-fixed", "period_s": 0.1},
                                        **periods})
    assert _warnings(run_check(told, slow, "can0")) == []  # T = 100 ms: the paper's filter per 10 Hz sample
    assert not any(w.startswith("WARNING PERIOD") for w in _warnings(run_check(load_config(
        None, overrides=periods), slow, "can0")))
