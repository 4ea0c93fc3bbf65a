"""Host side of the systemd tier: build the /opt venv, simulate a drive, write the guest's units, boot
systemd 252 as PID 1 in the user-mode Linux guest (tests/vcan/uml.py) and read what the guest recorded.

The guest (guest-init.sh, then systemd, then scenario.py as a oneshot unit) gets the shipped
``systemd/slope-daemon@.service`` unchanged; the only test additions are its config file
``/etc/slope-daemon/vcan0.toml`` (on a read-only tmpfs copy of /etc) and, when the venv is not the unit's
``/opt/slope-daemon``, an ExecStart= drop-in.

Command line (a manual run; the pytest module does the same)::

    python tests/systemd/systemd_harness.py --out DIR
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(REPO / "tests" / "vcan"))
import uml  # noqa: E402  (tests/vcan/uml.py: the vcan helper's UML harness)

UNIT_FILE = REPO / "systemd" / "slope-daemon@.service"
GUEST_INIT = HERE / "guest-init.sh"
SCENARIO = HERE / "scenario.py"
UNIT_VENV = Path("/opt/slope-daemon")  # what the shipped unit's ExecStart= expects
MEASURED: list[str] = []  # test_systemd_tier.py's measured values, printed by conftest.py at the end
VENV_MARK = ".built-by-slope-systemd-tier"  # we only ever delete a venv that carries this mark
IFACE = "vcan0"
OUTPUT_PERIOD_MS = 20  # in the test's config file: 50 frames/s proves the daemon read it (default is 10 ms)
CONFIG_TOML = f"""# written by tests/systemd for the systemd tier
[bus]
interface = "socketcan"

[output]
period_ms = {OUTPUT_PERIOD_MS}
"""

TARGET = """[Unit]
Description=slope-daemon systemd tier
Wants=systemd-journald.socket systemd-journald.service systemd-udevd.service systemd-udev-trigger.service
Wants=slope-tier-scenario.service
"""

SCENARIO_UNIT = """[Unit]
Description=slope-daemon systemd tier scenario (tests/systemd/scenario.py)
After=systemd-journald.service systemd-udevd.service systemd-udev-trigger.service
# A reference (no job is ever ordered by it) that keeps the stopped daemon unit loaded, so that systemctl show
# still has its ExecMainStatus/Result after `systemctl stop` instead of a garbage-collected blank unit.
After=slope-daemon@vcan0.service

[Service]
Type=oneshot
ExecStart=/usr/bin/python3 /tmp/out/scenario.py /tmp/out
StandardOutput=journal+console
StandardError=journal+console
TimeoutStartSec=infinity
"""


def _env_line(env: dict[str, str]) -> str:
    return " ".join(f'"{k}={v}"' for k, v in env.items())


def unavailable_reason() -> str | None:
    """Why this tier cannot boot its guest here (uml.py's reasons, plus systemd/udev), or None."""
    reason = uml.unavailable_reason()
    if reason is None and not Path("/lib/systemd/systemd").is_file():
        reason = "no /lib/systemd/systemd (apt-get install systemd)"
    if reason is None and not Path("/lib/systemd/systemd-udevd").is_file():
        reason = "no /lib/systemd/systemd-udevd (apt-get install udev)"
    return reason


def build_venv(venv: Path = UNIT_VENV, repo: Path = REPO) -> float:
    """A fresh venv from Debian's /usr/bin/python3 with the package installed from ``repo`` (not editable);
    returns the seconds it took. Refuses to replace a venv this harness did not build."""
    t0 = time.monotonic()
    if venv.exists():
        if not (venv / VENV_MARK).exists():
            raise RuntimeError(f"{venv} exists and was not built by the systemd tier: not replacing it "
                               f"(set SLOPE_SYSTEMD_VENV to another folder under /opt)")
        shutil.rmtree(venv)
    subprocess.run(["/usr/bin/python3", "-m", "venv", str(venv)], check=True)
    (venv / VENV_MARK).write_text(f"built from {repo} by tests/systemd; safe to delete\n")
    r = subprocess.run([str(venv / "bin" / "pip"), "install", "--quiet", str(repo)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        raise RuntimeError(f"pip install {repo} into {venv} failed:\n{r.stdout}\n{r.stderr}")
    venv.chmod(0o755)
    return time.monotonic() - t0


def prepare(out: Path, venv: Path) -> None:
    """The results folder as the guest wants it: drive, scenario, units, /etc additions, systemd env."""
    if out.exists():
        shutil.rmtree(out)
    (out / "units").mkdir(parents=True)
    subprocess.run([str(venv / "bin" / "slope-daemon"), "simulate", "--scenario", "demo", "--seed", "1",
                    "--log", str(out / "drive.log"), "--truth", str(out / "truth.csv")],
                   check=True, capture_output=True, timeout=120)
    shutil.copy(SCENARIO, out / "scenario.py")
    units = out / "units"
    shutil.copy(UNIT_FILE, units / UNIT_FILE.name)
    (units / "slope-tier.target").write_text(TARGET)
    (units / "slope-tier-scenario.service").write_text(SCENARIO_UNIT)
    if venv != UNIT_VENV:
        dropin = units / f"slope-daemon@{IFACE}.service.d"
        dropin.mkdir()
        (dropin / "venv.conf").write_text(
            f"[Service]\nExecStart=\nExecStart={venv}/bin/slope-daemon run --iface %i "
            f"--config /etc/slope-daemon/%i.toml\n")
    conf = out / "etc" / "slope-daemon"
    conf.mkdir(parents=True)
    (conf / f"{IFACE}.toml").write_text(CONFIG_TOML)
    # Guest processes must not use AVX-512 (see tests/vcan/uml_xstate.c): systemd's services get the same
    # environment as the vcan tier's payload.
    sysconf = out / "system.conf.d"
    sysconf.mkdir()
    fpu = uml.guest_fpu_env()
    (sysconf / "slope-tier.conf").write_text(f"[Manager]\nDefaultEnvironment={_env_line(fpu)}\n")
    (out / "guest-env.sh").write_text("".join(f"export {k}={shlex.quote(v)}\n" for k, v in fpu.items()))


@dataclass
class Results:
    """What one guest boot recorded (see scenario.py)."""

    out: Path
    boot: uml.Boot
    venv_s: float
    done: dict[str, Any] | None
    events: dict[str, dict[str, Any]] = field(default_factory=dict)
    timeline: list[dict[str, Any]] = field(default_factory=list)

    def text(self, name: str) -> str:
        p = self.out / name
        return p.read_text(errors="replace") if p.is_file() else ""

    def ev(self, step: str) -> dict[str, Any]:
        if step not in self.events:
            raise AssertionError(f"the guest recorded no step {step!r}; steps.log:\n{self.text('steps.log')}")
        return self.events[step]

    def props(self, step: str) -> dict[str, str]:
        p: dict[str, str] = self.ev(step)["props"]
        return p


def _jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def run_tier(out: Path, *, venv: Path = UNIT_VENV, timeout_s: float = 240.0, echo: bool = False) -> Results:
    """Build the venv, prepare ``out``, boot the guest once, load its records.

    SLOPE_SYSTEMD_REUSE_VENV=1 keeps an existing venv (quick reruns after changing only the tests)."""
    # One tier run at a time per venv (two CI runs on one machine would rebuild it under each other).
    with open(f"{venv}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        venv_s = 0.0 if os.environ.get("SLOPE_SYSTEMD_REUSE_VENV") == "1" else build_venv(venv)
        prepare(out, venv)
        b = uml.boot(GUEST_INIT, out, timeout_s=timeout_s, echo=echo, echo_prefix="systemd-guest| ",
                     host_paths=[REPO, venv])
    return load_results(out, b, venv_s)


def load_results(out: Path, b: uml.Boot, venv_s: float = 0.0) -> Results:
    """The records of a guest run in ``out``."""
    done_p = out / "done.json"
    done = json.loads(done_p.read_text()) if done_p.is_file() else None
    r = Results(out, b, venv_s, done, timeline=_jsonl(out / "timeline.jsonl"))
    for e in _jsonl(out / "events.jsonl"):
        r.events.setdefault(e["step"], e)
    return r


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="results folder (emptied)")
    p.add_argument("--venv", type=Path, default=Path(os.environ.get("SLOPE_SYSTEMD_VENV", UNIT_VENV)))
    p.add_argument("--timeout", type=float, default=240.0)
    a = p.parse_args(argv)
    r = run_tier(a.out.resolve(), venv=a.venv, timeout_s=a.timeout, echo=True)
    print(f"venv {r.venv_s:.1f} s, guest {r.boot.elapsed_s:.1f} s, timed out {r.boot.timed_out}")
    print(f"done: {r.done}")
    print(r.text("steps.log"))
    return 0 if r.done is not None and r.done.get("error") is None else 1


if __name__ == "__main__":
    sys.exit(main())
