"""systemd/slope-daemon@.service: the settings the issue asks for, systemd-analyze verify and security."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from slope_daemon.cli import build_parser
from slope_daemon.errors import EXIT_BUG, EXIT_CODES, EXIT_USAGE, BusError

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "slope-daemon@.service"
EXEC = "/opt/slope-daemon/bin/slope-daemon"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed on this machine")


def settings() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    section = ""
    for line in UNIT.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.setdefault(f"{section}.{key}", []).append(value)
    return out


def test_unit_settings() -> None:
    s = settings()
    assert s["Unit.BindsTo"] == ["sys-subsystem-net-devices-%i.device"]
    assert s["Unit.After"] == ["sys-subsystem-net-devices-%i.device"]
    assert s["Service.Type"] == ["notify"]
    assert s["Service.Restart"] == ["on-failure"]
    prevented = {int(x) for x in s["Service.RestartPreventExitStatus"][0].split()}
    assert prevented == {EXIT_USAGE, *(c for name, c in EXIT_CODES.items() if c <= BusError.exit_code)}
    assert EXIT_BUG not in prevented
    assert s["Service.WatchdogSec"] and s["Service.RestartSec"]
    assert s["Service.DynamicUser"] == ["yes"]
    assert s["Service.CapabilityBoundingSet"] == [""]
    assert s["Service.RestrictAddressFamilies"] == ["AF_CAN AF_UNIX"]
    assert "Service.PrivateNetwork" not in s
    argv = shlex.split(s["Service.ExecStart"][0])
    assert argv[0] == EXEC
    assert "/etc/slope-daemon/%i.toml" in argv and "%i" in argv
    args = build_parser().parse_args(argv[1:])  # the command line is one the CLI accepts
    assert args.iface == "%i" and str(args.config) == "/etc/slope-daemon/%i.toml"


def _testable_copy(tmp_path: Path, name: str) -> Path:
    """The unit with ExecStart pointing at an existing program (verify checks that it is executable)."""
    true = shutil.which("true")
    assert true is not None
    path = tmp_path / name
    path.write_text(UNIT.read_text(encoding="utf-8").replace(EXEC, true), encoding="utf-8")
    return path


@needs_analyze
@pytest.mark.parametrize("name", ["slope-daemon@.service", "slope-daemon@vcan0.service"])
def test_systemd_analyze_verify(tmp_path: Path, name: str) -> None:
    assert ANALYZE is not None
    unit = _testable_copy(tmp_path, name)
    r = subprocess.run([ANALYZE, "verify", "--man=no", str(unit)], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == "" and r.stdout.strip() == "", r.stderr + r.stdout  # unknown keys only warn


@needs_analyze
def test_systemd_analyze_security_exposure(tmp_path: Path) -> None:
    assert ANALYZE is not None
    unit = _testable_copy(tmp_path, "slope-daemon@vcan0.service")
    r = subprocess.run([ANALYZE, "security", "--offline=yes", "--no-pager", str(unit)], capture_output=True,
                       text=True, timeout=60, check=False)
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", r.stdout)
    assert m is not None, r.stdout + r.stderr
    assert float(m.group(1)) <= 1.5, r.stdout
