"""Hostile command lines (issue 13, section 7): every subcommand and every option of the parser that
``cli.build_parser`` builds, with values GENERATED from kinds (empty, white space, non-ASCII, very long,
NUL; negative, zero, huge, NaN, inf numbers; paths that are missing, a directory, ``/``, ``.``, a symlink
loop, a FIFO, ``/dev/null``, junk; a config file with a value outside its key's range; unknown choices;
duplicated, unknown and missing options).

Each case runs ``cli.main`` in process (a SIGALRM guard ends one that hangs) or, for FIFOs, as a subprocess
under ``timeout``, and must end with no traceback, never exit 1, the documented code of its kind, one error
line, and, when it fails, every file of its directory as it was (nothing created, nothing changed). An option
added to the parser is picked up here; one whose kind is unknown fails :func:`test_every_option_has_a_family`.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import random
import shutil
import signal
import string
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path
from types import FrameType

import pytest

from slope_daemon import cli, cliargs
from slope_daemon.resources import EXAMPLE_DBC, dbc_path
from slope_daemon.sim import simulate, write_candump, write_truth

SEED = 13
SAMPLES = 4  # values drawn per option (from all its kinds)
CASE_TIMEOUT_S = 30
PLOT_CODE = 11 if find_spec("matplotlib") else 2  # --plot without matplotlib is a usage error

# The valid command line each case starts from (files in the world directory), and its exit code: `run` and
# `demo` end at the bus (no such interface type / interface), the others succeed. `bench` is too slow to run.
BASE: dict[str, tuple[list[str], int]] = {
    "run": (["run", "--bustype", "nosuch"], 8),
    "replay": (["replay", "tiny.log", "--out", "out.csv"], 0),
    "simulate": (["simulate", "--scenario", "demo", "--log", "sim.log", "--truth", "sim.csv"], 0),
    "evaluate": (["evaluate", "est.csv", "truth.csv"], 0),
    "demo": (["demo", "--iface", "hostile0"], 8),
    "check": (["check", "tiny.log"], 0),
    "calibrate": (["calibrate", "flat.log", "--out", "cal.toml"], 0),
    "tune": (["tune", "tiny.log"], 0),
    "bench": (["bench", "--quick"], 0),
    "benchmark": (["benchmark", "--seeds", "1", "--scenarios", "demo", "--profiles", "paper-fixed",
                   "--no-calibration", "--jobs", "1"], 0),
    "batch": (["batch", "logs", "--out", "bout", "--jobs", "1"], 0),
}
SLOW = {"bench"}  # only command lines argparse refuses are run
# what an unreadable one gives (benchmark --real: the manifest, a config-like TOML)
INPUT_CODES = {"log": 9, "config": 3, "dbc": 4, "truth": 9, "reference": 9, "estimates": 9, "real": 3,
               "source": 3, "compare": 9}  # batch: a manifest is config-like; --compare a folder of CSVs
OUTPUTS = {("replay", "out"), ("calibrate", "out"), ("simulate", "log"), ("simulate", "truth"),
           ("benchmark", "plot"), ("batch", "out")}
NAME_CODES = {"preset": 3, "bustype": 8, "scenario": 2, "scenarios": 2, "profiles": 2,
              "drives": 2, "scheduler": 2}  # unknown names (benchmark --drives without --real: usage)
# batch takes folders: its source (a folder of logs or a manifest), --out and --compare. An empty folder
# of logs is exit 9; "/" and "." are folders it would read or write (all of them), not hostile values.
FOLDER_CODES = {("source", "directory"): 9, ("source", "root"): None, ("source", "dot"): None,
                ("compare", "directory"): None, ("compare", "root"): None, ("compare", "dot"): None}
CHANNEL_CODES = {"replay": 9, "calibrate": 9, "tune": 9, "check": 0}  # no frame on that channel
COUNTS = {"seeds", "jobs", "fleet"}  # integers that must be >= 1 (a seed may be 0)


# -- what the values are made of --------------------------------------------------------------------------

def _texts(rng: random.Random) -> Iterator[tuple[str, str]]:
    """(kind, value) of hostile names: the kind decides what a command must say."""
    word = "".join(rng.choices("abcdefgh0123456789", k=rng.randint(1, 8)))
    yield "empty", ""
    yield "blank", "".join(rng.choices(" \t\n\r\x0b\x0c", k=rng.randint(1, 4)))
    yield "nonascii", word[: len(word) // 2] + rng.choice("äöüß€中\u00a0\u2003й") + word[len(word) // 2:]
    yield "inner space", word + rng.choice(" \t") + word
    yield "control", word + rng.choice("\x01\x07\x1b\x7f")
    yield "nul", word + "\0" + word
    yield "long", rng.choice("xy") * rng.randint(300, 5000)
    yield "dash", "-" + word


def _numbers(rng: random.Random) -> Iterator[tuple[str, str]]:
    yield "negative", str(-rng.randint(1, 10**6))
    yield "zero", rng.choice(["0", "-0", "00"])
    yield "huge", str(rng.randint(10**12, 10**40))
    yield "nan", rng.choice(["nan", "NaN", "-nan"])
    yield "inf", rng.choice(["inf", "-inf", "Infinity", "1e999"])
    yield "float", rng.choice(["1.5", "2e3", "0.0"])
    yield "hex", rng.choice(["0x10", "0b1", "1_0x"])
    yield "empty", rng.choice(["", " "])
    yield "word", rng.choice(["five", "1 2", "١"])


def _number_code(dest: str, kind: str, base: int) -> int:
    if kind == "zero":
        return 2 if dest in COUNTS else base
    return 2


@dataclass(frozen=True)
class World:
    """The directory every case runs in (its cwd), with one file of each kind."""

    root: Path


PATH_KINDS = ("missing", "directory", "root", "dot", "loop", "devnull", "junk", "empty file")


# config files with one hostile value each (outside its key's physical range, NaN, infinite): exit 3
HOSTILE_CONFIGS = {
    "range-scale.toml": "[accel]\nscale = 1e308\n",
    "range-zero.toml": "[speed]\nscale = 0\n",
    "range-nan.toml": "[output]\nperiod_ms = nan\n",
    "range-inf.toml": "[calibration]\npitch_freq_hz = inf\n",
    "range-sigma.toml": "[output]\nvalid_sigma_deg = -1\n",
    "range-raw.toml": "[accel]\ninvalid_values = [18446744073709551616]\n",
    "range-gain.toml": "[filter]\ngain = 5e-324\n",
    "range-limit.toml": "[speed]\nmax = 1e300\n",
}


def _path_value(kind: str, rng: random.Random) -> str:
    missing = f"nosuch{rng.randint(0, 999)}" + rng.choice(["", "/x"])
    return {"missing": missing,
            "directory": "adir", "root": "/", "dot": ".", "loop": "loop1", "devnull": "/dev/null",
            "junk": "junk.bin", "empty file": "empty.txt", "empty": ""}[kind]


def _input_code(dest: str, kind: str) -> int | None:
    """The code for an input file of ``kind`` (None: not hostile for this input, e.g. an empty config)."""
    if kind == "empty":
        return 2
    if dest == "config" and kind == "empty file":
        return None  # an empty TOML file is a valid config
    if (dest, kind) in FOLDER_CODES:
        return FOLDER_CODES[(dest, kind)]
    return INPUT_CODES[dest]


def _output_code(cmd: str, dest: str, kind: str) -> int | None:
    """The code for an output path of ``kind`` (None: one that can be written, not an error here)."""
    if kind == "empty":
        return 2
    if cmd == "batch" and kind in ("directory", "root", "dot"):
        return 0 if kind == "directory" else None  # an output folder (batch writes into "/" or "." too)
    if kind in ("devnull", "junk", "empty file"):
        return None  # an existing file or a device that can be written (overwriting: section 1's tests)
    if dest == "plot":
        return PLOT_CODE  # like every output: a missing folder is not created (exit 11)
    return 11


# -- the cases ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Case:
    cmd: str
    label: str
    argv: tuple[str, ...]
    codes: frozenset[int]
    check_channel: str | None = None  # simulate wrote this channel: replaying the log must work

    def __str__(self) -> str:
        return f"{self.cmd}:{self.label}"


def subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def options(p: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in p._actions if not isinstance(a, argparse._HelpAction)]


def family(cmd: str, action: argparse.Action) -> str:
    """The kind of values an option takes, from what the parser says about it."""
    if isinstance(action, argparse._StoreTrueAction):
        return "flag"
    if action.choices is not None:
        return "choice"
    tp = action.type
    if tp is cliargs.path:
        return "output" if (cmd, action.dest) in OUTPUTS else "input"
    if tp is cliargs.channel:
        return "channel"
    if tp is cliargs.name:
        return "name"
    if getattr(tp, "__qualname__", "").startswith("integer."):
        return "integer"
    return "unknown"


def _with(base: list[str], action: argparse.Action, values: list[str]) -> list[str]:
    """``base`` with ``action``'s value(s) replaced by ``values`` (``--opt=value`` form, so that a value
    starting with a dash stays a value)."""
    argv = list(base)
    if action.option_strings:
        opt = action.option_strings[0]
        while opt in argv:
            i = argv.index(opt)
            del argv[i: i + 2]
        return argv[:1] + [f"{opt}={v}" for v in values] + argv[1:]
    positionals = [a.dest for a in subparsers()[base[0]]._actions if not a.option_strings]
    i = 1 + positionals.index(action.dest)
    argv[i] = values[0]
    return argv


def _value_cases(cmd: str, action: argparse.Action, rng: random.Random) -> Iterator[tuple[str, str, int]]:
    """(kind, value, expected code) for one option."""
    base = BASE[cmd][1]
    fam = family(cmd, action)
    if fam == "integer":
        for kind, value in _numbers(rng):
            yield kind, value, _number_code(action.dest, kind, base)
    elif fam in ("name", "channel"):
        for kind, value in _texts(rng):
            if not action.option_strings and kind == "dash":
                continue
            if fam == "channel":
                token = 1 <= len(value) <= 255 and all("!" <= c <= "~" for c in value)
                yield kind, value, (CHANNEL_CODES.get(cmd, base) if token else 2)
            else:
                yield kind, value, (2 if kind in ("empty", "blank") else NAME_CODES[action.dest])
        if fam == "channel":  # any printable ASCII token is a channel a candump log can hold
            chars = string.ascii_letters + string.digits + string.punctuation
            yield "token", "".join(rng.choices(chars, k=rng.randint(1, 255))), CHANNEL_CODES.get(cmd, base)
    elif fam == "choice":
        known = [str(c) for c in action.choices or ()]
        pick = rng.choice(known)
        for kind, value in (("case", pick.swapcase()), ("padded", f" {pick} "), ("prefix", pick[:-1]),
                            ("empty", ""), ("other", "".join(rng.choices("xyz", k=5)))):
            if value not in known:
                yield kind, value, 2
    elif fam == "input":
        for kind in (*PATH_KINDS, "empty"):
            code = _input_code(action.dest, kind)
            if code is not None:
                yield kind, _path_value(kind, rng), code
        if action.dest == "config":
            yield "out of range", rng.choice(sorted(HOSTILE_CONFIGS)), 3
    elif fam == "output":
        for kind in (*PATH_KINDS, "empty"):
            code = _output_code(cmd, action.dest, kind)
            if code is not None:  # a missing name is a new file: its folder must be missing
                yield kind, _path_value(kind, rng) + ("/x" if kind == "missing" else ""), code
        yield "parent is a file", "junk.bin/x", PLOT_CODE if action.dest == "plot" else 11


def generate() -> list[Case]:
    rng = random.Random(SEED)
    cases: list[Case] = []
    for cmd, p in subparsers().items():
        base, base_code = BASE[cmd]
        for action in options(p):
            name = action.option_strings[0] if action.option_strings else action.dest
            if family(cmd, action) == "flag":
                cases.append(Case(cmd, f"{name}=x", (*base[:1], f"{name}=x", *base[1:]), frozenset({2})))
                if cmd not in SLOW:
                    cases.append(Case(cmd, f"{name} twice", (*base[:1], name, name, *base[1:]),
                                      frozenset({0 if cmd == "benchmark" else base_code})))
                continue
            drawn = list(_value_cases(cmd, action, rng))
            if family(cmd, action) not in ("input", "output"):  # every path kind, the others sampled
                drawn = rng.sample(drawn, min(len(drawn), SAMPLES))
            for kind, value, code in drawn:
                assert code is not None
                if cmd in SLOW and code != 2:
                    continue
                argv = _with(base, action, [value])
                wrote = value if cmd == "simulate" and action.dest == "channel" and code == 0 else None
                cases.append(Case(cmd, f"{name} {kind}", tuple(argv), frozenset({code}), wrote))
                if action.option_strings and cmd not in SLOW:  # duplicated: the last one counts
                    good = _good_value(base, action)
                    if good is not None and not isinstance(action, argparse._AppendAction):
                        first = base_code if _parses(action, value) else 2  # argparse checks each one
                        cases.append(Case(cmd, f"{name} {kind} then good", tuple(_with(base, action,
                                          [value, good])), frozenset({first})))
                        cases.append(Case(cmd, f"{name} good then {kind}", tuple(_with(base, action,
                                          [good, value])), frozenset({code}), wrote))
                    elif isinstance(action, argparse._AppendAction):
                        cases.append(Case(cmd, f"{name} {kind} twice", tuple(_with(base, action,
                                          [value, value])), frozenset({code})))
        cases.append(Case(cmd, "unknown option", (*base, "--no-such-option"), frozenset({2})))
        cases.append(Case(cmd, "extra argument", (*base, "extra"), frozenset({2})))
        for action in options(p):
            if action.required and action.option_strings:
                opt = action.option_strings[0]
                i = base.index(opt)
                cases.append(Case(cmd, f"without {opt}", (*base[:i], *base[i + 2:]), frozenset({2})))
    return cases


def _parses(action: argparse.Action, value: str) -> bool:
    """Whether argparse takes ``value`` for ``action`` (its type and choices; the command may still refuse
    it)."""
    try:
        parsed = action.type(value) if callable(action.type) else value
    except (argparse.ArgumentTypeError, ValueError):
        return False
    return action.choices is None or parsed in action.choices


def _good_value(base: list[str], action: argparse.Action) -> str | None:
    opt = action.option_strings[0]
    return base[base.index(opt) + 1] if opt in base else None


# -- running one -----------------------------------------------------------------------------------------

Snapshot = dict[str, tuple[str, str]]


def snapshot(root: Path) -> Snapshot:
    """Every entry under ``root``: its type and content (a file's hash, a link's target)."""
    out: Snapshot = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            path = Path(dirpath, name)
            st = path.lstat()
            if path.is_symlink():
                out[str(path)] = ("link", os.readlink(path))
            elif path.is_file():
                out[str(path)] = ("file", hashlib.sha256(path.read_bytes()).hexdigest())
            else:
                out[str(path)] = ("other", oct(st.st_mode))
    return out


class Hung(Exception):
    pass


def _alarm(signum: int, frame: FrameType | None) -> None:
    raise Hung(f"no exit within {CASE_TIMEOUT_S} s")


def run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(CASE_TIMEOUT_S)
    try:
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return code, capsys.readouterr().err


def verdict(case: Case, code: int, err: str, before: Snapshot, after: Snapshot, cwd: Path) -> str | None:
    """What is wrong with how ``case`` ended (None: nothing)."""
    if "Traceback" in err or "internal error" in err or code == 1:
        return f"a bug (exit {code}): {err.strip()[-600:]}"
    if code not in case.codes:
        return f"exit {code}, expected {sorted(case.codes)}: {err.strip()[-300:]}"
    if code != 0:
        lines = [ln for ln in err.splitlines() if ln.startswith("slope-daemon")]
        if len(lines) != 1 or not lines[0].strip().startswith("slope-daemon"):
            return f"not one error line: {err.strip()[-300:]}"
        if after != before:
            diff = sorted(set(after.items()) ^ set(before.items()))
            return f"failed (exit {code}) but changed files: {diff[:4]}"
    else:
        changed = {k for k in set(after) | set(before) if after.get(k) != before.get(k)}
        named = [cwd / a.split("=", 1)[-1] for a in case.argv]
        written = {str(p) for path in named for p in (path, *path.parents)}  # and the folders above
        inside = tuple(f"{path}{os.sep}" for path in named if os.path.isdir(path))  # an output folder's files
        other = {k for k in changed - written if not k.startswith(inside)}
        if other:
            return f"succeeded but changed other files: {sorted(other)[:4]}"
    return None


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    root = tmp_path_factory.mktemp("hostile")
    drive = simulate("demo", 1)
    write_candump(drive.frames[:1200], root / "tiny.log", "can0")  # 8 s: long enough for tune (5 s)
    write_truth(drive.truth, root / "truth.csv")
    flat = simulate("flat-calibration", 1)
    write_candump(flat.frames, root / "flat.log", "can0")
    write_truth(flat.truth, root / "flat.csv")  # its reference grade (calibrate --reference)
    shutil.copy(dbc_path(EXAMPLE_DBC), root / "vehicle.dbc")
    (root / "car.toml").write_text("[output]\nperiod_ms = 10\n", encoding="utf-8")
    for name, text in HOSTILE_CONFIGS.items():
        (root / name).write_text(text, encoding="utf-8")
    (root / "adir").mkdir()
    (root / "junk.bin").write_bytes(b"garbage\x00\xff\xfe\n" * 20)
    (root / "empty.txt").write_bytes(b"")
    (root / "logs").mkdir()  # batch's folder of logs
    write_candump(drive.frames[:1200], root / "logs" / "tiny.log", "can0")
    os.symlink("loop2", root / "loop1")
    os.symlink("loop1", root / "loop2")
    return World(root)


@pytest.fixture
def in_world(world: World, monkeypatch: pytest.MonkeyPatch) -> World:
    monkeypatch.chdir(world.root)
    if not (world.root / "est.csv").exists():
        assert cli.main(["replay", "tiny.log", "--out", "est.csv"]) == 0
    return world


def test_every_option_has_a_family() -> None:
    """A new option must be given a family (and so hostile values) here, and every command a base line."""
    unknown = [(cmd, a.dest) for cmd, p in subparsers().items() for a in options(p)
               if family(cmd, a) == "unknown"]
    assert unknown == []
    assert set(subparsers()) == set(BASE) == set(cli.COMMANDS)
    for cmd, p in subparsers().items():
        for a in options(p):
            fam = family(cmd, a)
            assert fam != "input" or a.dest in INPUT_CODES, (cmd, a.dest)
            assert fam != "name" or a.dest in NAME_CODES, (cmd, a.dest)


def test_generation_is_broad_and_deterministic() -> None:
    cases = generate()
    assert [str(c) for c in cases] == [str(c) for c in generate()]
    assert {c.cmd for c in cases} == set(BASE)
    assert len(cases) > 150
    with_config = {cmd for cmd, p in subparsers().items() if any(a.dest == "config" for a in options(p))}
    assert {c.cmd for c in cases if c.label == "--config out of range"} == with_config - SLOW != set()


def _global_cases(rng: random.Random) -> list[Case]:
    """The top-level parser's options (--log-level), in front of a quick command."""
    base, code = BASE["check"]
    out = [Case("global", f"--log-level={v!r}", ("--log-level", v, *base), frozenset({2}))
           for v in ("", "debug", "TRACE", " INFO", rng.choice(["ä", "\0", "x" * 999]))]
    out.append(Case("global", "--log-level twice", ("--log-level", "ERROR", "--log-level", "DEBUG", *base),
                    frozenset({code})))
    return out


def test_hostile_command_lines(in_world: World, capsys: pytest.CaptureFixture[str]) -> None:
    """Every generated case in process; all failures reported together."""
    failures = []
    cases = generate() + _global_cases(random.Random(SEED))
    for case in cases:
        before = snapshot(in_world.root)
        try:
            code, err = run_main(list(case.argv), capsys)
        except Hung as exc:
            failures.append(f"{case}: {exc}")
            continue
        problem = verdict(case, code, err, before, snapshot(in_world.root), in_world.root)
        if problem is None and code == 0 and case.check_channel is not None:
            again = ["replay", "sim.log", f"--channel={case.check_channel}", "--out", "r.csv"]
            replayed, err = run_main(again, capsys)
            problem = None if replayed == 0 else f"the simulated log does not replay: {err.strip()[-200:]}"
        if problem is not None:
            failures.append(f"{case} {list(case.argv)!r}: {problem}")
        for entry in set(snapshot(in_world.root)) - set(before):  # what a success wrote
            path = Path(entry)
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
    assert not failures, f"{len(failures)} of {len(cases)} cases:\n" + "\n".join(failures)


# -- FIFOs: as subprocesses under `timeout` ----------------------------------------------------------------

def _fifo_cases() -> list[tuple[Case, bool]]:
    """(case, feed): a FIFO as every input file; ``feed``: a writer sends a valid file's content into it
    (a log or CSV read in one pass works); config and DBC FIFOs are refused without a writer."""
    out = []
    for cmd, p in subparsers().items():
        if cmd in SLOW or cmd == "demo":
            continue
        base, base_code = BASE[cmd]
        for action in options(p):
            if family(cmd, action) != "input":
                continue
            feed = action.dest in _FEEDS
            code = base_code if feed else INPUT_CODES[action.dest]
            argv = _with(base, action, ["in.fifo"])
            out.append((Case(cmd, f"{action.dest} fifo", tuple(argv), frozenset({code})), feed))
    return out


_FEEDS = {"log": "tiny.log", "truth": "truth.csv", "estimates": "est.csv", "reference": "flat.csv"}


def test_fifos_never_hang(in_world: World, tmp_path: Path) -> None:
    """A FIFO as every input file never hangs a command. The commands run a few at a time (as many as the
    machine has cores): all twenty at once on a loaded 2-core machine took longer than the hang bound to
    start (each interpreter imports numpy, cantools and python-can), and a slow start is not a hang."""
    failures = []
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    cases = list(enumerate(_fifo_cases()))
    batch = max(2, os.cpu_count() or 2)
    for first in range(0, len(cases), batch):
        procs: list[tuple[Case, Path, Snapshot, subprocess.Popen[str], Callable[[], None]]] = []
        for i, (case, feed) in cases[first:first + batch]:
            d = tmp_path / f"c{i}"
            shutil.copytree(in_world.root, d, symlinks=True)
            os.mkfifo(d / "in.fifo")
            dest = case.label.split()[0]
            before = snapshot(d)
            proc = subprocess.Popen(["timeout", "-k", "3", "60", sys.executable, "-m", "slope_daemon.cli",
                                     *case.argv], cwd=d, env=env, text=True,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            source = next((a for a in BASE[case.cmd][0] if a.endswith(".log")), "") if dest == "log" else ""
            stop = _feeder(d / "in.fifo", d / (source or _FEEDS[dest])) if feed else _no_feeder()  # its own
            procs.append((case, d, before, proc, stop))
        for case, d, before, proc, stop in procs:
            _, err = proc.communicate()
            stop()
            code = proc.returncode
            problem = ("hung (killed by timeout)" if code in (124, 137) else
                       verdict(case, code, err, before, snapshot(d), d))
            if problem is not None:
                failures.append(f"{case} {list(case.argv)!r}: {problem}")
    assert not failures, "\n".join(failures)


def _feeder(fifo: Path, source: Path) -> Callable[[], None]:
    """Write ``source`` into ``fifo`` once a reader opens it (a thread); the returned call unblocks it."""
    data = source.read_bytes()

    def write() -> None:
        try:
            with open(fifo, "wb") as fh:
                fh.write(data)
        except OSError:
            pass  # the reader went away (BrokenPipe): its exit code says the rest

    thread = threading.Thread(target=write, daemon=True)
    thread.start()

    def stop() -> None:
        if thread.is_alive():  # nobody opened it for reading: open it ourselves to release the writer
            fd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
            thread.join(5)
            os.close(fd)

    return stop


def _no_feeder() -> Callable[[], None]:
    return lambda: None


# -- a standard output that cannot take the result ----------------------------------------------------------

STDOUT_USERS = {  # commands whose result goes to stdout, as run here (a listen-only daemon prints estimates)
    "check": BASE["check"][0], "evaluate": BASE["evaluate"][0], "tune": BASE["tune"][0],
    "calibrate": BASE["calibrate"][0], "replay --truth": [*BASE["replay"][0], "--truth", "truth.csv"],
    "run --listen-only": ["run", "--listen-only", "--bustype", "virtual", "--iface", "hostile-stdout"],
}


@pytest.mark.parametrize("stdout", ["full", "closed"])
def test_a_stdout_that_cannot_take_the_result_is_an_output_error(in_world: World, tmp_path: Path,
                                                                stdout: str) -> None:
    """stdout is /dev/full or closed: exit 11 with one line, and (closed: known at start) no file written."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    redirect = ">/dev/full" if stdout == "full" else ">&-"
    procs = []
    for i, (name, argv) in enumerate(STDOUT_USERS.items()):
        if stdout == "full" and name in ("calibrate", "replay --truth"):
            continue  # their file is written before the report: a report failing after it is exit 11 only
        d = tmp_path / f"c{i}"
        shutil.copytree(in_world.root, d, symlinks=True)
        shell = f'exec timeout -k 3 30 "$@" {redirect}'
        procs.append((name, argv, d, snapshot(d), subprocess.Popen(
            ["sh", "-c", shell, "sh", sys.executable, "-m", "slope_daemon.cli", *argv], cwd=d, env=env,
            text=True, stderr=subprocess.PIPE)))
    failures = []
    for name, argv, d, before, proc in procs:
        _, err = proc.communicate()
        case = Case(name, stdout, tuple(argv), frozenset({11}))
        problem = verdict(case, proc.returncode, err, before, snapshot(d), d)
        if problem is not None:
            failures.append(f"{name} (stdout {stdout}): {problem}")
    assert not failures, "\n".join(failures)
