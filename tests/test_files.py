"""Opening user files: config and DBC files only as regular files under the limit, checked before a byte is
read; streams read once, lines bounded. The kinds of node are generated, and every command-line case runs
in a subprocess under a timeout (a FIFO that hangs fails the test instead of the suite)."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import pytest

from slope_daemon.errors import ConfigError, DbcError
from slope_daemon.files import (
    MAX_FILE_BYTES,
    MAX_LINE_BYTES,
    BoundedText,
    Prefixed,
    bounded_lines,
    is_regular,
    read_regular,
    text_lines,
)
from slope_daemon.sim import simulate, write_candump

TIMEOUT_S = 60


def _fifo(tmp: Path) -> Path:
    os.mkfifo(tmp / "node.fifo")
    return tmp / "node.fifo"


def _directory(tmp: Path) -> Path:
    (tmp / "node.d").mkdir()
    return tmp / "node.d"


def _loop(tmp: Path) -> Path:
    (tmp / "loop.a").symlink_to(tmp / "loop.b")
    (tmp / "loop.b").symlink_to(tmp / "loop.a")
    return tmp / "loop.a"


def _oversized(tmp: Path) -> Path:
    path = tmp / "huge"
    with path.open("wb") as fh:  # sparse: no disk, no time
        fh.truncate(MAX_FILE_BYTES + 1)
    return path


def _missing(tmp: Path) -> Path:
    return tmp / "absent"


def _device(name: str) -> Callable[[Path], Path]:
    def make(_tmp: Path) -> Path:
        if not Path(name).exists():
            pytest.skip(f"{name} is absent")
        return Path(name)
    return make


# every kind of path that is not a readable regular file under the limit, and a word its message contains
BAD_NODES: dict[str, tuple[Callable[[Path], Path], str]] = {
    "fifo": (_fifo, "a FIFO, not a regular file"),
    "directory": (_directory, "a directory"),
    "symlink-loop": (_loop, "symbolic links"),
    "oversized": (_oversized, "larger than the limit of 64 MiB"),
    "missing": (_missing, "no such"),
    "dev-zero": (_device("/dev/zero"), "a character device"),
    "dev-urandom": (_device("/dev/urandom"), "a character device"),
    "dev-null": (_device("/dev/null"), "a character device"),
}
KINDS = {"config": (ConfigError, "config file", 3), "dbc": (DbcError, "DBC file", 4)}


@pytest.mark.parametrize("node", BAD_NODES)
@pytest.mark.parametrize("kind", KINDS)
def test_read_regular_refuses_every_other_node(tmp_path: Path, node: str, kind: str) -> None:
    make, needle = BAD_NODES[node]
    error, what, _code = KINDS[kind]
    path = make(tmp_path)
    with pytest.raises(error) as info:
        read_regular(path, what, error)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and needle in msg and what in msg and "\n" not in msg


@pytest.mark.parametrize("delta", [-2, -1, 0, 1, 2, 1000])
def test_the_size_limit_is_exact(tmp_path: Path, delta: int) -> None:
    limit = 4096
    path = tmp_path / "f"
    path.write_bytes(b"x" * (limit + delta))
    if delta <= 0:
        assert read_regular(path, "config file", ConfigError, limit) == b"x" * (limit + delta)
    else:
        with pytest.raises(ConfigError, match="larger than the limit"):
            read_regular(path, "config file", ConfigError, limit)


def test_regular_is_only_a_regular_file(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    assert is_regular(tmp_path / "f")
    assert not any(is_regular(make(tmp_path)) for name, (make, _) in BAD_NODES.items()
                   if name not in ("oversized", "dev-zero", "dev-urandom", "dev-null"))


@pytest.mark.parametrize("length", [0, 1, MAX_LINE_BYTES // 2, MAX_LINE_BYTES - 1, MAX_LINE_BYTES,
                                    MAX_LINE_BYTES + 1, 3 * MAX_LINE_BYTES + 7])
@pytest.mark.parametrize("ending", [b"\n", b""])
def test_bounded_lines_keep_short_lines_and_drop_long_ones(length: int, ending: bytes) -> None:
    line = b"a" * length + ending  # with no newline: the last line of the file
    after = [b"(1.0) can0 123#00\n"] if ending else []
    data = b"first\n" + line + b"".join(after)
    got = list(bounded_lines(io.BytesIO(data)))
    if len(line) <= MAX_LINE_BYTES:
        assert got == [b"first\n", *([line] if line else []), *after]
    else:
        assert got == [b"first\n", None, *after]


def test_memory_is_constant_in_a_lines_length(tmp_path: Path) -> None:
    path = tmp_path / "nuls.log"
    with path.open("wb") as fh:
        fh.truncate(64 * 1024 * 1024)  # one line of 64 MiB of NULs
    tracemalloc.start()
    with path.open("rb") as fh:
        lines = list(text_lines(fh))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert lines == [None]
    assert peak < 8 * MAX_LINE_BYTES


@pytest.mark.parametrize("text", ["a\r\nb\n", "a\rb\rc", "a\n\rb", "\r\r\n", "x"])
def test_text_lines_are_universal_newlines(text: str) -> None:
    expected = io.StringIO(text, newline=None).readlines()
    assert list(text_lines(io.BytesIO(text.encode()))) == expected


@pytest.mark.parametrize("split", [0, 1, 5, 4095, 4096, 10_000])
def test_prefixed_replays_the_head_then_the_rest(split: int) -> None:
    data = bytes(range(256)) * 40
    rest = io.BytesIO(data)
    head = rest.read(split)
    stream = io.BufferedReader(Prefixed(head, rest))
    assert stream.read() == data
    text = BoundedText(io.BufferedReader(Prefixed(head, io.BytesIO(data[split:]))))
    assert "".join(iter(text.readline, "")).encode("latin-1", "replace") == data.decode(
        "utf-8", "replace").replace("\r\n", "\n").replace("\r", "\n").encode("latin-1", "replace")


# --- the command line: every kind of node as config and as DBC, in a subprocess under a timeout ---

@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("files") / "drive.log"
    write_candump(simulate("grade-step", 2).frames[:2000], path, "can0")
    return path


def _cli(args: list[str], cwd: Path, stdin: bytes | None = None) -> subprocess.CompletedProcess[bytes]:
    return subprocess.run([str(Path(sys.executable).parent / "slope-daemon"), *args], cwd=cwd, input=stdin,
                          capture_output=True, timeout=TIMEOUT_S, check=False,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})


def _one_error_line(proc: subprocess.CompletedProcess[bytes]) -> str:
    err = proc.stderr.decode()
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("slope-daemon: "), err
    return lines[0]


@pytest.mark.parametrize("node", [n for n in BAD_NODES if n != "missing"])
@pytest.mark.parametrize("kind", KINDS)
def test_cli_refuses_every_node_as_config_or_dbc(tmp_path: Path, small_log: Path, node: str,
                                                 kind: str) -> None:
    make, needle = BAD_NODES[node]
    _error, _what, code = KINDS[kind]
    path = make(tmp_path)
    out = tmp_path / "o.csv"
    proc = _cli(["replay", f"--{kind}", str(path), str(small_log), "--out", str(out)], tmp_path)
    assert proc.returncode == code
    line = _one_error_line(proc)
    assert str(path) in line and needle in line
