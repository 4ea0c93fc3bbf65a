"""dbc.py: every real DBC loads (whole, or the configured blocks when cantools rejects the file)."""

from __future__ import annotations

import logging
import os
import random
import re
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import cantools
import pytest

from slope_daemon.canio import dbc
from slope_daemon.canio.encode import load_output_db
from slope_daemon.errors import DbcError, SignalError
from slope_daemon.files import MAX_FILE_BYTES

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
    assert dbc.cycle_time_s(inertial) == pytest.approx(0.010)
    assert dbc.cycle_time_s(db.get_message_by_name("Speedo")) == pytest.approx(0.020)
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
    assert dbc.cycle_time_s(slope) == pytest.approx(0.010)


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
