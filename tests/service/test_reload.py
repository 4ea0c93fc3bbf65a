"""Reloads (SIGHUP) built off the publishing path: the cadence holds through a large DBC, every failure of
any kind keeps the running runtime, an unchanged estimator configuration keeps the estimator's state."""

from __future__ import annotations

import builtins
import contextlib
import gc
import itertools
import logging
import os
import select
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from slope_daemon import resources
from slope_daemon.config import Config, load_config
from slope_daemon.records import Status
from slope_daemon.service.daemon import build_runtime, runtime_builder
from slope_daemon.service.loop import Service
from slope_daemon.service.reload import BUILD_SWITCH_S, Runtime, daemon_thread

from .test_service import T0, FakeBus, FakeClock, Traffic, checked, make_service, one_bus, run_for, traffic

# the console script of the environment these tests run in (the CI's venv, or a developer's)
ENTRY = str(Path(sys.executable).with_name("slope-daemon"))
FILLER_MESSAGES = 10_000


def write_large_dbc(path: Path, messages: int = FILLER_MESSAGES) -> Path:
    """The example vehicle's DBC with ``messages`` more messages (extended IDs, two signals each)."""
    parts = [resources.dbc_path(resources.EXAMPLE_DBC).read_text(encoding="utf-8")]
    parts += [f"BO_ {0x80000000 | (0x10000 + i)} Filler{i}: 8 Vector__XXX\n"
              f' SG_ Filler{i}A : 0|16@1+ (0.1,0) [0|6553.5] "km/h" Vector__XXX\n'
              f' SG_ Filler{i}B : 16|16@1- (0.01,0) [-327.68|327.67] "m/s^2" Vector__XXX\n'
              for i in range(messages)]
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def large_dbc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_large_dbc(tmp_path_factory.mktemp("dbc") / "large.dbc")


@pytest.fixture
def channel() -> str:
    return f"reload-{uuid.uuid4().hex[:8]}"


def errors(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]


# -- the cadence through a reload of a large DBC (real time, python-can's virtual bus) ------------------


def test_large_dbc_reload_keeps_the_cadence(channel: str, large_dbc: Path) -> None:
    bus = {"interface": "virtual", "channel": channel}
    cfg = load_config(overrides={"bus": bus})
    published: list[float] = []
    svc = Service(runtime_builder(cfg, config_loader=lambda: load_config(
        overrides={"bus": bus, "dbc": {"files": [str(large_dbc)]}})),
        on_publish=lambda _e: published.append(time.monotonic()))  # the loop's own clock
    loop = threading.Thread(target=svc.run, daemon=True)
    loop.start()
    try:
        while len(published) < 20:  # running: then the reload
            loop.join(0.01)
        svc.request_reload()
        start = time.monotonic()
        while not svc.stats.reloads and not svc.stats.reload_failures and time.monotonic() - start < 120:
            loop.join(0.05)
        swapped = time.monotonic()
        n = len(published)
        while len(published) < n + 20:  # and publishing on the new runtime
            loop.join(0.01)
    finally:
        svc.stop()
        loop.join(10)
    assert svc.stats.reloads == 1 and svc.runtime is not None and svc.runtime.config is not None
    assert svc.runtime.config.dbc_files == (large_dbc,)
    assert swapped - start > 0.3  # the build took many output periods ...
    during = [t for t in published if start - 0.05 <= t <= swapped + 0.1]
    gaps = [(round(a - start, 3), round((b - a) * 1000))
            for a, b in itertools.pairwise(during) if b - a > 0.03]
    # built on the loop: seconds without a frame. Off it, what remains is the GIL held in one piece by
    # cantools while it frees its parse of the file (~50 ms on a loaded 2-core machine, see the report)
    assert not [g for g in gaps if g[1] >= 100], f"gaps (s after the SIGHUP, ms): {gaps}"


# -- every failure keeps the running runtime (fake clock) -----------------------------------------------


def _exception_kinds() -> list[type[BaseException]]:
    """Every built-in exception type that takes a message (what a build could raise)."""
    kinds = []
    for obj in vars(builtins).values():
        if isinstance(obj, type) and issubclass(obj, BaseException):
            with contextlib.suppress(TypeError):
                obj("boom")
                kinds.append(obj)
    return kinds


@pytest.mark.parametrize("kind", _exception_kinds(), ids=lambda k: k.__name__)
def test_any_exception_in_a_build_keeps_the_running_runtime(channel: str, kind: type[BaseException],
                                                            caplog: pytest.LogCaptureFixture) -> None:
    cfg = load_config(overrides={"bus": {"interface": "virtual", "channel": channel}})
    clock = FakeClock()
    buses: list[FakeBus] = []
    builds = [0]

    def build() -> Runtime:
        builds[0] += 1
        if builds[0] == 2:
            raise kind("boom")
        return build_runtime(cfg)

    svc = make_service(clock, build, bus_factory=one_bus(clock, buses))
    clock.at(T0 + 0.5, svc.request_reload)
    clock.at(T0 + 0.9, lambda: seen.append(svc.runtime))
    clock.at(T0 + 1.0, svc.request_reload)  # and the next reload works
    seen: list[Runtime | None] = []
    first: list[Runtime | None] = []
    clock.at(T0 + 0.1, lambda: first.append(svc.runtime))
    run_for(svc, clock, 1.5)
    assert svc.stats.reload_failures == 1 and svc.stats.reloads == 1
    assert seen == first  # the failed reload changed nothing
    assert errors(caplog) == [f"reload failed, keeping the running configuration: {kind.__name__}: "
                              f"{kind('boom')}"]
    times = [t for t, _d, _f in checked(buses[0].sent)]
    assert max(b - a for a, b in itertools.pairwise(times)) < 0.02 and times[-1] > T0 + 1.45


def _nested(depth: int) -> str:
    return "x = " + "[" * depth + "]" * depth + "\n"


def _tables(depth: int) -> str:
    return "x = " + "{ a = " * depth + "1" + " }" * depth + "\n"


Hostile = Callable[[Path, Path], str]  # makes the config (or its DBC) hostile; the file the error names


def _write(text: str | bytes) -> Hostile:
    def make(toml: Path, _dbc: Path) -> str:
        toml.write_bytes(text.encode() if isinstance(text, str) else text)
        return str(toml)
    return make


def _fifo(which: int) -> Hostile:
    def make(toml: Path, dbc: Path) -> str:
        path = (toml, dbc)[which]
        path.unlink()
        os.mkfifo(path)
        return str(path)
    return make


def _dbc_is(target: Callable[[Path], Path]) -> Hostile:
    def make(toml: Path, _dbc: Path) -> str:
        toml.write_text(f'[dbc]\nfiles = ["{target(toml)}"]\n', encoding="utf-8")
        return str(target(toml))
    return make


def _dbc_bytes(data: bytes) -> Hostile:
    def make(_toml: Path, dbc: Path) -> str:
        dbc.write_bytes(data)
        return str(dbc)
    return make


def _config_dir(toml: Path, _dbc: Path) -> str:
    toml.unlink()
    toml.mkdir()
    return str(toml)


def _config_gone(toml: Path, _dbc: Path) -> str:
    toml.unlink()
    return str(toml)


HOSTILE: dict[str, tuple[Hostile, bool]] = {  # name: (make it hostile, the read may block)
    **{f"arrays nested {d}": (_write(_nested(d)), False) for d in (1_000, 5_000, 50_000)},
    **{f"tables nested {d}": (_write(_tables(d)), False) for d in (1_000, 5_000)},
    "not toml": (_write("[[[\n"), False),
    "bad value": (_write("[output]\nperiod_ms = 0\n"), False),
    "unknown key": (_write("[output]\nnope = 1\n"), False),
    "binary": (_write(bytes(range(256)) * 4), False),
    "config is a directory": (_config_dir, False),
    "config is gone": (_config_gone, False),
    "config is a fifo": (_fifo(0), True),
    "dbc is a fifo": (_fifo(1), True),
    "dbc is a directory": (_dbc_is(lambda toml: toml.parent), False),
    "dbc is gone": (_dbc_is(lambda toml: toml.parent / "gone.dbc"), False),
    "dbc is /dev/null": (_dbc_is(lambda _toml: Path("/dev/null")), False),
    "dbc garbage": (_dbc_bytes(b"\xff\x00BO_ x\n" * 100), False),
    "dbc without the inputs": (_dbc_bytes(b'VERSION ""\n'), False),
}


def first_free(clock: FakeClock) -> Callable[[Callable[[], None]], None]:
    """A ``spawn``: the first reload's build in a thread the fake clock does not wait for (it may block),
    the next ones as :meth:`FakeClock.spawn` (the clock stands still while they run)."""
    spawns = [0]

    def spawn(target: Callable[[], None]) -> None:
        spawns[0] += 1
        (daemon_thread if spawns[0] == 1 else clock.spawn)(target)

    return spawn


@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_reload_keeps_the_running_config(name: str, channel: str, tmp_path: Path,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    """The config file, or the DBC it names, turns hostile; SIGHUP: one ERROR naming the file, the running
    runtime stays and publishes; once the files are good again the next reload works."""
    dbc = tmp_path / "vehicle.dbc"
    dbc.write_bytes(resources.dbc_path(resources.EXAMPLE_DBC).read_bytes())
    toml = tmp_path / "slope.toml"
    good = f'[dbc]\nfiles = ["{dbc}"]\n'
    toml.write_text(good, encoding="utf-8")
    over: dict[str, dict[str, Any]] = {"bus": {"interface": "virtual", "channel": channel}}
    cfg = load_config(toml, overrides=over)
    make_hostile, blocks = HOSTILE[name]
    clock = FakeClock()
    buses: list[FakeBus] = []
    extra: dict[str, Any] = {"spawn": first_free(clock), "reload_timeout_s": 1.0} if blocks else {}
    svc = make_service(clock, runtime_builder(cfg, config_loader=lambda: load_config(toml, overrides=over)),
                       bus_factory=one_bus(clock, buses), reload_what=f"{toml} (DBC {dbc})", **extra)
    running: list[Runtime | None] = []
    after: list[Runtime | None] = []
    named: list[str] = []

    def repair() -> None:
        for path in (toml, dbc):
            if path.is_fifo():  # let a build blocked opening it go (its outcome is discarded)
                os.close(os.open(path, os.O_RDWR | os.O_NONBLOCK))
            if path.is_dir():
                path.rmdir()
            elif path.exists() or path.is_fifo():
                path.unlink()
        dbc.write_bytes(resources.dbc_path(resources.EXAMPLE_DBC).read_bytes())
        toml.write_text(good, encoding="utf-8")

    def spoil() -> None:
        running.append(svc.runtime)
        named.append(make_hostile(toml, dbc))

    clock.at(T0 + 0.4, spoil)
    clock.at(T0 + 0.5, svc.request_reload)
    clock.at(T0 + 2.0, lambda: after.append(svc.runtime))
    clock.at(T0 + 2.5, repair)
    clock.at(T0 + 2.6, svc.request_reload)
    try:
        run_for(svc, clock, 4.0)
    finally:
        repair()
    assert after == running and svc.stats.reload_failures == 1, name
    assert svc.stats.reloads == 1  # repaired: the next reload works (a blocked one does not hold it up)
    logged = errors(caplog)
    assert len(logged) == 1 and logged[0].startswith("reload failed, keeping the running configuration: ")
    assert Path(named[0]).name in logged[0], logged  # the file (DBC files by their name)
    times = [t for t, _d, _f in checked(buses[0].sent)]
    assert max(b - a for a, b in itertools.pairwise(times)) < 0.02 and times[-1] > T0 + 3.9


# -- what a reload keeps ----------------------------------------------------------------------------------


def _statuses_around(cfg: Config, new_cfg: Config, channel: str) -> tuple[list[int], Service]:
    """Fed 3 s, reloaded at 2 s from ``cfg`` to ``new_cfg``: the statuses in the 0.6 s after the reload."""
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []
    svc = make_service(clock, runtime_builder(cfg, config_loader=lambda: new_cfg),
                       bus_factory=one_bus(clock, buses, lambda: feed))
    feed[:] = traffic(svc.clock.offset_s, 3.0)
    clock.at(T0 + 2.0, svc.request_reload)
    run_for(svc, clock, 3.0)
    frames = checked([sent for bus in buses for sent in bus.sent])
    assert all(f.status == Status.VALID for t, _d, f in frames if T0 + 1.5 < t < T0 + 2.0)  # valid before
    assert svc.stats.reloads == 1
    return [f.status for t, _d, f in frames if T0 + 2.0 <= t < T0 + 2.6], svc


@pytest.mark.parametrize("change", [{}, {"bus": {"bitrate": 500_000}}, {"output": {"frame_id": 0x3F1}},
                                    {"output": {"period_ms": 20}}], ids=str)
def test_an_unchanged_estimator_configuration_stays_valid(channel: str, change: dict[str, Any]) -> None:
    """The same config, or one that changes nothing the estimator depends on: VALID right after the reload
    (no INIT), the estimator object kept."""
    over: dict[str, dict[str, Any]] = {"bus": {"interface": "virtual", "channel": channel}}
    cfg = load_config(overrides=over)
    new = load_config(overrides={**over, **{k: {**over.get(k, {}), **v} for k, v in change.items()}})
    before = build_runtime(cfg).pipeline.estimator
    after, svc = _statuses_around(cfg, new, channel)
    assert after and set(after) == {Status.VALID}, after
    assert svc.runtime is not None and type(svc.runtime.pipeline.estimator) is type(before)


@pytest.mark.parametrize("change", [{"filter": {"alpha": 0.3}}, {"calibration": {"accel_offset_mps2": 0.01}},
                                    {"accel": {"scale": 1.01}}], ids=str)
def test_a_changed_estimator_configuration_restarts_it(channel: str, change: dict[str, Any]) -> None:
    over: dict[str, dict[str, Any]] = {"bus": {"interface": "virtual", "channel": channel}}
    cfg = load_config(overrides=over)
    after, _svc = _statuses_around(cfg, load_config(overrides={**over, **change}), channel)
    assert Status.INIT in after and after[-1] == Status.VALID, after  # restarted: INIT, then VALID


def test_a_reload_gives_a_kept_pipeline_the_new_valid_sigma(channel: str) -> None:
    """``[output] valid_sigma_deg`` changes no timing, so the whole pipeline is kept, with the new threshold:
    0.05 deg is below default's sigma, DEGRADED "uncertain" from the swap on (no INIT: same estimator)."""
    over: dict[str, dict[str, Any]] = {"bus": {"interface": "virtual", "channel": channel}}
    cfg = load_config(overrides=over)
    after, svc = _statuses_around(cfg, load_config(overrides={**over, "output": {"valid_sigma_deg": 0.05}}),
                                  channel)
    assert after[-1] == Status.DEGRADED and Status.INIT not in after, after
    assert svc.runtime is not None and svc.runtime.pipeline.valid_sigma_rad == pytest.approx(0.05 / 57.29578)


def test_a_reload_asked_for_during_a_build_runs_after_it(channel: str) -> None:
    """Two SIGHUPs while one build runs: one more build after it (it may read newer files), not two."""
    cfg = load_config(overrides={"bus": {"interface": "virtual", "channel": channel}})
    clock = FakeClock()
    release = threading.Event()
    builds = [0]

    def build() -> Runtime:
        builds[0] += 1
        if builds[0] == 2:
            release.wait(30)  # the first reload's build is slow
        return build_runtime(cfg)

    svc = make_service(clock, build, spawn=first_free(clock), bus_factory=one_bus(clock, []))
    clock.at(T0 + 0.2, svc.request_reload)
    clock.at(T0 + 0.3, svc.request_reload)
    clock.at(T0 + 0.4, svc.request_reload)
    clock.at(T0 + 0.5, release.set)
    run_for(svc, clock, 30.0)  # the fake clock races ahead of the first build: long enough for it
    assert builds[0] == 3 and svc.stats.reloads == 2 and svc.stats.reload_failures == 0


# -- the real process -------------------------------------------------------------------------------------


def _lines(proc: subprocess.Popen[bytes], n: int, timeout_s: float = 20.0) -> list[bytes]:
    """The next ``n`` lines the process prints (fails after ``timeout_s`` without them)."""
    assert proc.stdout is not None
    got: list[bytes] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n:
        ready, _w, _x = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
        assert ready, f"{len(got)} of {n} lines; exit {proc.poll()}"
        line = proc.stdout.readline()
        assert line, f"stdout closed after {len(got)} of {n} lines; exit {proc.wait(10)}"
        got.append(line)
    return got


@pytest.mark.parametrize("which", ["config", "dbc"])
def test_process_reload_blocked_on_a_fifo_keeps_publishing_and_stops(which: str, tmp_path: Path,
                                                                     channel: str) -> None:
    """The config, or its DBC, replaced by a FIFO that nobody writes; SIGHUP: the daemon keeps printing its
    estimates (--listen-only) and SIGTERM still ends it with exit 0 at once."""
    dbc = tmp_path / "vehicle.dbc"
    dbc.write_bytes(resources.dbc_path(resources.EXAMPLE_DBC).read_bytes())
    toml = tmp_path / "slope.toml"
    toml.write_text(f'[dbc]\nfiles = ["{dbc}"]\n', encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen([ENTRY, "--config", str(toml), "--bustype", "virtual",
                             "--iface", channel, "--listen-only"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        _lines(proc, 20)
        fifo = toml if which == "config" else dbc
        fifo.unlink()
        os.mkfifo(fifo)
        proc.send_signal(signal.SIGHUP)
        _lines(proc, 100)  # a second of estimates after the SIGHUP: publishing on the old runtime
        assert proc.poll() is None
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(10)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
        _out, err = proc.communicate(timeout=10)
    assert code == 0 and elapsed < 1.0, (code, elapsed, err.decode())
    assert "Traceback" not in err.decode() and "CRITICAL" not in err.decode(), err.decode()


def test_a_stop_during_a_build_leaves_the_collector_as_it_was(channel: str) -> None:
    """Stopped while a reload's build blocks: run returns, and gc and the switch interval are restored."""
    cfg = load_config(overrides={"bus": {"interface": "virtual", "channel": channel}})
    clock = FakeClock()
    release = threading.Event()
    builds = [0]

    def build() -> Runtime:
        builds[0] += 1
        if builds[0] == 2:
            release.wait(30)  # blocked (a FIFO)
        return build_runtime(cfg)

    switch_s = sys.getswitchinterval()
    svc = make_service(clock, build, spawn=daemon_thread, bus_factory=one_bus(clock, []))
    clock.at(T0 + 0.2, svc.request_reload)
    clock.at(T0 + 0.3, lambda: seen.append((gc.isenabled(), sys.getswitchinterval())))
    seen: list[tuple[bool, float]] = []
    try:
        run_for(svc, clock, 0.5)
    finally:
        release.set()
    assert seen == [(False, BUILD_SWITCH_S)] and builds[0] == 2 and svc.stats.reloads == 0
    assert gc.isenabled() and sys.getswitchinterval() == switch_s
