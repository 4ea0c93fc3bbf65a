"""logs.py: candump, SavvyCAN/GVRET CSV, python-can formats; damaged logs skipped and counted, or refused."""

from __future__ import annotations

import contextlib
import itertools
import os
import random
import subprocess
import sys
import threading
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slope_daemon.canio.logs import ReadStats, read_log, sniff
from slope_daemon.errors import LogError

KONA_CSV = "230112-7-2019-pcan-ccan-power-off-on-ready-off.csv"
KONA_CANDUMP = "DERIVED_kona_ev_2019_parked.candump.log"


def _read(path: Path, channel: str | None = None) -> tuple[list[can.Message], ReadStats]:
    stats = ReadStats()
    return list(read_log(path, stats, channel)), stats


def _key(m: can.Message) -> tuple[float, int, bool, bytes, str]:
    return (round(m.timestamp, 6), m.arbitration_id, m.is_extended_id, bytes(m.data), str(m.channel))


# --- the real Kona EV log in both formats ---------------------------------------------------------------


def test_kona_gvret_csv_and_candump_hold_the_same_frames(logs_dir: Path) -> None:
    assert sniff(logs_dir / KONA_CSV) == "gvret"
    assert sniff(logs_dir / KONA_CANDUMP) == "candump"
    csv, csv_stats = _read(logs_dir / KONA_CSV)
    dump, dump_stats = _read(logs_dir / KONA_CANDUMP)
    assert csv_stats.skipped_lines == 0 and dump_stats.skipped_lines == 0
    assert csv_stats.channels == dump_stats.channels == {"can0", "can1"}
    assert len(csv) == len(dump) == csv_stats.frames > 30_000
    assert [_key(m) for m in csv] == [_key(m) for m in dump]
    first = csv[0]  # 1953613500,00000109,false,0,8,00,01,00,FF,FF,FF,0F,3D
    assert _key(first) == (1953.6135, 0x109, False, bytes.fromhex("000100FFFFFF0F3D"), "can0")
    duration = csv[-1].timestamp - csv[0].timestamp
    assert 10.0 < duration < 11.5  # microsecond timestamps: 10.8 s


def test_kona_esp12_is_on_both_buses(logs_dir: Path) -> None:
    for channel in ("can0", "can1"):
        frames, stats = _read(logs_dir / KONA_CSV, channel)
        assert {str(m.channel) for m in frames} == {channel}
        esp12 = [m for m in frames if m.arbitration_id == 0x220]
        assert 600 < len(esp12) < 800  # 100 Hz while powered: about 6.8 of the 10.8 s
        assert all(len(m.data) == 8 for m in esp12)
        assert stats.frames == len(frames)


# --- candump ----------------------------------------------------------------------------------------------


def test_candump_frame_kinds(tmp_path: Path) -> None:
    path = tmp_path / "kinds.log"
    path.write_text(
        "(1.000000) can0 123#DEADBEEF\n"
        "(1.010000) can1 18F0A0B0#0102\n"  # 8 hex digits: extended
        "(1.020000) can0 0E5##1" + "00" * 32 + "\n"  # CAN FD, flags 1 = bit rate switch
        "(1.030000) can0 123#R\n"  # remote
        "(1.040000) can0 20000004#0004000000000000\n"  # error frame (controller problem)
        "(1.050000) vcan0 7FF#\n"  # empty payload
        "  (1.060000)   can0   124#00 T\n"  # leading spaces, direction flag
    )
    msgs, stats = _read(path)
    assert stats.skipped_lines == 0 and stats.frames == 7
    std, ext, fd, rtr, err, empty, spaced = msgs
    assert (std.arbitration_id, bytes(std.data), std.is_extended_id) == (0x123, b"\xde\xad\xbe\xef", False)
    assert ext.is_extended_id and ext.arbitration_id == 0x18F0A0B0 and ext.channel == "can1"
    assert fd.is_fd and fd.bitrate_switch and len(fd.data) == 32
    assert rtr.is_remote_frame and not rtr.data
    assert err.is_error_frame and err.arbitration_id == 0x4
    assert empty.channel == "vcan0" and not empty.data
    assert spaced.arbitration_id == 0x124 and spaced.timestamp == 1.06


def test_damaged_candump_lines_are_skipped_and_counted(tmp_path: Path) -> None:
    good = [f"({1 + i * 0.01:.6f}) can0 220#{i:02X}00000000000000" for i in range(50)]
    lines = list(good)
    lines.insert(10, "garbage from the logger")
    lines.insert(20, "\x00\x00\xff\xfe binary junk")
    lines.insert(30, "(1.3) can0 220#ABC")  # odd number of hex digits
    lines.insert(31, "(1.3) can0 220#" + "00" * 9)  # 9 bytes on a classic frame
    lines.insert(32, "(1.3) can0 ZZZ#00")
    lines.insert(33, "(1.3) can0 220##1" + "00" * 9)  # 9 is not an FD length
    lines.insert(34, "")  # blank lines are not damage
    lines.insert(35, "(1.3) can0 220#ZZ")  # not hex
    lines.insert(36, "(1.3) can0 220##Z00")  # FD flags not hex
    lines.insert(37, "(1.3) can0 12345#00")  # 5 digits: neither an 11-bit nor a 29-bit id
    path = tmp_path / "damaged.log"
    path.write_bytes(("\n".join(lines) + "\n(2.000000) can0 220#0011").encode("utf-8", "surrogateescape")
                     [:-1])  # truncated last line: an odd number of hex digits
    msgs, stats = _read(path)
    assert [m.data[0] for m in msgs] == list(range(50))
    assert stats.skipped_lines == 10 and stats.first_bad_line == 11
    assert stats.summary() == "50 frames, 10 unreadable lines skipped (first at line 11)"


def test_unknown_ids_are_frames_too(tmp_path: Path) -> None:
    path = tmp_path / "ids.log"
    path.write_text("".join(f"({i}.0) can0 {i:03X}#00\n" for i in range(1, 40)))
    msgs, stats = _read(path)
    assert len(msgs) == 39 and stats.skipped_lines == 0  # what to do with them is the pipeline's business


# --- GVRET / SavvyCAN CSV ----------------------------------------------------------------------------------


def test_gvret_with_bom_extended_and_damage(tmp_path: Path) -> None:
    path = tmp_path / "savvy.csv"
    path.write_text(
        "\ufeffTime Stamp,ID,Extended,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8\n"
        "1000000,00000220,false,0,8,01,02,03,04,05,06,07,08\n"
        "1010000,18F0A0B0,true,1,2,AA,BB,,,,,,\n"
        "1020000,00000220,false,0,8,01,02,03\n"  # fewer bytes than LEN
        "1030000,00000220,false,0,9,01,02,03,04,05,06,07,08,09\n"  # LEN 9
        "not,a,row\n"
        "1040000,0000XYZ0,false,0,1,00,,,,,,,\n"
        "1050000,00000220,false,0,0,,,,,,,,\n"
        + "9" * 400 + ",00000220,false,0,0,,,,,,,,\n"  # a timestamp beyond a float
        "1070000,FFFFFFFFFF,true,0,0,,,,,,,,\n"  # an id beyond 29 bits
        "1080000,00000800,false,0,0,,,,,,,,\n"  # an 11-bit frame with a 12-bit id
        "1090000,00000220,false,0,1,100,,,,,,,\n"  # a byte beyond 0xFF
        "1060000,00000220,false,0,8,01,02", encoding="utf-8")  # truncated last line
    assert sniff(path) == "gvret"
    msgs, stats = _read(path)
    assert [(m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data), m.channel) for m in msgs] == [
        (1.0, 0x220, False, bytes(range(1, 9)), "can0"),
        (1.01, 0x18F0A0B0, True, b"\xaa\xbb", "can1"),
        (1.05, 0x220, False, b"", "can0"),
    ]
    assert stats.skipped_lines == 9 and stats.first_bad_line == 4


# --- python-can formats (written by python-can here) --------------------------------------------------------


def _sample_messages() -> list[can.Message]:
    rng = random.Random(42)
    out = [can.Message(timestamp=100.0 + i * 0.01, arbitration_id=0x220, data=rng.randbytes(8), channel=i % 2)
           for i in range(40)]
    out.append(can.Message(timestamp=100.5, arbitration_id=0x18F0A0B0, is_extended_id=True, data=b"\x01\x02",
                           channel=0))
    out.append(can.Message(timestamp=100.6, arbitration_id=0x0E5, is_fd=True, bitrate_switch=True,
                           data=rng.randbytes(32), channel=0))
    return out


@pytest.mark.parametrize("ext", ["asc", "blf"])
def test_python_can_formats(tmp_path: Path, ext: str) -> None:
    path = tmp_path / f"drive.{ext}"
    sent = _sample_messages()
    with can.Logger(str(path)) as writer:
        for m in sent:
            writer.on_message_received(m)
    assert sniff(path) == "python-can"
    msgs, stats = _read(path)
    assert stats.error is None and stats.channels == {"can0", "can1"}
    assert [(m.arbitration_id, m.is_extended_id, m.is_fd, bytes(m.data)) for m in msgs] == [
        (m.arbitration_id, m.is_extended_id, m.is_fd, bytes(m.data)) for m in sent]
    gaps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(msgs)]
    want = [b.timestamp - a.timestamp for a, b in itertools.pairwise(sent)]
    assert gaps == pytest.approx(want, abs=1e-5)
    can1, _ = _read(path, "can1")
    assert len(can1) == 20 and {m.channel for m in can1} == {"can1"}
    assert len(_read(path, "1")[0]) == 20  # python-can's own channel number works too


def test_damaged_asc_lines_are_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "drive.asc"
    with can.Logger(str(path)) as writer:
        for m in _sample_messages()[:20]:
            writer.on_message_received(m)
    lines = path.read_text().splitlines()
    first_frame = next(i for i, ln in enumerate(lines) if " Rx " in ln)
    lines.insert(first_frame + 5, " 0.055000 1  XYZ             Rx   d 8 zz 01 02 03 04 05 06 07")
    lines.insert(first_frame + 9, " 0.085000 1  220             Rx   d 8 01 0G 03 04 05 06 07 08")
    lines.insert(first_frame + 12, " 0.095000 1  220             Rx   d")
    lines.insert(first_frame + 14, "some logger comment")  # python-can skips what is not a frame line
    path.write_text("\n".join(lines) + "\n" + lines[first_frame + 15][:18])  # a truncated last line
    msgs, stats = _read(path)
    assert [bytes(m.data) for m in msgs] == [bytes(m.data) for m in _sample_messages()[:20]]
    assert stats.error is None and stats.skipped_lines >= 3
    assert stats.summary() == f"20 frames, {stats.skipped_lines} unreadable lines skipped"


@pytest.mark.parametrize("keep", [0, 10, 100, 143])
def test_truncated_blf_header_is_a_one_line_error(tmp_path: Path, keep: int) -> None:
    path = tmp_path / "drive.blf"
    with can.Logger(str(path)) as writer:
        for m in _sample_messages():
            writer.on_message_received(m)
    path.write_bytes(path.read_bytes()[:keep])
    with pytest.raises(LogError) as info:
        _read(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_truncated_blf_body_never_raises_anything_else(tmp_path: Path) -> None:
    path = tmp_path / "drive.blf"
    with can.Logger(str(path)) as writer:
        for m in _sample_messages():
            writer.on_message_received(m)
    whole = path.read_bytes()
    for cut in [*range(144, len(whole), 7), len(whole) - 1]:
        path.write_bytes(whole[:cut])
        try:
            msgs, stats = _read(path)
        except LogError as exc:
            assert "\n" not in str(exc)
        else:
            assert len(msgs) <= 42  # a cut file (even one cut in its last padding) says so, and where
            assert stats.error is not None and "truncated BLF" in stats.error
            assert f"after {len(msgs)} frames, at byte {cut}" in stats.error
            assert "read stopped early" in stats.summary()
    path.write_bytes(whole)
    msgs, stats = _read(path)
    assert len(msgs) == 42 and stats.error is None


# --- wrong extension, unknown formats, missing files -------------------------------------------------------


@pytest.mark.parametrize("name", ["kona.asc", "kona.csv", "kona.txt", "kona.blf", "kona"])
def test_content_wins_over_a_wrong_extension(logs_dir: Path, tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    path.write_bytes((logs_dir / KONA_CANDUMP).read_bytes()[:200_000])
    msgs, stats = _read(path)
    assert stats.frames == len(msgs) > 1000 and stats.skipped_lines <= 1  # the cut may leave a half line


def test_gvret_with_log_extension(logs_dir: Path, tmp_path: Path) -> None:
    path = tmp_path / "savvy.log"
    path.write_bytes((logs_dir / KONA_CSV).read_bytes()[:100_000])
    assert sniff(path) == "gvret"
    assert _read(path)[1].frames > 1000


def test_wrong_binary_content_is_refused(tmp_path: Path) -> None:
    asc = tmp_path / "real.asc"
    with can.Logger(str(asc)) as writer:
        for m in _sample_messages()[:5]:
            writer.on_message_received(m)
    fake_blf = tmp_path / "fake.blf"
    fake_blf.write_bytes(asc.read_bytes())  # an ASC text file named .blf
    with pytest.raises(LogError, match="not a BLF file"):
        _read(fake_blf)
    blf = tmp_path / "real.blf"
    with can.Logger(str(blf)) as writer:
        for m in _sample_messages()[:5]:
            writer.on_message_received(m)
    as_log = tmp_path / "binary.log"  # a BLF file named .log: read as text, no frames, no traceback
    as_log.write_bytes(blf.read_bytes())
    try:
        msgs, _stats = _read(as_log)
    except LogError as exc:
        assert "\n" not in str(exc)
    else:
        assert msgs == []


@pytest.mark.parametrize(("name", "content"), [
    ("notes.xyz", b"hello\n"),
    ("empty.json", b""),
    ("random.trc", bytes(random.Random(3).randbytes(500))),
])
def test_unreadable_formats_give_one_line_log_error(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(LogError) as info:
        _read(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such log file"):
        _read(tmp_path / "nope.log")
    with pytest.raises(LogError, match="cannot read log file"):
        _read(tmp_path)


def test_empty_candump_is_no_frames(tmp_path: Path) -> None:
    path = tmp_path / "empty.log"
    path.write_text("")
    assert _read(path)[0] == []


def test_reading_is_lazy_and_constant_memory(tmp_path: Path) -> None:
    path = tmp_path / "big.log"
    with path.open("w") as fh:
        for i in range(30_000):
            fh.write(f"({i * 0.001:.6f}) can0 220#{i & 0xFF:02X}00000000000000\n")
    stats = ReadStats()
    tracemalloc.start()
    try:
        count = 0
        for _msg in read_log(path, stats):
            count += 1
        _current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count == 30_000 and stats.frames == 30_000
    assert peak < 200_000  # bytes: a few frames and a line buffer, not the 1.1 MB file


# --- property: damaged text logs never raise anything but LogError; every line is a frame or counted -------

_CANDUMP_LINES = [f"({1000 + i * 0.01:.6f}) can{i % 2} {0x220 + i % 3:03X}#{i:02X}{'00' * 7}"
                  for i in range(30)]
_GVRET_LINES = ["Time Stamp,ID,Extended,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8"] + [
    f"{1_000_000 + i * 10_000},{0x220 + i % 3:08X},false,{i % 2},8,{i:02X},00,00,00,00,00,00,00"
    for i in range(30)]
_JUNK = st.one_of(st.text(max_size=40), st.sampled_from([
    "(1e999) can0 220#00", "(" + "9" * 400 + ") can0 220#00", "9" * 400 + ",00000220,false,0,0",
    "1000,FFFFFFFFFFFFFFFFFFFF,false,0,0", "1000,220,true,0,-1", "1000,220,false,0,1,100",
    "(1.0) can0 220##Z00", "(1.0) can0 220##", "(1.0) can0 123#R8", "\x00\x01\x02", "Time Stamp,ID"]))


@settings(derandomize=True, max_examples=300, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fmt=st.sampled_from(["candump", "gvret"]),
       edits=st.lists(st.tuples(st.integers(0, 40), st.sampled_from(["replace", "insert", "cut", "delete"]),
                                _JUNK), max_size=6),
       ext=st.sampled_from([".log", ".csv", ".asc", ".txt"]))
def test_fuzz_damaged_text_logs(tmp_path: Path, fmt: str, edits: list[tuple[int, str, str]],
                                ext: str) -> None:
    lines = list(_CANDUMP_LINES if fmt == "candump" else _GVRET_LINES)
    for pos, how, junk in edits:
        i = 1 + pos % (len(lines) - 1) if len(lines) > 1 else 0  # keep the first line (the format sniffed)
        if how == "replace" and lines:
            lines[i % len(lines)] = junk
        elif how == "insert":
            lines.insert(i, junk)
        elif how == "cut" and lines:
            lines[-1] = lines[-1][: pos % (len(lines[-1]) + 1)]
        elif how == "delete" and len(lines) > 2:
            del lines[i % len(lines)]
    path = tmp_path / f"fuzz{ext}"
    path.write_text("\n".join(lines), encoding="utf-8", errors="surrogateescape")
    try:
        msgs, stats = _read(path)
    except LogError as exc:
        assert "\n" not in str(exc)
        return
    assert sniff(path) == fmt
    with path.open(encoding="utf-8", errors="replace") as fh:  # the reader's own idea of a line
        body = list(fh)[1 if fmt == "gvret" else 0:]
    assert stats.frames + stats.skipped_lines == sum(1 for ln in body if ln.strip())
    assert len(msgs) == stats.frames
    for m in msgs:
        assert 0 <= m.arbitration_id <= 0x1FFFFFFF and len(m.data) <= 64
        assert isinstance(m.timestamp, float)


def test_gvret_with_a_dir_column_is_read_by_header_names(tmp_path: Path) -> None:
    """Newer SavvyCAN files have ``Time Stamp,ID,Extended,Dir,Bus,LEN,D1..D8``."""
    path = tmp_path / "new.csv"
    path.write_text("Time Stamp,ID,Extended,Dir,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8\n"
                    "166064000,000001A4,false,Rx,0,8,FE,01,02,03,04,05,06,07\n"
                    "166074000,00000130,false,Rx,1,2,0A,0B\n")
    stats = ReadStats()
    msgs = list(read_log(path, stats))
    assert [(m.arbitration_id, m.channel, bytes(m.data)) for m in msgs] == [
        (0x1A4, "can0", bytes.fromhex("FE01020304050607")), (0x130, "can1", bytes.fromhex("0A0B"))]
    assert stats.skipped_lines == 0


def test_a_damaged_first_line_does_not_hide_a_candump_log(tmp_path: Path) -> None:
    path = tmp_path / "cut.log"
    path.write_text("0.123456) can0 13\n(1.000000) can0 130#0011\n(1.010000) can0 130#0022\n")
    stats = ReadStats()
    assert len(list(read_log(path, stats))) == 2
    assert stats.skipped_lines == 1


# --- streams: a FIFO or a pipe is opened and read once, every format it can be ----------------------------


def _write_python_can(path: Path, sent: list[can.Message]) -> None:
    with can.Logger(str(path)) as writer:
        for m in sent:
            writer.on_message_received(m)


def _write_gvret(path: Path, sent: list[can.Message]) -> None:
    rows = ["Time Stamp,ID,Extended,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8"]
    rows += [f"{round(m.timestamp * 1e6)},{m.arbitration_id:08X},{str(m.is_extended_id).lower()},"
             f"{m.channel},{len(m.data)}," + ",".join(f"{b:02X}" for b in m.data) for m in sent]
    path.write_text("\n".join(rows) + "\n")


WRITERS: dict[str, Callable[[Path, list[can.Message]], None]] = {
    "log": _write_python_can, "asc": _write_python_can, "blf": _write_python_can, "csv": _write_python_can,
    "trc": _write_python_can, "gvret.csv": _write_gvret,
}


def _classic(n: int) -> list[can.Message]:
    """``n`` classic frames: enough of them that the head read for the sniff is only a part of the log."""
    rng = random.Random(n)
    return [can.Message(timestamp=100.0 + i * 0.01, arbitration_id=rng.choice((0x220, 0x3E9)),
                        data=rng.randbytes(8), channel=0) for i in range(n)]


def _through_fifo(path: Path, tmp_path: Path, name: str | None = None) -> tuple[list[can.Message], ReadStats]:
    """``path`` read through a FIFO (named ``name``, else like ``path``) fed by a writer thread."""
    fifo = tmp_path / (name or f"stream.{path.name.split('.', 1)[1]}")
    os.mkfifo(fifo)
    data = path.read_bytes()

    def feed() -> None:
        with contextlib.suppress(BrokenPipeError), fifo.open("wb") as fh:  # a refusing reader closes early
            fh.write(data)

    writer = threading.Thread(target=feed, daemon=True)
    writer.start()
    try:
        return _read(fifo)
    finally:
        writer.join(timeout=30)
        assert not writer.is_alive(), "the reader neither read the FIFO to its end nor closed it"


@pytest.mark.parametrize("n", [3, 200, 2000])
@pytest.mark.parametrize("fmt", WRITERS)
def test_a_fifo_reads_as_the_file_does(tmp_path: Path, fmt: str, n: int) -> None:
    path = tmp_path / f"drive.{fmt}"
    WRITERS[fmt](path, _classic(n))
    from_file, file_stats = _read(path)
    from_fifo, fifo_stats = _through_fifo(path, tmp_path)
    assert [_key(m) for m in from_fifo] == [_key(m) for m in from_file]
    assert len(from_file) == n and fifo_stats.summary() == file_stats.summary()


@pytest.mark.parametrize("ext", ["mf4", "db", "gz", "txt", ""])
def test_a_stream_of_a_format_that_needs_a_file_is_a_log_error(tmp_path: Path, ext: str) -> None:
    path = tmp_path / "drive.bin"
    path.write_bytes(b"MDF " + bytes(200) if ext == "mf4" else bytes(range(256)))
    with pytest.raises(LogError) as info:
        _through_fifo(path, tmp_path, f"stream.{ext}" if ext else "stream")
    assert "\n" not in str(info.value) and "stream" in str(info.value)


@pytest.mark.parametrize("command", ["replay", "check"])
@pytest.mark.parametrize("fmt", ["log", "gvret.csv"])
def test_stdin_as_a_pipe_reads_the_whole_log(tmp_path: Path, command: str, fmt: str) -> None:
    from slope_daemon.sim import simulate, write_candump
    path = tmp_path / f"drive.{fmt}"
    if fmt == "log":
        write_candump(simulate("grade-step", 3).frames[:3000], path, "can0")
    else:
        frames, _ = _read_candump_of_sim(tmp_path)
        _write_gvret(path, frames)
    script = str(Path(sys.executable).parent / "slope-daemon")

    def run(log_arg: str, stdin: bytes | None, out: str) -> subprocess.CompletedProcess[bytes]:
        args = [script, command, log_arg] + (["--out", str(tmp_path / out)] if command == "replay" else [])
        return subprocess.run(args, input=stdin, capture_output=True, timeout=120, check=False)

    from_file = run(str(path), None, "file.csv")
    piped = run("/dev/stdin", path.read_bytes(), "pipe.csv")
    assert from_file.returncode == piped.returncode == 0, piped.stderr.decode()
    assert b"Traceback" not in piped.stderr
    if command == "replay":
        assert (tmp_path / "pipe.csv").read_bytes() == (tmp_path / "file.csv").read_bytes()
        assert piped.stdout == from_file.stdout
    else:
        assert piped.stdout.replace(b"/dev/stdin", str(path).encode()) == from_file.stdout


def _read_candump_of_sim(tmp_path: Path) -> tuple[list[can.Message], ReadStats]:
    from slope_daemon.sim import simulate, write_candump
    path = tmp_path / "sim.log"
    write_candump(simulate("grade-step", 3).frames[:3000], path, "can0")
    return _read(path)


@pytest.mark.parametrize("length", [300, 64 * 1024, 64 * 1024 + 1, 1 << 20])
@pytest.mark.parametrize("fill", [b"\x00", b"a", b"(1.0) can0 "])
def test_an_overlong_line_is_skipped_and_counted(tmp_path: Path, length: int, fill: bytes) -> None:
    good = "(1.000000) can0 220#0102030405060708\n"
    junk = (fill * (length // len(fill) + 1))[:length]
    path = tmp_path / "drive.log"
    path.write_bytes((good * 30).encode() + junk + b"\n" + (good * 5).encode())
    msgs, stats = _read(path)
    assert len(msgs) == 35 and stats.skipped_lines == 1 and stats.first_bad_line == 31
