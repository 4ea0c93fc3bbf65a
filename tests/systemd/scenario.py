#!/usr/bin/python3
"""Guest side of the systemd tier: runs as ``slope-tier-scenario.service`` under systemd 252 (PID 1) in the
user-mode Linux guest, drives ``slope-daemon@vcan0.service`` through each scenario step and records everything
in the results folder (argument 1, the host's writable folder): nothing is asserted here, the host's pytest
module (test_systemd_tier.py) reads the records.

Records:
  events.jsonl      one JSON object per step: name, wall/monotonic time, systemctl show properties, extras
  timeline.jsonl    each change of the unit's ActiveState, SubState, MainPID, NRestarts, Result (polled 2x/s)
  candump-*.log     ``candump -L vcan0,3F0:7FF`` captures (ROAD_SLOPE only), one per phase
  journal-unit.txt  ``journalctl -u slope-daemon@vcan0.service`` (systemd at debug level: notify messages)
  journal-all.txt   the whole journal of this boot; steps.log: what this script did, with timestamps
  done.json         written last: the scenario finished (a missing file means the guest failed)

Standard library only (runs with Debian's /usr/bin/python3; the daemon itself runs from the /opt venv).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

OUT = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/out")
IFACE = "vcan0"
UNIT = f"slope-daemon@{IFACE}.service"
DEVICE = f"sys-subsystem-net-devices-{IFACE}.device"
PROPS = [
    "ActiveState", "SubState", "Result", "MainPID", "ExecMainPID", "ExecMainCode", "ExecMainStatus",
    "StatusText", "NRestarts", "WatchdogUSec", "RestartUSec", "NotifyAccess", "Type",
    "ActiveEnterTimestampMonotonic",
    "InactiveEnterTimestampMonotonic", "ExecMainStartTimestampMonotonic", "ExecMainExitTimestampMonotonic",
    "ExecStart", "DropInPaths", "FragmentPath",
]
WATCHED = ("ActiveState", "SubState", "MainPID", "NRestarts", "Result")
T0 = time.monotonic()


def sh(*cmd: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def step_log(msg: str) -> None:
    line = f"[{time.monotonic() - T0:7.3f}] {msg}"
    print(line, flush=True)
    with (OUT / "steps.log").open("a") as f:
        f.write(line + "\n")


def show(unit: str = UNIT, props: tuple[str, ...] | list[str] = PROPS) -> dict[str, str]:
    r = sh("systemctl", "show", unit, "--property=" + ",".join(props))
    return dict(line.split("=", 1) for line in r.stdout.splitlines() if "=" in line)


def event(step: str, **extra: Any) -> dict[str, Any]:
    e = {"step": step, "wall": time.time(), "mono": time.monotonic(), "props": show(), **extra}
    with (OUT / "events.jsonl").open("a") as f:
        f.write(json.dumps(e) + "\n")
    p = e["props"]
    step_log(f"{step}: {p.get('ActiveState')}/{p.get('SubState')} pid {p.get('MainPID')} "
             f"restarts {p.get('NRestarts')} result {p.get('Result')} status {p.get('StatusText')!r}"
             + "".join(f" {k}={v}" for k, v in extra.items() if k != "proc"))
    return e


class Timeline(threading.Thread):
    """Polls the unit and appends each change of the WATCHED properties, with guest monotonic/wall time."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.stopped = threading.Event()
        self.last: tuple[str, ...] | None = None

    def run(self) -> None:
        with (OUT / "timeline.jsonl").open("a") as f:
            while not self.stopped.is_set():
                mono, wall = time.monotonic(), time.time()
                p = show(props=WATCHED)
                key = tuple(p.get(k, "") for k in WATCHED)
                if key != self.last:
                    self.last = key
                    f.write(json.dumps({"mono": mono, "wall": wall, **p}) + "\n")
                    f.flush()
                time.sleep(0.5)


def wait_for(pred: Any, timeout_s: float, every_s: float = 0.05) -> float | None:
    """Seconds until pred() held, or None after timeout_s."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return time.monotonic() - t0
        time.sleep(every_s)
    return None


def active_new_pid(old_pid: str) -> bool:
    p = show(props=("ActiveState", "SubState", "MainPID"))
    return p.get("ActiveState") == "active" and p.get("MainPID") not in (old_pid, "0")


def device_state() -> str:
    return show(DEVICE, ("ActiveState",)).get("ActiveState", "")


def proc_info(pid: str) -> dict[str, str]:
    """What the kernel says about the daemon process: identity, capabilities, seccomp, open sockets."""
    info: dict[str, str] = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            k, _, v = line.partition(":")
            if k in ("Uid", "Gid", "CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb", "NoNewPrivs", "Seccomp",
                     "Seccomp_filters"):
                info[k] = v.strip()
        fd_dir = f"/proc/{pid}/fd"
        info["fds"] = " ".join(sorted({os.readlink(f"{fd_dir}/{fd}") for fd in os.listdir(fd_dir)}))
        info["cmdline"] = Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ").strip()
    except OSError as exc:
        info["error"] = str(exc)
    r = sh("nsenter", "-t", pid, "-m", "cat", f"/etc/slope-daemon/{IFACE}.toml")
    info["config_in_namespace"] = r.stdout if r.returncode == 0 else f"rc {r.returncode}: {r.stderr.strip()}"
    return info


class Capture:
    """``candump -L vcan0,3F0:7FF`` into candump-NAME.log."""

    def __init__(self, name: str) -> None:
        self.path = OUT / f"candump-{name}.log"
        self.f = self.path.open("wb")
        self.proc = subprocess.Popen(["candump", "-L", f"{IFACE},3F0:7FF"], stdout=self.f,
                                     stderr=subprocess.STDOUT)
        time.sleep(0.2)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.f.close()


def debug(on: bool) -> None:
    """systemd at debug level logs each notification it accepts ("Got notification message ... (READY=1)")."""
    sh("systemd-analyze", "log-level", "debug" if on else "info")
    step_log(f"systemd log level {'debug' if on else 'info'}")


def kill_main(sig: signal.Signals) -> tuple[str, float]:
    """Send sig to the unit's main process; its PID and the monotonic time just before the kill."""
    pid = show(props=("MainPID",))["MainPID"]
    sent = time.monotonic()
    os.kill(int(pid), sig)
    return pid, sent


def kill_and_wait_for_restart(sig: signal.Signals, step: str, name: str, timeout_s: float) -> None:
    """Signal the main process, wait until systemd runs a new one, let it publish for 3 s."""
    old, sent = kill_main(sig)
    event(step, pid=old, sent_mono=sent)
    waited = wait_for(lambda: active_new_pid(old), timeout_s)
    event(f"after-{name}", waited_s=waited)
    time.sleep(3.0)
    event(f"resumed-after-{name}")


def scenario() -> None:
    drive = OUT / "drive.log"
    event("boot", device=device_state(), uptime=Path("/proc/uptime").read_text().split()[0])
    waited = wait_for(lambda: device_state() == "active", 20)
    event("device-active", waited_s=waited, device=device_state())

    cap = Capture("drive")
    debug(True)
    t = time.monotonic()
    r = sh("systemctl", "start", UNIT, timeout=60)
    took = time.monotonic() - t
    time.sleep(1.5)  # the first STATUS= and WATCHDOG=1 at debug level too
    debug(False)
    e = event("start", rc=r.returncode, took_s=took, stderr=r.stderr.strip())
    if e["props"].get("ActiveState") != "active":
        cap.stop()
        return
    # The drive loops (-l i) so that inputs flow through the watchdog and crash restarts until the stop.
    player = subprocess.Popen(["canplayer", "-l", "i", "-I", str(drive), f"{IFACE}=can0"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    event("drive-started")
    time.sleep(5.0)
    pid = show(props=("MainPID",))["MainPID"]
    event("running", proc=proc_info(pid))

    # Watchdog: a hung daemon (SIGSTOP) stops pinging; systemd must kill and restart it.
    kill_and_wait_for_restart(signal.SIGSTOP, "sigstop", "watchdog", 40)
    # Crash: SIGKILL; Restart=on-failure after RestartSec.
    kill_and_wait_for_restart(signal.SIGKILL, "sigkill", "crash", 30)

    # Orderly stop: SIGTERM -> STOPPING=1, exit 0 within a second.
    debug(True)
    t = time.monotonic()
    r = sh("systemctl", "stop", UNIT, timeout=30)
    took = time.monotonic() - t
    debug(False)
    event("stop", rc=r.returncode, took_s=took, requested_mono=t)

    if player.poll() is None:
        player.terminate()
    player.wait(timeout=5)
    cap.stop()
    player_err = player.stderr.read().strip() if player.stderr else ""
    event("drive-ended", canplayer_rc=player.returncode, canplayer_stderr=player_err)

    # BindsTo= the device: deleting vcan0 stops the unit; re-creating it lets `systemctl start` bring it back.
    r = sh("systemctl", "start", UNIT, timeout=60)
    event("start-again", rc=r.returncode)
    t = time.monotonic()
    r = sh("ip", "link", "del", "dev", IFACE)
    waited = wait_for(lambda: show(props=("ActiveState",)).get("ActiveState") in ("inactive", "failed"), 15)
    event("link-deleted", rc=r.returncode, waited_s=waited, requested_mono=t, device=device_state())
    r1 = sh("ip", "link", "add", "dev", IFACE, "type", "vcan")
    r2 = sh("ip", "link", "set", "up", IFACE)
    waited = wait_for(lambda: device_state() == "active", 15)
    event("link-recreated", rc=r1.returncode or r2.returncode, waited_s=waited, device=device_state())
    cap = Capture("recreated")
    t = time.monotonic()
    r = sh("systemctl", "start", UNIT, timeout=60)
    event("start-after-recreate", rc=r.returncode, took_s=time.monotonic() - t, stderr=r.stderr.strip())
    time.sleep(2.0)
    event("publishing-after-recreate")
    r = sh("systemctl", "stop", UNIT, timeout=30)
    cap.stop()
    event("final-stop", rc=r.returncode)


def collect() -> None:
    for name, cmd in {
        "journal-unit.txt": ["journalctl", "-u", UNIT, "-o", "short-monotonic", "--no-pager"],
        "journal-all.txt": ["journalctl", "-b", "-o", "short-monotonic", "--no-pager"],
        "show-final.txt": ["systemctl", "show", UNIT],
        "status-final.txt": ["systemctl", "status", "--no-pager", "-l", UNIT],
        "security.txt": ["systemd-analyze", "security", "--no-pager", UNIT],
        "units.txt": ["systemctl", "list-units", "--all", "--no-pager"],
        "dmesg.txt": ["dmesg"],
    }.items():
        try:
            r = sh(*cmd, timeout=60)
            (OUT / name).write_text(r.stdout + (f"\n[stderr]\n{r.stderr}" if r.stderr else ""))
        except (OSError, subprocess.SubprocessError) as exc:
            (OUT / name).write_text(f"{cmd}: {exc}\n")


def main() -> int:
    error = None
    timeline = Timeline()
    os.nice(10)  # this script and its systemctl/candump children yield the guest's one CPU to the daemon
    try:
        step_log(f"scenario start, systemd {sh('systemctl', '--version').stdout.split()[1]}")
        timeline.start()
        scenario()
    except Exception:  # the record says what broke; the host turns a missing step into a failure
        error = traceback.format_exc()
        step_log("SCENARIO ERROR\n" + error)
    finally:
        timeline.stopped.set()
        timeline.join(timeout=2)
        debug(False)
        collect()
        (OUT / "done.json").write_text(json.dumps({"error": error, "elapsed_s": time.monotonic() - T0}))
        os.sync()
        step_log("scenario done, powering off")
    return 0


if __name__ == "__main__":
    rc = main()
    subprocess.run(["systemctl", "poweroff", "-f"], check=False)
    sys.exit(rc)
