"""Signals from the first instruction of ``main``: the real entry point, signalled during its start-up."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from slope_daemon import cli, commands
from slope_daemon.service import signals
from slope_daemon.service.daemon import signals_stop
from slope_daemon.service.signals import STARTUP

from .test_reload import ENTRY, write_large_dbc

WORKTREE = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def slow_dbc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A DBC that takes seconds to load: the start-up lasts long enough to be signalled at several points."""
    return write_large_dbc(tmp_path_factory.mktemp("dbc") / "large.dbc")


def _catches(pid: int, sig: int) -> bool:
    """Whether the process has a handler for ``sig`` (``SigCgt`` in /proc): our code is running."""
    for line in Path(f"/proc/{pid}/status").read_text(encoding="ascii").splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    return False


def _spawn(dbc: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": str(WORKTREE)}
    env.pop("NOTIFY_SOCKET", None)
    return subprocess.Popen([ENTRY, "--bustype", "virtual", "--iface", f"sig-{uuid.uuid4().hex[:8]}",
                             "--dbc", str(dbc)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _still_running_after(proc: subprocess.Popen[bytes], seconds: float) -> None:
    try:
        code = proc.wait(seconds)
    except subprocess.TimeoutExpired:
        return
    err = proc.stderr.read().decode() if proc.stderr else ""
    raise AssertionError(f"exited by itself with {code}: {err}")


def _started(proc: subprocess.Popen[bytes]) -> None:
    """Until ``main`` has installed its handlers (before that, the interpreter and its imports run)."""
    deadline = time.monotonic() + 30.0
    while not all(_catches(proc.pid, s) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)):
        assert time.monotonic() < deadline, "main never installed its handlers"
        _still_running_after(proc, 0.002)


@pytest.mark.parametrize("delay_s", [0.0, 0.05, 0.2])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP], ids=lambda s: s.name)
def test_a_signal_during_start_up(slow_dbc: Path, sig: signal.Signals, delay_s: float) -> None:
    """SIGTERM/SIGINT while the config and DBC load: exit 0 at once, not death by the signal; SIGHUP: not
    death either, the daemon goes on (and then stops with exit 0 on SIGTERM)."""
    proc = _spawn(slow_dbc)
    try:
        _started(proc)
        _still_running_after(proc, delay_s)
        proc.send_signal(sig)
        if sig == signal.SIGHUP:
            _still_running_after(proc, 0.1)
            proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        code = proc.wait(30)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
        _out, err = proc.communicate(timeout=10)
    assert code == 0, (code, err.decode())
    assert "Traceback" not in err.decode(), err.decode()
    assert elapsed < 1.0, f"{elapsed:.2f} s to stop"  # the start-up is abandoned, not finished first


@pytest.mark.parametrize("argv", [["evaluate", "/nonexistent/a.csv", "/nonexistent/b.csv"],
                                  ["run", "--config", "/nonexistent/slope.toml"], ["--version"]])
def test_main_gives_the_handlers_back(argv: list[str]) -> None:
    """In process: whatever the command and however it ends, the handlers are the caller's afterwards, and
    so is an alarm the caller set (tests/test_cli_hostile.py guards its cases with one)."""
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGALRM)}
    signal.setitimer(signal.ITIMER_REAL, 600.0)
    try:
        with pytest.raises(SystemExit) if argv == ["--version"] else contextlib.nullcontext():
            assert cli.main(argv) != 0
        assert {s: signal.getsignal(s) for s in before} == before
        assert 590.0 < signal.getitimer(signal.ITIMER_REAL)[0] <= 600.0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)


def test_startup_remembers_a_sighup_for_the_service() -> None:
    before = signal.getsignal(signal.SIGHUP)
    STARTUP.install()
    try:
        assert signal.getsignal(signal.SIGHUP) is not before
        os.kill(os.getpid(), signal.SIGHUP)
        assert STARTUP.take_hup() and not STARTUP.take_hup()  # taken once (signals_stop reloads on it)
    finally:
        STARTUP.restore()
    assert signal.getsignal(signal.SIGHUP) is before


class _Swallows:
    """Raises the signal where Python swallows every exception: in ``__del__`` ("Exception ignored in")."""

    def __init__(self, sig: signal.Signals) -> None:
        self.sig = sig

    def __del__(self) -> None:
        signal.raise_signal(self.sig)  # the handler runs here, and its SystemExit is lost


class _Raises:
    def __del__(self) -> None:
        raise ValueError("not a stop")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_a_swallowed_stop_is_raised_again(monkeypatch: pytest.MonkeyPatch, sig: signal.Signals) -> None:
    """The flaky start-up case, made deterministic: the stop's SystemExit landed in importlib's module-lock
    weakref callback, was printed as "Exception ignored" and the daemon ran on. It is delivered again."""
    lost: list[object] = []
    monkeypatch.setattr(sys, "unraisablehook", lost.append)
    monkeypatch.setattr(signals, "REDELIVER_S", 0.5)  # the asserts below must not be cut short by a stall
    alarm = signal.getsignal(signal.SIGALRM)
    STARTUP.install()
    try:
        assert signal.getsignal(signal.SIGALRM) is alarm  # taken only when a stop comes
        obj = _Swallows(sig)
        del obj  # swallowed, and not reported: no "Exception ignored ... Traceback" on stderr
        assert lost == [] and STARTUP.stop_pending
        other = _Raises()
        del other  # any other swallowed exception is reported as before
        assert len(lost) == 1 and isinstance(lost[0].exc_value, ValueError)  # type: ignore[attr-defined]
        with pytest.raises(SystemExit) as stopped:
            time.sleep(30)  # cut short by the redelivery (REDELIVER_S), which raises in the main thread
        assert stopped.value.code == 0
    finally:
        assert STARTUP.restore()  # the stop, for the caller
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)  # nothing left armed ...
    assert signal.getsignal(signal.SIGALRM) is alarm and sys.unraisablehook == lost.append  # ... or taken
    assert not STARTUP.restore()  # the stop was handed out once


def test_the_service_takes_a_swallowed_stop_over(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stop lost during start-up and not yet redelivered when the service's handlers go in: the service
    stops before its first turn, and the redelivery is cancelled (it would raise inside the loop)."""

    class Svc:
        stopped = reloaded = 0

        def signal_stop(self) -> None:
            self.stopped += 1

        def signal_reload(self) -> None:
            self.reloaded += 1

    monkeypatch.setattr(sys, "unraisablehook", lambda _u: None)
    monkeypatch.setattr(signals, "REDELIVER_S", 30.0)  # not before signals_stop takes the stop over
    svc = Svc()
    STARTUP.install()
    try:
        obj = _Swallows(signal.SIGTERM)
        del obj
        signal.raise_signal(signal.SIGHUP)
        with signals_stop(svc):  # type: ignore[arg-type]
            assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
            assert (svc.stopped, svc.reloaded) == (1, 0)  # the stop wins over the SIGHUP
            assert not STARTUP.stop_pending and not STARTUP.take_hup()
    finally:
        assert not STARTUP.restore()  # taken over: nothing left for the caller
    assert STARTUP.hand_over() == (False, False)  # not installed: nothing


def test_an_offline_command_exits_0_on_a_swallowed_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stop lost while the command line was parsed: the offline command does not start."""
    ran: list[object] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda _u: None)
    monkeypatch.setattr(signals, "REDELIVER_S", 30.0)  # the restore comes first, however slow the parse
    real_parser = cli.build_parser

    def parser_then_lost_stop() -> object:
        obj = _Swallows(signal.SIGTERM)
        del obj
        return real_parser()

    monkeypatch.setattr(cli, "build_parser", parser_then_lost_stop)
    monkeypatch.setattr(commands, "evaluate", ran.append)
    assert cli.main(["evaluate", "/nonexistent/a.csv", "/nonexistent/b.csv"]) == 0
    assert ran == [] and signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0) and not STARTUP.stop_pending


def test_a_stop_while_the_handlers_are_given_back_is_only_remembered(monkeypatch: pytest.MonkeyPatch) -> None:
    """restore() itself can be interrupted: the stop is remembered and returned, nothing raises, and every
    handler is the caller's afterwards."""
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGALRM)}
    STARTUP.install()
    real_signal = signal.signal

    def signal_then_stop(sig: int, handler: object) -> object:
        old = real_signal(sig, handler)  # type: ignore[arg-type]
        if sig == signal.SIGTERM:  # the first handler is back, the others are still ours
            STARTUP._on_stop(signal.SIGINT, None)
        return old

    monkeypatch.setattr(signal, "signal", signal_then_stop)
    assert STARTUP.restore()
    monkeypatch.undo()
    assert {s: signal.getsignal(s) for s in before} == before
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
