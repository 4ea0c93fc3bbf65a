"""A fresh install: the sdist built from this checkout, the wheel built from that sdist (as
``python -m build`` does), installed into a new venv outside the repository, and every subcommand run once
from a folder outside the repository, as a user who typed ``pip install slope-daemon`` would.

No download: the wheel is built without build isolation (hatchling comes with the ``test`` extra) and
installed with ``--no-deps``; the runtime dependencies the wheel declares, and theirs, are linked from the
environment running this test into a folder the fresh venv adds to its path (nothing else of that
environment: no pytest, no matplotlib, no slope_daemon). The test checks that the package it runs is the
wheel's copy inside the fresh venv.
"""

from __future__ import annotations

import contextlib
import importlib.metadata as md
import os
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest
from packaging.requirements import Requirement

REPO = Path(__file__).resolve().parents[1]
TIMEOUT_S = 900.0  # per command: generous, a loaded 2-core machine; no figure depends on the time taken
SHIPPED_DATA = ("slope_daemon/dbc/slope_daemon.dbc", "slope_daemon/dbc/example_vehicle.dbc",
                "slope_daemon/sim/cycles/NOTICE", "slope_daemon/sim/cycles/LICENSE-Apache-2.0.txt",
                "slope_daemon/sim/cycles/wltc_3b.csv", "slope_daemon/sim/cycles/us06.csv",
                "slope_daemon/sim/cycles/TSDC_tripno_42648_cycle.csv")
# variables that would let the fresh venv see this checkout or this environment's data
SCRUBBED_ENV = ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "PYTHONSAFEPATH", "VIRTUAL_ENV",
                "SLOPE_DAEMON_CYCLES", "PYTHONNOUSERSITE", "NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")


def _run(cmd: Sequence[str | Path], cwd: Path, env: dict[str, str] | None = None) -> str:
    """Run ``cmd``; its stdout. A non-zero exit fails the test with the command's output."""
    t0 = time.monotonic()
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True,
                       timeout=TIMEOUT_S, stdin=subprocess.DEVNULL, check=False)
    print(f"{time.monotonic() - t0:6.1f} s  {' '.join(str(c) for c in cmd[:4])}")  # shown on a failure
    if p.returncode != 0:
        pytest.fail(f"{' '.join(map(str, cmd))} exited {p.returncode}\n--- stdout\n{p.stdout[-4000:]}"
                    f"\n--- stderr\n{p.stderr[-4000:]}", pytrace=False)
    return p.stdout


def _runtime_requirements(wheel: Path) -> list[Requirement]:
    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        lines = z.read(meta).decode().splitlines()
    reqs = [Requirement(ln.split(":", 1)[1].strip()) for ln in lines if ln.startswith("Requires-Dist:")]
    return [r for r in reqs if r.marker is None or r.marker.evaluate({"extra": ""})]


def _closure(reqs: Sequence[Requirement]) -> Iterator[md.Distribution]:
    """The installed distributions ``reqs`` need, transitively (markers evaluated for this interpreter)."""
    seen: set[str] = set()
    todo = list(reqs)
    while todo:
        r = todo.pop()
        name = r.name.lower().replace("_", "-")
        if name in seen:
            continue
        seen.add(name)
        dist = md.distribution(r.name)  # PackageNotFoundError: this environment lacks a declared dependency
        yield dist
        todo += [q for q in map(Requirement, dist.requires or ())
                 if q.marker is None or q.marker.evaluate({"extra": ""})]


def _link_dependencies(wheel: Path, dest: Path) -> list[str]:
    """Symlink the top-level entries (modules, packages, .libs, .dist-info) of the wheel's runtime
    dependencies into ``dest``; their names."""
    dest.mkdir()
    names = []
    for dist in _closure(_runtime_requirements(wheel)):
        names.append(dist.metadata["Name"])
        base = Path(str(dist.locate_file("")))
        for f in dist.files or ():
            top = f.parts[0]
            if top in ("..", "__pycache__") or (dest / top).exists():
                continue
            if (base / top).exists():
                (dest / top).symlink_to(base / top)
    return sorted(names)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """(the fresh venv's bin folder, the environment to run it in)."""
    try:
        import hatchling  # noqa: F401
    except ImportError:
        pytest.fail("hatchling is missing: install the test extra (pip install '.[test]')", pytrace=False)
    root = tmp_path_factory.mktemp("fresh-install")
    dist = root / "dist"
    _run([sys.executable, "-m", "hatchling", "build", "-t", "sdist", "-d", dist], cwd=REPO)
    (sdist,) = dist.glob("slope_daemon-*.tar.gz")
    with tarfile.open(sdist) as t:
        in_sdist = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    assert {"pyproject.toml", "README.md", "dbc/slope_daemon.dbc", *SHIPPED_DATA[2:]} <= in_sdist
    # the wheel from the unpacked sdist, so that a file the sdist lacks is missing from the wheel too
    with tarfile.open(sdist) as t:
        if hasattr(tarfile, "data_filter"):
            t.extractall(root / "src", filter="data")
        else:  # an interpreter before the extraction filters (3.11.3 and older)
            t.extractall(root / "src")  # our own sdist
    (src,) = (root / "src").iterdir()
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
          "--wheel-dir", dist, src], cwd=root)
    (wheel,) = dist.glob("slope_daemon-*.whl")
    with zipfile.ZipFile(wheel) as z:
        assert set(SHIPPED_DATA) <= set(z.namelist())

    venv = root / "venv"
    _run([sys.executable, "-m", "venv", venv], cwd=root)
    py = venv / "bin" / "python"
    _run([py, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", wheel], cwd=root)
    deps = _link_dependencies(wheel, root / "deps")
    assert {"numpy", "python-can", "cantools"} <= {d.lower() for d in deps}
    purelib = _run([py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], cwd=root).strip()
    (Path(purelib) / "slope_test_dependencies.pth").write_text(f"{root / 'deps'}\n", encoding="utf-8")

    env = {k: v for k, v in os.environ.items() if k not in SCRUBBED_ENV}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    work = root / "work"
    work.mkdir()
    where = _run([py, "-c", "import slope_daemon, importlib.util as u; print(slope_daemon.__file__); "
                  "print(u.find_spec('pytest'), u.find_spec('matplotlib'))"], cwd=work, env=env).splitlines()
    assert Path(where[0]).resolve().is_relative_to(venv.resolve()), where  # the wheel's copy, not the repo's
    assert not Path(where[0]).resolve().is_relative_to(REPO), where
    assert where[1] == "None None", "the fresh venv sees more than the declared dependencies"
    return venv / "bin", env


def _daemon_until_ready(exe: Path, cwd: Path, env: dict[str, str]) -> str:
    """``slope-daemon --bustype virtual`` (the default command) until it tells systemd READY=1, then SIGTERM:
    the STATUS text it sent. Fails unless it stops with exit 0."""
    with tempfile.TemporaryDirectory(prefix="sd-") as short, \
            socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock_path = Path(short) / "notify"  # a short path: sun_path holds 107 bytes
        sock.bind(str(sock_path))
        sock.settimeout(1.0)
        daemon = subprocess.Popen([str(exe), "--bustype", "virtual", "--iface", f"install-{os.getpid()}"],
                                  cwd=cwd, env=dict(env, NOTIFY_SOCKET=str(sock_path)), text=True,
                                  stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            got: list[str] = []
            give_up = time.monotonic() + TIMEOUT_S  # a guard against a hang, not a figure under test
            while "READY=1" not in got:
                if daemon.poll() is not None or time.monotonic() > give_up:
                    break
                with contextlib.suppress(TimeoutError):
                    got += sock.recv(4096).decode().splitlines()
            daemon.send_signal(signal.SIGTERM)
            out, err = daemon.communicate(timeout=TIMEOUT_S)
        finally:
            if daemon.poll() is None:
                daemon.kill()
                daemon.communicate()
    said = f"exit {daemon.returncode}\n--- stdout\n{out[-3000:]}\n--- stderr\n{err[-3000:]}"
    assert "READY=1" in got, f"the daemon sent no READY=1 ({said})"
    assert daemon.returncode == 0, f"the daemon did not stop cleanly on SIGTERM ({said})"
    return "\n".join(ln for ln in got if ln.startswith("STATUS="))


def test_every_subcommand_runs_from_a_fresh_install(installed: tuple[Path, dict[str, str]],
                                                      tmp_path: Path) -> None:
    bin_dir, env = installed
    exe = bin_dir / "slope-daemon"

    def cli(*args: str | Path) -> str:
        return _run([exe, *args], cwd=tmp_path, env=env)

    # the demo plays its 30 s drive in real time: run it beside the rest
    demo = subprocess.Popen([str(exe), "demo", "--seed", "2"], cwd=tmp_path, env=env, text=True,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        top = cli("--help")
        assert "usage: slope-daemon" in top and "benchmark" in top
        for sub in ("run", "replay", "simulate", "evaluate", "demo", "check", "calibrate", "tune", "bench",
                    "benchmark"):
            assert f"usage: slope-daemon {sub}" in cli(sub, "--help")
        assert "STATUS=" in _daemon_until_ready(exe, tmp_path, env)
        # a flat calibration drive -> a calibrated config, used on a short drive with ramps and stops
        flat = tmp_path / "flat.log"
        cli("simulate", "--scenario", "flat-calibration", "--seed", "3", "--log", flat,
            "--truth", tmp_path / "flat.csv")
        cli("calibrate", flat, "--out", tmp_path / "cal.toml")
        assert "[calibration]" in (tmp_path / "cal.toml").read_text(encoding="utf-8")
        log, truth = tmp_path / "drive.log", tmp_path / "truth.csv"
        cli("simulate", "--scenario", "demo", "--seed", "3", "--log", log, "--truth", truth)
        assert log.stat().st_size > 10_000 and truth.read_text(encoding="utf-8").startswith("t,slope_deg")
        assert "RMSE" in cli("replay", log, "--config", tmp_path / "cal.toml", "--out", tmp_path / "est.csv",
                             "--truth", truth)
        assert "RMSE" in cli("evaluate", tmp_path / "est.csv", truth)
        assert "problem" in cli("check", log, "--config", tmp_path / "cal.toml")
        assert "suggested" in cli("tune", log, "--truth", truth)
        # the suite's scenario on a packaged drive cycle (what needed ../shared/data/cycles before)
        assert "tsdc-trip" in cli("benchmark", "--seeds", "1", "--scenarios", "tsdc-trip", "--profiles",
                                  "default", "--no-calibration", "--jobs", "1")
        assert "slope-daemon bench" in cli("bench", "--quick")
        demo_out, demo_err = demo.communicate(timeout=TIMEOUT_S)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.communicate()
    assert demo.returncode == 0, f"demo exited {demo.returncode}\n{demo_out[-3000:]}\n{demo_err[-3000:]}"
    assert "RMSE" in demo_out
