"""Damaged and mislabelled logs through the whole replay: ``run_replay`` and ``slope-daemon replay``.

The reader's own cases are in test_logs.py; here the question is what the *command* does: it either replays
(rows that cannot be read skipped and counted in the one summary line on stderr, exit 0) or fails with one
line ``slope-daemon: <file>: ...`` and the log-error exit code. Never a traceback, never another exception.
"""

from __future__ import annotations

import io
import random
import subprocess
import sys
from pathlib import Path

import can
import pytest

from slope_daemon.canio.logs import ReadStats, read_log
from slope_daemon.cli import main
from slope_daemon.config import load_config
from slope_daemon.errors import EXIT_CODES, LogError
from slope_daemon.sim import messages, simulate, write_candump
from slope_daemon.tools.replay import run_replay

LOG_ERROR = EXIT_CODES["LogError"]
FUZZ_LOGS = 40


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("damaged") / "drive.log"
    write_candump(simulate("grade-step", 2).frames[:2000], path, "can0")
    return path


def _msgs() -> list[can.Message]:
    return list(messages(simulate("grade-step", 2).frames[:500]))


def _asc(path: Path) -> Path:
    with can.Logger(str(path.with_suffix(".asc"))) as writer:
        for m in _msgs():
            writer.on_message_received(m)
    path.with_suffix(".asc").rename(path)
    return path


def _gvret(path: Path) -> Path:
    rows = ["Time Stamp,ID,Extended,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8"]
    for m in _msgs():
        data = ",".join(f"{b:02X}" for b in m.data)
        rows.append(f"{int(m.timestamp * 1e6)},{m.arbitration_id:08X},false,0,{len(m.data)},{data}")
    path.write_text("\n".join(rows) + "\n")
    return path


def _cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(args)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


def _one_line_failure(code: int, err: str, path: Path) -> None:
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("slope-daemon:")]
    assert code == LOG_ERROR and len(lines) == 1 and str(path) in lines[0], err


def _damage(drive: Path, tmp_path: Path, kind: str) -> tuple[Path, int]:
    """A damaged copy of ``drive`` and the number of unreadable lines it has."""
    lines = drive.read_text().splitlines()
    rng = random.Random(kind)
    out = tmp_path / f"{kind}.log"
    if kind == "truncated-last-line":
        out.write_text("\n".join(lines) + "\n" + lines[-1][: len(lines[-1]) // 2])
        return out, 1
    if kind == "garbage-lines":
        bad = ["garbage", "(1765000000.1) can0", "(x) can0 130#00", "(1.0) can0 130#0",
               "(1.0) can0 1FFFFFFFFF#00", "(1.0) can0 130#" + "00" * 9, "(1.0) can0 130##", "\x00\x01\x02"]
        for i, b in enumerate(bad):
            lines.insert(50 + 100 * i, b)
        out.write_text("\n".join(lines) + "\n")
        return out, len(bad)
    if kind == "unknown-ids":
        other = [f"({ln.split(')')[0][1:]}) can0 {rng.randrange(0x7FF):03X}#{rng.randbytes(8).hex()}"
                 for ln in lines[::3]]
        mixed = [x for i, ln in enumerate(lines) for x in ([ln, other[i // 3]] if i % 3 == 0 else [ln])]
        out.write_text("\n".join(mixed) + "\n")
        return out, 0
    if kind == "binary-junk":
        text = ("\n".join(lines) + "\n").encode()
        cut = text.index(b"\n", len(text) // 2) - 5  # inside a line: its two halves are unreadable too
        junk = rng.randbytes(3000).replace(b"\n", b"\x00").replace(b"\r", b"\x00") + b"\n"
        out.write_bytes(text[:cut] + b"\n" + junk + text[cut:])
        return out, 3  # the two halves of the line the junk cut, and the junk itself
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["truncated-last-line", "garbage-lines", "unknown-ids", "binary-junk"])
def test_damaged_lines_are_skipped_and_counted_in_one_summary_line(
        drive: Path, tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    path, bad = _damage(drive, tmp_path, kind)
    code, err = _cli(["replay", str(path), "--out", str(tmp_path / "o.csv")], capsys)
    assert code == 0, err
    summary = [ln for ln in err.splitlines() if ln.startswith("replay:")]
    assert len(summary) == 1, err
    if bad:
        assert f"{bad} unreadable lines skipped" in summary[0]
    else:
        assert "unreadable" not in summary[0]
    rows = (tmp_path / "o.csv").read_text().splitlines()
    assert len(rows) > 1000  # the readable part was replayed


@pytest.mark.parametrize("kind", ["asc-named-log", "candump-named-asc", "gvret-named-log", "empty-log",
                                  "binary-named-log", "text-named-blf"])
def test_wrong_extension_replays_or_fails_in_one_line(drive: Path, tmp_path: Path, kind: str,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    if kind == "asc-named-log":
        path = _asc(tmp_path / "drive.log")
    elif kind == "candump-named-asc":
        path = tmp_path / "drive.asc"
        path.write_bytes(drive.read_bytes())
    elif kind == "gvret-named-log":
        path = _gvret(tmp_path / "savvy.log")
    elif kind == "empty-log":
        path = tmp_path / "empty.log"
        path.write_bytes(b"")
    elif kind == "binary-named-log":
        path = tmp_path / "junk.log"
        path.write_bytes(random.Random(1).randbytes(20_000))
    else:
        path = tmp_path / "notes.blf"
        path.write_text("not a binary logging format\n")
    code, err = _cli(["replay", str(path), "--out", str(tmp_path / "o.csv")], capsys)
    if code == 0:
        assert len([ln for ln in err.splitlines() if ln.startswith("replay:")]) == 1, err
        assert kind in ("candump-named-asc", "gvret-named-log", "asc-named-log")
    else:
        _one_line_failure(code, err, path)
        assert kind in ("empty-log", "binary-named-log", "text-named-blf", "asc-named-log")


def test_randomly_corrupted_logs_never_raise_anything_but_a_log_error(drive: Path, tmp_path: Path) -> None:
    """FUZZ_LOGS seeded corruptions of a good log (flipped bytes, cut or doubled lines, inserted NULs, a cut
    file): the replay finishes with every line counted as a frame or a skipped line, or a one-line
    LogError."""
    whole = b"".join(drive.read_bytes().splitlines(keepends=True)[:600])
    cfg = load_config()
    finished = 0
    for seed in range(FUZZ_LOGS):
        rng = random.Random(seed)
        data = bytearray(whole[: rng.randrange(len(whole) // 4, len(whole))])
        for _ in range(rng.randrange(1, 40)):
            i = rng.randrange(len(data))
            op = rng.randrange(4)
            if op == 0:
                data[i] ^= 1 << rng.randrange(8)
            elif op == 1:
                data[i:i] = b"\x00"
            elif op == 2:
                j = data.find(b"\n", i)
                data[i:i] = data[i:j + 1] if j > 0 else b""
            else:
                del data[i:i + rng.randrange(1, 60)]
        path = tmp_path / f"fuzz{seed}.log"
        path.write_bytes(bytes(data))
        try:
            result = run_replay(cfg, path, io.StringIO())
        except LogError as exc:
            assert "\n" not in str(exc)
            continue
        finished += 1
        text = bytes(data).decode("utf-8", "replace").replace("\r\n", "\n").replace("\r", "\n")
        lines = [ln for ln in text.split("\n") if ln.strip()]
        assert result.read.frames + result.read.skipped_lines == len(lines)
        assert result.summary().count("\n") == 0
    assert finished > FUZZ_LOGS // 2


def test_reader_and_replay_agree_on_what_was_skipped(drive: Path, tmp_path: Path) -> None:
    path, bad = _damage(drive, tmp_path, "garbage-lines")
    stats = ReadStats()
    frames = sum(1 for _m in read_log(path, stats))
    result = run_replay(load_config(), path, io.StringIO())
    assert (result.read.frames, result.read.skipped_lines) == (frames, stats.skipped_lines) == (frames, bad)


@pytest.mark.parametrize("kind", ["truncated-last-line", "empty"])
def test_console_script_in_a_subprocess(drive: Path, tmp_path: Path, kind: str) -> None:
    """The installed ``slope-daemon`` command, as a user runs it: exit code and stderr only."""
    if kind == "empty":
        path = tmp_path / "empty.log"
        path.write_bytes(b"")
    else:
        path, _bad = _damage(drive, tmp_path, kind)
    proc = subprocess.run([sys.executable, "-m", "slope_daemon.cli", "replay", str(path), "--out",
                           str(tmp_path / "o.csv")], capture_output=True, text=True, timeout=120, check=False)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    if kind == "empty":
        assert proc.returncode == LOG_ERROR and len(lines) == 1 and lines[0].startswith("slope-daemon: ")
    else:
        assert proc.returncode == 0 and len(lines) == 1 and "1 unreadable lines skipped" in lines[0]


# --- a BLF cut or corrupted anywhere: the replay either fails in one line or says how far it got ---------

@pytest.fixture(scope="module")
def blf(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("blf") / "drive.blf"
    writer = can.BLFWriter(str(path), max_container_size=2048)  # many containers: damage lands mid-file
    for msg in _msgs():
        writer.on_message_received(msg)
    writer.stop()
    return path.read_bytes()


def _blf_cases(whole: bytes) -> dict[str, bytes]:
    rng = random.Random(13)
    cases = {f"cut-{n}": whole[:n] for n in sorted(rng.sample(range(145, len(whole)), 12))}
    for i in range(12):
        data = bytearray(whole)
        at = rng.randrange(144, len(whole) - 4)
        data[at:at + 4] = rng.randbytes(4)
        cases[f"corrupt-{i}-at-{at}"] = bytes(data)
    return cases


def test_a_damaged_blf_replay_says_where_it_stopped(blf: bytes, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    total = len(_msgs())
    for name, data in _blf_cases(blf).items():
        path = tmp_path / f"{name}.blf"
        path.write_bytes(data)
        code, err = _cli(["replay", str(path), "--out", str(tmp_path / f"{name}.csv")], capsys)
        if code != 0:
            _one_line_failure(code, err, path)
            continue
        stats = ReadStats()
        frames = sum(1 for _ in read_log(path, stats))
        assert "Traceback" not in err
        if name.startswith("cut") or frames < total:  # a reader that stops early says so, and how far it got
            assert stats.error is not None and f"after {frames} frames, at byte " in stats.error, name
            assert "read stopped early" in capsys.readouterr().out + err, name
