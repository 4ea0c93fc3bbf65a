"""dbc.py: every real DBC loads (whole, or the configured blocks when cantools rejects the file)."""

from __future__ import annotations

import io
import logging
import math
import os
import random
import re
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import cantools
import pytest

from slope_daemon import resources
from slope_daemon.canio import dbc
from slope_daemon.canio.decode import build_decoder
from slope_daemon.canio.encode import load_output_db, shipped_dbc_path
from slope_daemon.cli import main
from slope_daemon.config import MAX_INPUT_PERIOD_MS, MIN_INPUT_PERIOD_MS, load_config
from slope_daemon.errors import DbcError, SignalError
from slope_daemon.files import MAX_FILE_BYTES
from slope_daemon.records import Kind
from slope_daemon.sim import simulate, write_candump
from slope_daemon.tools.replay import run_replay

TextSignals = Callable[[Path, str], dict[str, tuple[int, int, bool, bool, float, float]]]

# the messages the presets use, per real file (see ../shared/data/SOURCES.md)
NEEDED = {
    "toyota_new_mc_pt_generated.dbc": ("SPEED", "KINEMATICS"),
    "hyundai_can.dbc": ("WHL_SPD11", "ESP12"),
    "vw_mqb.dbc": ("ESP_21", "ESP_02"),
    "honda_civic_touring_2016_can_generated.dbc": ("ENGINE_DATA", "KINEMATICS"),
    "subaru_global_2017_generated.dbc": ("Brake_Pedal", "G_Sensor"),
    "mazda_2017.dbc": ("ENGINE_DATA", "BRAKE"),
    "hyundai_canfd.dbc": ("WHEEL_SPEEDS", "ESC_02_10ms"),
}
_BO_LINE = re.compile(r"^BO_\s+\d+\s+\w+\s*:")
CANTOOLS_REJECTS = {"hyundai_can.dbc", "honda_civic_touring_2016_can_generated.dbc", "mazda_2017.dbc"}

def test_every_real_dbc_is_covered(dbc_dir: Path) -> None:
    assert sorted(p.name for p in dbc_dir.glob("*.dbc")) == sorted(NEEDED)


@pytest.mark.parametrize("name", sorted(NEEDED))
def test_every_real_dbc_loads(dbc_dir: Path, name: str, caplog: pytest.LogCaptureFixture,
                             text_signals: TextSignals) -> None:
    path = dbc_dir / name
    with caplog.at_level(logging.WARNING, logger="slope_daemon.canio.dbc"):
        db = dbc.load_file(path, NEEDED[name])
    fallback = [r for r in caplog.records if "rejected the whole file" in r.getMessage()]
    total = sum(1 for line in path.read_text(errors="replace").splitlines() if _BO_LINE.match(line))
    if name in CANTOOLS_REJECTS:
        with pytest.raises(Exception):  # noqa: B017 - cantools raises its own parse error types
            cantools.database.load_file(str(path), strict=False)
        assert len(fallback) == 1  # one log line says what was skipped and why
        msg = fallback[0].getMessage()
        assert name in msg and "skipped" in msg and "\n" not in msg
        assert sorted(m.name for m in db.messages) == sorted(set(NEEDED[name]))
        assert f"skipped {total - len(set(NEEDED[name]))} other messages" in msg
    else:
        assert not fallback
        assert len(db.messages) == total  # the whole file, strict=False
    for mname in NEEDED[name]:
        msg_obj = db.get_message_by_name(mname)
        expect = text_signals(path, mname)
        assert len(expect) >= 2, mname
        got = {s.name: (s.start, s.length, s.byte_order == "big_endian", bool(s.is_signed), float(s.scale),
                        float(s.offset)) for s in msg_obj.signals}
        assert got == expect, mname  # the block fallback keeps every signal exactly


def test_fallback_keeps_value_tables_comments_and_attributes(broken_dbc: Path,
                                                             caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="slope_daemon.canio.dbc"):
        db = dbc.load_file(broken_dbc, ["Inertial", 0x100])
    assert sorted(m.name for m in db.messages) == ["Inertial", "Speedo"]
    inertial = db.get_message_by_name("Inertial")
    stat = dbc.find_signal(inertial, "AccelStat", "w")
    assert {int(k): str(v) for k, v in (stat.choices or {}).items()} == {0: "Valid", 1: "Init", 2: "Fault",
                                                                          3: "SNA"}
    assert stat.comment == "0 = valid, 1 = init, 2 = fault, 3 = SNA"
    assert dbc.cycle_time_s(inertial, broken_dbc) == pytest.approx(0.010)
    assert dbc.cycle_time_s(db.get_message_by_name("Speedo"), broken_dbc) == pytest.approx(0.020)
    assert "skipped 3 other messages" in caplog.text


def test_fallback_by_extended_id(broken_dbc: Path) -> None:
    db = dbc.load_file(broken_dbc, [0x18F0A0B0])
    (msg,) = db.messages
    assert msg.name == "ExtInertial" and msg.is_extended_frame and msg.frame_id == 0x18F0A0B0


def test_broken_file_without_the_configured_messages_is_one_line_error(broken_dbc: Path) -> None:
    with pytest.raises(DbcError) as info:
        dbc.load_file(broken_dbc, ["NotThere"])
    msg = str(info.value)
    assert "\n" not in msg and str(broken_dbc) in msg and "defines none of the configured messages" in msg


def test_missing_and_garbage_files(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="no such DBC file"):
        dbc.load_file(tmp_path / "nope.dbc", ["X"])
    with pytest.raises(DbcError, match="cannot read DBC file"):
        dbc.load_file(tmp_path, ["X"])
    junk = tmp_path / "junk.dbc"
    junk.write_bytes(b"\x00\xffBO_ 12 X: 8 Y\n SG_ broken\n")
    with pytest.raises(DbcError) as info:
        dbc.load_file(junk, ["X"])
    assert "\n" not in str(info.value)


def test_whole_file_loads_with_overlapping_signals(tmp_path: Path, small_dbc: Path) -> None:
    overlap = tmp_path / "overlap.dbc"
    overlap.write_text(small_dbc.read_text().replace(
        ' SG_ Counter : 59|4@0+', ' SG_ Overlap : 7|8@0+ (1,0) [0|255] "" GW\n SG_ Counter : 59|4@0+'))
    db = dbc.load_file(overlap, ["Speedo"])  # strict=True would reject the overlap
    assert len(db.messages) == 5


def test_vehicle_finds_messages_by_name_and_id_across_files(small_dbc: Path, dbc_dir: Path) -> None:
    veh = dbc.load_vehicle([small_dbc, dbc_dir / "hyundai_can.dbc"], ["ESP12", "WHL_SPD11"])
    assert veh.find_message("Speedo", "w").frame_id == 0x100
    assert veh.find_message(0x220, "w").name == "ESP12"
    assert veh.find_message(0x18F0A0B0, "w").name == "ExtInertial"
    assert len(veh.messages()) == 5 + 2
    with pytest.raises(SignalError) as info:
        veh.find_message("Nope", "car.toml: [speed] message")
    msg = str(info.value)
    assert msg.startswith("car.toml: [speed] message: message 'Nope' is not defined in ")
    assert msg.endswith("small.dbc, hyundai_can.dbc")
    with pytest.raises(SignalError, match="message '0x7FF' is not defined"):
        veh.find_message(0x7FF, "w")


def test_find_signal_names_the_message(small_dbc: Path) -> None:
    msg = dbc.load_file(small_dbc, []).get_message_by_name("Inertial")
    assert dbc.find_signal(msg, "AccelBE", "w").scale == -0.02
    with pytest.raises(SignalError) as info:
        dbc.find_signal(msg, "Nope", "car.toml: [accel] signal")
    assert str(info.value).startswith("car.toml: [accel] signal: signal 'Nope' is not in message Inertial")


def test_output_dbc_is_shipped_and_strict() -> None:
    out = load_output_db()
    slope = out.get_message_by_name("ROAD_SLOPE")
    assert slope.frame_id == 0x3F0 and slope.length == 8
    assert dbc.cycle_time_s(slope, shipped_dbc_path()) == pytest.approx(0.010)


def test_broken_configured_block_names_both_failures(tmp_path: Path, small_dbc: Path) -> None:
    path = tmp_path / "bad_block.dbc"
    counter = ' SG_ Counter : 59|4@0+ (1,0) [0|15] "" GW'
    path.write_text(small_dbc.read_text().replace(counter, counter + "\n SG_ Bad : x|y@z"))
    with pytest.raises(DbcError) as info:
        dbc.load_file(path, ["Speedo"])
    msg = str(info.value)
    assert "\n" not in msg and "cantools rejected the file" in msg and "and also the blocks of Speedo" in msg
    db = dbc.load_file(path, ["Inertial"])  # the damage is in another message: the fallback works
    assert [m.name for m in db.messages] == ["Inertial"]


def test_fallback_keeps_network_attributes_and_drops_other_messages_statements(broken_dbc: Path) -> None:
    text = broken_dbc.read_text() + 'BA_DEF_ "BusType" STRING ;\nBA_ "BusType" "CAN FD";\n'
    text += 'BA_ "GenMsgCycleTime" BO_ 513 100;\nVAL_ 513 Furlongs 0 "Zero" ;\nCM_ BO_ 513 "odd one";\n'
    broken_dbc.write_text(text)
    db = dbc.load_file(broken_dbc, ["Inertial"])
    assert [m.name for m in db.messages] == ["Inertial"]
    assert db.dbc is not None and "BusType" in db.dbc.attributes


_JUNK = ['CM_ 145 "a comment without its BO_";', "BO_ 99 2bad: 8 X", "garbage !!",
         'CM_ BO_ 999 "unterminated', '"', 'SG_ lone : 1|2@1+ (1,0) [0|1] "" X', "\x00\xff",
         'VAL_TABLE_ T 0 "a" ;', "BA_DEF_ BO_ 7;",
         'CM_ SG_ 304 "no signal name";', "}", "BO_"]


@pytest.mark.parametrize("name", ["toyota_new_mc_pt_generated.dbc", "hyundai_can.dbc"])
def test_damaged_real_dbc_loads_or_gives_one_line_dbc_error(dbc_dir: Path, tmp_path: Path, name: str) -> None:
    lines = (dbc_dir / name).read_text(encoding="utf-8", errors="replace").splitlines()
    needed = NEEDED[name]
    outcomes: Counter[str] = Counter()
    for seed in range(60):
        rng = random.Random(seed)
        damaged = list(lines)
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(damaged))
            cut = damaged[rng.randrange(len(damaged))][: rng.randint(0, 30)]  # a line cut short
            junk = rng.choice(_JUNK) if rng.random() < 0.7 else cut
            if rng.random() < 0.5:
                damaged.insert(i, junk)
            else:
                damaged[i] = junk
        path = tmp_path / name
        path.write_text("\n".join(damaged), encoding="utf-8")
        try:
            db = dbc.load_file(path, needed)
        except DbcError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc)
            outcomes["error"] += 1
        else:
            outcomes["loaded"] += 1 if {m.name for m in db.messages} >= set(needed) else 0
    assert outcomes["loaded"] > 30  # most damage is elsewhere in the file: the configured blocks still load


# --- how the file is read: only a regular file under the size limit; newlines and encodings as text mode ---

def _node(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"node-{kind}.dbc"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "directory":
        path.mkdir()
    elif kind == "symlink loop":
        path.symlink_to(path)
    elif kind == "oversized":
        with path.open("wb") as fh:
            fh.truncate(MAX_FILE_BYTES + 1)
    else:
        path = Path(kind)
        if not path.exists():
            pytest.skip(f"{kind} is absent")
    return path


@pytest.mark.parametrize("kind", ["fifo", "directory", "symlink loop", "oversized", "/dev/zero",
                                  "/dev/urandom", "/dev/null"])
def test_only_a_regular_file_under_the_limit_is_read(tmp_path: Path, kind: str) -> None:
    path = _node(tmp_path, kind)
    with pytest.raises(DbcError) as info:
        dbc.load_vehicle([path], ["Speedo"])
    msg = str(info.value)
    assert msg.startswith(f"{path}: cannot read DBC file: ") and "\n" not in msg


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
@pytest.mark.parametrize("bom", ["", "\ufeff"])
def test_newlines_and_bom_load_the_same_database(tmp_path: Path, small_dbc: Path, newline: str,
                                                  bom: str) -> None:
    path = tmp_path / "variant.dbc"
    path.write_bytes((bom + small_dbc.read_text().replace("\n", newline)).encode())
    want = dbc.load_file(small_dbc, ["Speedo"])
    got = dbc.load_file(path, ["Speedo"])
    assert [(m.name, m.frame_id, [s.name for s in m.signals]) for m in got.messages] == [
        (m.name, m.frame_id, [s.name for s in m.signals]) for m in want.messages]
# --- cycle times: a DBC's GenMsgCycleTime outside the range of a period is ignored, with one warning -------

_EDGE_MS = sorted({*(f(edge) for edge in (MIN_INPUT_PERIOD_MS, MAX_INPUT_PERIOD_MS)
                     for f in (lambda e: math.nextafter(e, -math.inf), lambda e: e,
                               lambda e: math.nextafter(e, math.inf), lambda e: e / 2, lambda e: e * 2)),
                   -1e9, -5.0, -0.0, 0.0, 1e-300, 5e-324, 20.0, 1e9, 1e300})


def _with_cycle_times(path: Path, example: Path, text: str, definition: str = "INT 0 10000") -> Path:
    """The example vehicle's DBC with its GenMsgCycleTime lines replaced by ``text``."""
    lines = [ln for ln in example.read_text().splitlines() if not ln.startswith('BA_ "GenMsgCycleTime"')]
    out = "\n".join(lines).replace('BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;',
                                   f'BA_DEF_ BO_ "GenMsgCycleTime" {definition};')
    path.write_text(out + "\n" + text)
    return path


def _cycle_warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if "GenMsgCycleTime" in r.getMessage()]


@pytest.mark.parametrize(("kind", "ms"), [("FLOAT", ms) for ms in _EDGE_MS]
                         + [("INT", ms) for ms in _EDGE_MS if ms.is_integer()])
def test_a_cycle_time_is_a_period_or_ignored_with_a_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                                            kind: str, ms: float) -> None:
    shown = str(int(ms)) if kind == "INT" else repr(ms)
    path = _with_cycle_times(tmp_path / "cyc.dbc", resources.dbc_path(resources.EXAMPLE_DBC),
                             f'BA_ "GenMsgCycleTime" BO_ 420 {shown};\n', f"{kind} -1e400 1e400")
    msg = dbc.load_file(path, []).get_message_by_name("WheelSpeeds")
    with caplog.at_level(logging.WARNING, logger="slope_daemon.canio.dbc"):
        got = dbc.cycle_time_s(msg, path)
    if MIN_INPUT_PERIOD_MS <= ms <= MAX_INPUT_PERIOD_MS:
        assert got == pytest.approx(ms / 1000.0, rel=1e-12) and not _cycle_warnings(caplog)
    else:  # 0 included: an explicit 0 on a periodic input is nonsense too (cantools reads it as "none")
        assert got is None
        (warning,) = _cycle_warnings(caplog)
        assert str(path) in warning and "WheelSpeeds (0x1A4)" in warning and "learned" in warning


def test_no_cycle_time_or_a_default_of_0_is_learned_silently(tmp_path: Path,
                                                             caplog: pytest.LogCaptureFixture) -> None:
    example = resources.dbc_path(resources.EXAMPLE_DBC)
    for text, expect in (("", None), ('BA_DEF_DEF_ "GenMsgCycleTime" 0;\n', None)):
        path = _with_cycle_times(tmp_path / "none.dbc", example, text)
        msg = dbc.load_file(path, []).get_message_by_name("WheelSpeeds")
        with caplog.at_level(logging.WARNING, logger="slope_daemon.canio.dbc"):
            assert dbc.cycle_time_s(msg, path) is expect
        assert not _cycle_warnings(caplog)
    path = _with_cycle_times(tmp_path / "default.dbc", example,  # a nonsense default is nonsense
                             'BA_DEF_DEF_ "GenMsgCycleTime" -5;\n', "INT -10 10")
    with caplog.at_level(logging.WARNING, logger="slope_daemon.canio.dbc"):
        assert dbc.cycle_time_s(dbc.load_file(path, []).get_message_by_name("Accelerometer"), path) is None
    assert len(_cycle_warnings(caplog)) == 1


@pytest.mark.parametrize("ms", [-5, 0, 1_000_000_000])
def test_a_nonsense_cycle_time_is_warned_once_and_the_period_learned(
        tmp_path: Path, ms: int, caplog: pytest.LogCaptureFixture) -> None:
    """Both inputs in one message: one warning at start-up; the replay is the one of a DBC without cycle
    times (the periods are learned), not 100 % input_timeout."""
    example = resources.dbc_path(resources.EXAMPLE_DBC)
    lines = "".join(f'BA_ "GenMsgCycleTime" BO_ {fid} {ms};\n' for fid in (420, 304))
    nonsense = _with_cycle_times(tmp_path / "nonsense.dbc", example, lines, "INT -2000000000 2000000000")
    learned = _with_cycle_times(tmp_path / "learned.dbc", example, "")
    shared: dict[str, dict[str, object]] = {
        "speed": {"message": "Accelerometer", "signal": "LongAccel", "unit": "m/s", "min": -50.0},
        "accel": {"message": "Accelerometer", "signal": "LongAccel"}}
    cfg = load_config(None, overrides={"dbc": {"files": [str(nonsense)]}, **shared})
    with caplog.at_level(logging.WARNING, logger="slope_daemon.canio.dbc"):
        decoder = build_decoder(cfg, dbc.load_vehicle(cfg.dbc_files, ["Accelerometer"]))
    assert len(_cycle_warnings(caplog)) == 1 and decoder.period_s(Kind.SPEED) is None
    log = tmp_path / "drive.log"
    write_candump(simulate("uphill", 3).frames[:4000], log, "can0")
    csv: dict[Path, str] = {}
    for path in (nonsense, learned):
        out = io.StringIO()
        run_replay(load_config(None, overrides={"dbc": {"files": [str(path)]}}), log, out)
        csv[path] = out.getvalue()
    assert csv[nonsense] == csv[learned]
    statuses = Counter(row.split(",")[4] for row in csv[nonsense].splitlines()[1:])
    assert statuses["valid"] > 0.5 * statuses.total(), statuses


# --- ambiguity: a configured message defined differently in two places is an error naming both ------------


def _db_text(messages: list[cantools.database.can.Message]) -> str:
    return cantools.database.can.Database(messages=messages).as_dbc_string()


def _message(frame_id: int, name: str, extra_bits: int) -> cantools.database.can.Message:
    sig = cantools.database.can.Signal
    return cantools.database.can.Message(frame_id, name, 8, [
        sig("Speed", 0, 16, unit="km/h"), sig("Accel", 16, 16, is_signed=True, unit="m/s^2"),
        sig("Extra", 32, extra_bits)])


@pytest.mark.parametrize("seed", range(16))
def test_a_configured_message_defined_twice_differently_is_a_dbc_error(tmp_path: Path, seed: int) -> None:
    rng = random.Random(seed)
    fid, extra = rng.randrange(0x800), rng.randint(1, 16)
    base = _message(fid, "Speedo", extra)
    variants = {  # how the second definition differs (or does not)
        "other id": _message((fid + rng.randrange(1, 0x800)) % 0x800, "Speedo", extra),
        "other length": cantools.database.can.Message(fid, "Speedo", 6, base.signals[:2]),
        "other signal": _message(fid, "Speedo", rng.choice([n for n in range(1, 17) if n != extra])),
        "same": _message(fid, "Speedo", extra),
    }
    for how, second in variants.items():
        for same_file in (False, True):
            first = tmp_path / f"a{seed}.dbc"
            if same_file:
                first.write_text(_db_text([base, second]))
                paths = [first]
            else:
                first.write_text(_db_text([base]))
                (other := tmp_path / f"b{seed}.dbc").write_text(_db_text([second]))
                paths = [first, other]
            vehicle = dbc.load_vehicle(paths, ["Speedo", fid])
            for ref in ("Speedo", fid):
                if how == "same" or (how == "other id" and ref == fid):
                    assert vehicle.find_message(ref, "w").frame_id == fid  # one definition: not ambiguous
                    continue
                with pytest.raises(DbcError) as info:
                    vehicle.find_message(ref, "car.toml: [speed] message")
                msg = str(info.value)
                assert msg.startswith("car.toml: [speed] message: message ") and "is ambiguous" in msg
                assert f"Speedo (frame 0x{fid:X}) in {first}" in msg and "\n" not in msg, msg
                assert f"Speedo (frame 0x{second.frame_id:X}) in {paths[-1]}" in msg, msg
                assert DbcError(msg).exit_code == 4


def test_an_ambiguous_configured_message_ends_the_command_with_exit_4(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    example = resources.dbc_path(resources.EXAMPLE_DBC)
    copy = tmp_path / "copy.dbc"
    copy.write_text(example.read_text().replace("BO_ 420 WheelSpeeds: 8", "BO_ 421 WheelSpeeds: 8"))
    log = tmp_path / "one.log"
    log.write_text("(0.000000) can0 1A4#0000000000000000\n")
    assert main(["check", str(log), "--dbc", str(example), "--dbc", str(copy)]) == 4
    err = capsys.readouterr().err
    assert "[speed] message: message 'WheelSpeeds' is ambiguous" in err and str(copy) in err
    assert main(["check", str(log), "--dbc", str(example), "--dbc", str(example)]) == 0  # the same file twice


def test_a_message_defined_alike_in_a_classic_and_an_fd_file_is_not_ambiguous(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A maker's classic-CAN and CAN FD files that differ only in ``VFrameFormat``: the FD flag does not
    change how a frame decodes (its length does), so the two definitions agree."""
    example = resources.dbc_path(resources.EXAMPLE_DBC)
    text = example.read_text()
    ids = re.findall(r"^BO_ (\d+) ", text, re.MULTILINE)
    formats = ["StandardCAN", "ExtendedCAN", "reserved", "J1939PG", *["reserved"] * 10, "StandardCAN_FD",
               "ExtendedCAN_FD"]
    fd = tmp_path / "fd.dbc"
    fd.write_text(text + '\nBA_DEF_ BO_ "VFrameFormat" ENUM ' + ",".join(f'"{f}"' for f in formats) + ";\n"
                  + "".join(f'BA_ "VFrameFormat" BO_ {fid} 14;\n' for fid in ids))
    vehicle = dbc.load_vehicle([example, fd], ["WheelSpeeds"])
    assert [m.is_fd for _p, db in vehicle.databases for m in db.messages if m.name == "WheelSpeeds"] == [
        False, True]
    assert vehicle.find_message("WheelSpeeds", "w").name == "WheelSpeeds"
    log = tmp_path / "one.log"
    log.write_text("(0.000000) can0 1A4#0000000000000000\n")
    assert main(["check", str(log), "--dbc", str(fd), "--dbc", str(example)]) == 0, capsys.readouterr().err
