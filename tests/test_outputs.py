"""Outputs: never over an input, never half, nothing beside the point (``slope_daemon.outputs``).

The module's rules for each kind of target and each way a block can end, then every command that writes
driven through every failure path it can reach (``command x failure``, generated), hashing every file of
its directory before and after.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pkgutil
import shutil
import socket
import stat
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import pytest

from slope_daemon import resources
from slope_daemon.cli import main
from slope_daemon.errors import LogError, OutputError
from slope_daemon.outputs import atomic_output, check_outputs, writes_through
from slope_daemon.sim import simulate, write_candump, write_truth

PRECIOUS = "precious: must survive a failing command\n"


def snapshot(directory: Path) -> dict[str, str]:
    """Every name in ``directory`` -> what it is (a link's target, a file's hash, a FIFO...)."""
    out = {}
    for p in sorted(directory.iterdir()):
        if p.is_symlink():
            out[p.name] = "-> " + os.readlink(p)
        elif p.is_file():
            out[p.name] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[p.name] = stat.filemode(p.lstat().st_mode)
    return out


# ---- the module: each kind of target, each way the block ends ----

ENDINGS: dict[str, type[BaseException]] = {"error": ValueError, "interrupt": KeyboardInterrupt,
                                           "write error": OSError}


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("ending", sorted(ENDINGS))
@pytest.mark.parametrize("existing", [False, True])
def test_a_failing_block_leaves_the_target_and_the_directory_as_they_were(
        tmp_path: Path, ending: str, existing: bool, binary: bool) -> None:
    target = tmp_path / "out.csv"
    (tmp_path / "out.csv.tmp").write_text("someone else's\n")  # a fixed-name temp of old is not ours
    if existing:
        target.write_text(PRECIOUS)
    before = snapshot(tmp_path)
    kind = ENDINGS[ending]
    expected: type[BaseException] = OutputError if kind is OSError else kind
    # IO[Any]: the stream's kind follows binary, which mypy cannot see through the overloads
    block: contextlib.AbstractContextManager[IO[Any]] = (
        atomic_output(target, binary=True) if binary else atomic_output(target))
    with pytest.raises(expected), block as out:
        out.write(b"half" if binary else "half")
        out.flush()
        raise kind(28, "No space left on device") if kind is OSError else kind()
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("old_mode", [None, 0o600, 0o640, 0o755])
def test_the_target_is_replaced_only_at_the_end_and_keeps_its_mode(tmp_path: Path, old_mode: int | None
                                                                   ) -> None:
    target = tmp_path / "out.csv"
    if old_mode is not None:
        target.write_text(PRECIOUS)
        target.chmod(old_mode)
    mask = os.umask(0o027)
    try:
        with atomic_output(target) as out:
            out.write("new\n")
            out.flush()
            assert target.exists() == (old_mode is not None)
            if old_mode is not None:
                assert target.read_text() == PRECIOUS  # the old content until the block succeeded
            assert Path(out.name).parent == tmp_path and Path(out.name).read_text() == "new\n"
    finally:
        os.umask(mask)
    assert target.read_text() == "new\n"
    assert stat.S_IMODE(target.stat().st_mode) == (0o640 if old_mode is None else old_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


@pytest.mark.parametrize("dangling", [False, True])
def test_a_symlink_is_followed_and_stays_a_link(tmp_path: Path, dangling: bool) -> None:
    real = tmp_path / "real.csv"
    if not dangling:
        real.write_text(PRECIOUS)
    link = tmp_path / "link.csv"
    link.symlink_to("real.csv")
    with atomic_output(link) as out:
        out.write("new\n")
    assert link.is_symlink() and os.readlink(link) == "real.csv"
    assert real.read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.csv", "real.csv"]


def _fifo(tmp_path: Path) -> tuple[Path, int]:
    path = tmp_path / "pipe"
    os.mkfifo(path)
    return path, os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a reader, so opening to write cannot block


def test_a_fifo_is_written_through_never_replaced(tmp_path: Path) -> None:
    fifo, reader = _fifo(tmp_path)
    try:
        assert writes_through(fifo)
        with atomic_output(fifo) as out:
            out.write("through\n")
        assert os.read(reader, 100) == b"through\n"
    finally:
        os.close(reader)
    assert stat.S_ISFIFO(fifo.lstat().st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]


DEVICES = {"null": 3, "full": 7}  # minor numbers of the memory devices (major 1)


def device(folder: Path, name: str) -> Path:
    """A character device like ``/dev/NAME``: made in ``folder`` when we are root (a bug that replaced a
    device would otherwise replace the machine's own ``/dev/null``), else the machine's (which we cannot
    replace: ``/dev`` is not ours)."""
    if os.geteuid() != 0:
        return Path("/dev") / name
    path = folder / name
    try:
        os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, DEVICES[name]))
        os.close(os.open(path, os.O_WRONLY))
    except OSError as exc:  # no CAP_MKNOD, or a nodev file system
        pytest.skip(f"cannot make a {name} device in {folder}: {exc.strerror}")
    return path


@pytest.mark.parametrize("name", sorted(DEVICES))
def test_a_device_is_written_through_and_dev_full_is_an_output_error(tmp_path: Path, name: str) -> None:
    dev = device(tmp_path, name)
    before = snapshot(dev.parent) if dev.parent == tmp_path else {}
    assert writes_through(dev)
    with contextlib.ExitStack() as stack:
        if name == "full":
            stack.enter_context(pytest.raises(OutputError, match=f"^{dev}: cannot write: No space left"))
        with atomic_output(dev) as out:
            out.write("gone\n" * 1000)
    assert stat.S_ISCHR(os.lstat(dev).st_mode)  # as root a rename would have replaced it
    assert before == (snapshot(dev.parent) if dev.parent == tmp_path else {})


def _refused_kinds(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    yield "a directory", tmp_path
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(tmp_path / "sock"))
    sock.close()
    yield "a socket", tmp_path / "sock"
    if os.geteuid() == 0:  # a node of our own: a bug must not replace the machine's
        os.mknod(tmp_path / "block", stat.S_IFBLK | 0o600, os.makedev(7, 0))
        yield "a block device", tmp_path / "block"
    yield "no such directory", tmp_path / "missing" / "out.csv"
    (tmp_path / "loop").symlink_to("loop")
    yield "a symlink loop", tmp_path / "loop"
    yield "not a directory", tmp_path / "sock" / "out.csv"


def test_what_cannot_be_an_output_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    for kind, path in _refused_kinds(tmp_path):
        before = snapshot(tmp_path)
        with pytest.raises(OutputError, match=f"^{path}: cannot write: "), atomic_output(path) as out:
            pytest.fail(f"{kind} opened as {out.name}")
        assert snapshot(tmp_path) == before, kind


ALIASES: dict[str, Callable[[Path], Path]] = {
    "same path": lambda p: p,
    "relative": lambda p: Path(os.path.relpath(p)),
    "dotted": lambda p: p.parent / "." / ".." / p.parent.name / p.name,
    "symlink": lambda p: _made(p.with_name("link-" + p.name), lambda q: q.symlink_to(p.name)),
    "symlink chain": lambda p: _made(p.with_name("l2-" + p.name),
                                     lambda q: q.symlink_to(ALIASES["symlink"](p).name)),
    "hard link": lambda p: _made(p.with_name("hard-" + p.name), lambda q: q.hardlink_to(p)),
}


def _made(path: Path, make: Callable[[Path], None]) -> Path:
    make(path)
    return path


@pytest.mark.parametrize("alias", sorted(ALIASES))
def test_an_output_that_is_an_input_or_another_output_is_refused(tmp_path: Path, alias: str,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    src = tmp_path / "drive.log"
    src.write_text(PRECIOUS)
    other = tmp_path / "other.toml"
    other.write_text("# x\n")
    out = ALIASES[alias](src)
    before = snapshot(tmp_path)
    with pytest.raises(OutputError, match=f"^{out}: is the same file as the input {src}"), \
            atomic_output(out, [other, None, src]):
        pytest.fail("opened")
    with pytest.raises(OutputError, match=f"^{out}: is the same file as the output {src}"):
        check_outputs([src, out])
    check_outputs([tmp_path / "new.csv", tmp_path / "new.toml"], [src, tmp_path / "missing.log"])
    assert snapshot(tmp_path) == before


# ---- every command that writes, through every failure it can reach ----

@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A flat-calibration drive (log + truth): replay, smooth and calibrate all succeed on it."""
    folder = tmp_path_factory.mktemp("drive")
    sim = simulate("flat-calibration", 1)
    write_candump(sim.frames, folder / "drive.log", "can0")
    write_truth(sim.truth, folder / "truth.csv")
    return folder


@dataclass(frozen=True)
class Command:
    argv: tuple[str, ...]  # {name} is the file of that name in the work folder
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    middle: tuple[str, str]  # the module attribute that fails mid-way (after the output is opened)

    def args(self, files: dict[str, str]) -> list[str]:
        return [files[a[1:-1]] if a.startswith("{") else a for a in self.argv]


MISSING_CODE = {"drive.log": 9, "slope.toml": 3, "car.dbc": 4, "truth.csv": 9}
CONFIG = ("--config", "{slope.toml}", "--dbc", "{car.dbc}")
INPUTS = ("drive.log", "slope.toml", "car.dbc")
REPLAY = ("replay", "{drive.log}", *CONFIG)
BENCHMARK = ("benchmark", "--seeds", "1", "--scenarios", "grade-step", "--profiles", "paper",
             "--no-calibration", "--jobs", "1")
COMMANDS = {
    "replay": Command((*REPLAY, "--out", "{out.csv}"), INPUTS, ("out.csv",),
                      ("slope_daemon.tools.replay", "csv_row")),
    "replay --smooth": Command((*REPLAY, "--smooth", "--out", "{out.csv}"), INPUTS, ("out.csv",),
                               ("slope_daemon.tools.replay", "csv_row")),
    "replay --truth": Command((*REPLAY, "--truth", "{truth.csv}", "--out", "{out.csv}"),
                              (*INPUTS, "truth.csv"), ("out.csv",),
                              ("slope_daemon.tools.evaluate", "run_evaluate")),
    "calibrate": Command(("calibrate", "{drive.log}", *CONFIG, "--out", "{out.toml}"), INPUTS, ("out.toml",),
                         ("slope_daemon.tools.calibrate", "config_toml")),
    "simulate": Command(("simulate", "--scenario", "grade-step", "--log", "{sim.log}", "--truth",
                         "{sim.csv}"), (), ("sim.log", "sim.csv"), ("slope_daemon.sim.core", "dump_truth")),
    "benchmark --plot": Command((*BENCHMARK, "--plot", "{plot.png}"), (), ("plot.png",),
                                ("matplotlib.figure.Figure", "savefig")),
}


def _cases() -> Iterator[tuple[str, str]]:
    for name, cmd in COMMANDS.items():
        kinds = ["succeeds", "interrupted mid-way", "fails mid-way", "no space", "no such directory",
                 "a directory"]
        kinds += [f"output is input {inp} ({alias})" for inp in cmd.inputs for alias in sorted(ALIASES)]
        if len(cmd.outputs) > 1:
            kinds += [f"outputs are one file ({alias})" for alias in sorted(ALIASES)]
        kinds += [f"missing {inp}" for inp in cmd.inputs]
        if cmd.inputs:
            kinds.append("unreadable log")
        if name == "calibrate":
            kinds.append("refused calibration")
        for kind in kinds:
            yield name, kind


def _work(tmp_path: Path, drive: Path) -> Path:
    work = tmp_path / "work"
    work.mkdir()
    shutil.copy(drive / "drive.log", work / "drive.log")
    shutil.copy(drive / "truth.csv", work / "truth.csv")
    shutil.copy(resources.dbc_path(resources.EXAMPLE_DBC), work / "car.dbc")
    (work / "slope.toml").write_text('[filter]\nprofile = "default"\n')
    for out in ("out.csv", "out.toml", "sim.log", "sim.csv", "plot.png"):
        (work / out).write_text(PRECIOUS)
        (work / out).chmod(0o640)
        (work / f"{out}.tmp").write_text("someone else's\n")  # a fixed-name temp of old is not ours
    return work


def _setup(kind: str, cmd: Command, work: Path, monkeypatch: pytest.MonkeyPatch
           ) -> tuple[dict[str, str], int]:
    """The files of the command line for failure ``kind`` and the exit code it must end with."""
    files = {name: str(work / name) for name in ("drive.log", "truth.csv", "car.dbc", "slope.toml",
                                                 "out.csv", "out.toml", "sim.log", "sim.csv", "plot.png")}
    first = cmd.outputs[0]
    if kind == "succeeds":
        return files, 0
    if kind.startswith("output is input "):
        inp, alias = kind.removeprefix("output is input ").removesuffix(")").split(" (")
        files[first] = str(ALIASES[alias](work / inp))
        return files, 11
    if kind.startswith("outputs are one file "):
        alias = kind.removeprefix("outputs are one file (").removesuffix(")")
        files[cmd.outputs[1]] = str(ALIASES[alias](work / first))
        return files, 11
    if kind in ("interrupted mid-way", "fails mid-way"):
        error: BaseException = (KeyboardInterrupt() if kind.startswith("interrupted")
                                else LogError("drive.log: damaged mid-way"))
        owner = pkgutil.resolve_name(cmd.middle[0])
        original = getattr(owner, cmd.middle[1])
        calls = [0]

        def fail_later(*args: object, **kwargs: object) -> object:
            calls[0] += 1
            if calls[0] > 20 or cmd.middle[1] != "csv_row":  # the rows before were written
                raise error
            return original(*args, **kwargs)

        monkeypatch.setattr(owner, cmd.middle[1], fail_later)
        return files, 130 if kind.startswith("interrupted") else 9
    if kind == "no space":
        files[cmd.outputs[-1]] = str(device(work, "full"))
        return files, 2 if "truth.csv" in cmd.inputs else 11  # --truth reads --out back: a file
    if kind == "no such directory":
        files[first] = str(work / "missing" / first)
        return files, 11
    if kind == "a directory":
        files[first] = str(work)
        return files, 11
    if kind.startswith("missing "):
        inp = kind.removeprefix("missing ")
        files[inp] = str(work / ("nosuch-" + inp))
        return files, MISSING_CODE[inp]
    if kind == "unreadable log":
        (work / "drive.log").write_text("this is not a CAN log\n" * 50)
        return files, 9
    assert kind == "refused calibration"
    lines = (work / "drive.log").read_text().splitlines(keepends=True)
    (work / "drive.log").write_text("".join(lines[:400]))  # too short to calibrate
    return files, 10


@pytest.mark.parametrize(("command", "kind"), list(_cases()))
def test_a_command_never_loses_a_file(command: str, kind: str, tmp_path: Path, drive: Path,
                                      monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    cmd = COMMANDS[command]
    if "--plot" in cmd.argv:
        pytest.importorskip("matplotlib")
    work = _work(tmp_path, drive)
    monkeypatch.chdir(work)
    files, code = _setup(kind, cmd, work, monkeypatch)
    before = snapshot(work)
    assert main(cmd.args(files)) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    after = snapshot(work)
    if code == 0:
        changed = {name for name in before if before[name] != after.get(name)}
        assert changed == set(cmd.outputs) and set(after) == set(before), err
        assert all(stat.S_IMODE((work / o).stat().st_mode) == 0o640 for o in cmd.outputs)
        return
    assert after == before, err  # inputs, existing outputs and every other file as they were
    messages = [ln for ln in err.splitlines() if ln.startswith("slope-daemon:")]
    assert len(messages) == (0 if code == 130 else 1), err
    if kind.startswith(("output is input", "outputs are one file")):
        assert "is the same file as the" in messages[0]


@pytest.mark.parametrize("kind", ["output is input drive.log (symlink)", "no space", "succeeds"])
def test_the_installed_command_never_loses_a_file(kind: str, tmp_path: Path, drive: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    cmd = COMMANDS["replay"]
    work = _work(tmp_path, drive)
    files, code = _setup(kind, cmd, work, monkeypatch)
    before = snapshot(work)
    exe = Path(sys.executable).parent / "slope-daemon"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    done = subprocess.run([str(exe), *cmd.args(files)], capture_output=True, text=True, env=env, cwd=work,
                          timeout=120, check=False)
    assert done.returncode == code, done.stderr
    assert "Traceback" not in done.stderr
    after = snapshot(work)
    if code:
        assert after == before and done.stderr.strip().startswith("slope-daemon: "), done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    else:
        assert {n for n in before if before[n] != after[n]} == {"out.csv"} and set(after) == set(before)


@contextlib.contextmanager
def _drained(fifo: Path) -> Iterator[list[bytes]]:
    """A reader on ``fifo`` collecting everything written to it until the block ends."""
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)  # a reader, so a writer's open cannot block
    os.set_blocking(reader, True)
    ours = os.open(fifo, os.O_WRONLY)  # our own writer: the end of the data comes only when we close it
    received: list[bytes] = []
    drain = threading.Thread(target=lambda: received.extend(iter(lambda: os.read(reader, 65536), b"")))
    drain.start()
    try:
        yield received
    finally:
        os.close(ours)
        drain.join(timeout=60)
        os.close(reader)


@pytest.mark.parametrize("target", ["fifo", "null"])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_command_writes_through_a_fifo_or_a_device(command: str, target: str, tmp_path: Path, drive: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    cmd = COMMANDS[command]
    if "--plot" in cmd.argv:
        pytest.importorskip("matplotlib")
    work = _work(tmp_path, drive)
    monkeypatch.chdir(work)
    files, _ = _setup("succeeds", cmd, work, monkeypatch)
    with contextlib.ExitStack() as stack:
        received = stack.enter_context(_drained(work / "pipe")) if target == "fifo" else []
        files[cmd.outputs[0]] = str(work / "pipe" if target == "fifo" else device(work, "null"))
        before = snapshot(work)
        code = main(cmd.args(files))
    assert code == (2 if "truth.csv" in cmd.inputs else 0)  # --truth reads --out back: a file
    after = snapshot(work)
    assert {n for n in before if before[n] != after[n]} == (set(cmd.outputs[1:]) if code == 0 else set())
    assert set(after) == set(before)
    assert writes_through(files[cmd.outputs[0]])  # still the FIFO or the device
    if target == "fifo":
        assert (len(b"".join(received)) > 100) == (code == 0)
