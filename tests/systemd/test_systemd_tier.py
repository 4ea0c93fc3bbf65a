"""The shipped unit under real systemd 252 (PID 1 in a user-mode Linux guest), one boot for the module.

scenario.py (in the guest) records; these tests assert on the records: systemctl show properties, the unit's
journal (systemd at debug level around the start and the stop, so accepted notifications are logged) and
``candump -L vcan0,3F0:7FF`` captures, decoded here with slope_daemon.canio.encode (CRC, counter, status).
"""

from __future__ import annotations

import gc
import itertools
import os
import re
import statistics
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import systemd_harness as h

from slope_daemon.canio.encode import FrameChecker, SlopeFrame
from slope_daemon.records import Status

REQUIRE = os.environ.get("SLOPE_REQUIRE_VCAN") == "1"
# tests/run's SLOPE_RESULTS (default tests/.results) + /systemd, unless SLOPE_SYSTEMD_RESULTS names the folder
RESULTS = Path(os.environ.get("SLOPE_SYSTEMD_RESULTS")
               or Path(os.environ.get("SLOPE_RESULTS") or h.REPO / "tests" / ".results") / "systemd")
RESTART_S = 2.0  # RestartSec= of the shipped unit
WATCHDOG_S = 5.0  # WatchdogSec= of the shipped unit
_LINE = re.compile(r"^\((\d+\.\d+)\)\s+(\S+)\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)\s*$")
_JOURNAL = re.compile(r"^\[\s*(\d+\.\d+)\]\s+\S+\s+(.*)$")


@dataclass(frozen=True)
class Out:
    t: float  # kernel receive time (wall clock in the guest), s
    f: SlopeFrame


def frames(r: h.Results, name: str) -> list[Out]:
    checker = FrameChecker()
    out = []
    for line in r.text(f"candump-{name}.log").splitlines():
        m = _LINE.match(line)
        if m and int(m[3], 16) == 0x3F0:
            out.append(Out(float(m[1]), checker.check(bytes.fromhex(m[4]))))
    return out


def journal(r: h.Results) -> list[tuple[float, str]]:
    """(guest monotonic s, message) of journalctl -u slope-daemon@vcan0.service."""
    return [(float(m[1]), m[2]) for m in map(_JOURNAL.match, r.text("journal-unit.txt").splitlines()) if m]


def first(r: h.Results, pattern: str, after: float = 0.0) -> float:
    for t, msg in journal(r):
        if t >= after and re.search(pattern, msg):
            return t
    raise AssertionError(f"no line {pattern!r} after {after:.3f} s in {r.out}/journal-unit.txt")


def between(outs: list[Out], t0: float, t1: float) -> list[Out]:
    return [o for o in outs if t0 <= o.t < t1]


def usec(props: dict[str, str], key: str) -> float:
    return int(props[key]) / 1e6


def measured(what: str, value: str) -> None:
    """A measured value for the tier's closing summary (printed by conftest.py)."""
    h.MEASURED.append(f"{what}: {value}")


@pytest.fixture(scope="module")
def tier() -> Iterator[h.Results]:
    reason = h.unavailable_reason()
    if reason is not None:
        msg = f"systemd tier cannot boot a guest: {reason}"
        if REQUIRE:
            pytest.fail(msg)
        pytest.skip(msg)
    venv = Path(os.environ.get("SLOPE_SYSTEMD_VENV", str(h.UNIT_VENV)))
    timeout_s = float(os.environ.get("SLOPE_SYSTEMD_TIMEOUT", "300"))
    with warnings.catch_warnings():
        # uml.boot leaves linux.uml's stdout pipe to the garbage collector (ResourceWarning, an error here)
        warnings.simplefilter("ignore", ResourceWarning)
        r = h.run_tier(RESULTS.resolve(), venv=venv, timeout_s=timeout_s)
        gc.collect()
    print(f"\nsystemd tier: venv {r.venv_s:.1f} s, guest {r.boot.elapsed_s:.1f} s; results in {r.out}")
    print(r.text("steps.log"))
    if r.boot.timed_out or r.done is None:
        tail = "\n".join(r.boot.console_log.read_text(errors="replace").splitlines()[-40:])
        pytest.fail(f"the systemd guest did not finish (timed out: {r.boot.timed_out}; setup: "
                    f"{r.text('setup-failed').strip() or '-'}); console tail:\n{tail}")
    if r.done.get("error"):
        pytest.fail(f"scenario.py failed in the guest:\n{r.done['error']}")
    yield r


def test_ready_through_sd_notify_with_status_text(tier: h.Results) -> None:
    start = tier.props("start")
    assert tier.ev("start")["rc"] == 0, tier.ev("start")
    assert (start["ActiveState"], start["SubState"]) == ("active", "running")
    assert start["Type"] == "notify" and start["NotifyAccess"] == "main"
    assert start["FragmentPath"] == "/run/systemd/system/slope-daemon@.service"  # the shipped file, unchanged
    pid = start["MainPID"]
    t_ready = first(tier, rf"Got notification message from PID {pid} \(READY=1")
    measured("start", f"systemctl start returned after {tier.ev('start')['took_s']:.2f} s (READY=1 at "
             f"{t_ready - usec(start, 'ExecMainStartTimestampMonotonic'):.2f} s after exec)")
    running = tier.props("running")["StatusText"]
    measured("StatusText while driving", repr(running))
    m = re.match(r"vcan0: (valid|degraded)[^;]*; accel (\d+)/s speed (\d+)/s out (\d+)/s; in \d+ out \d+",
                 running)
    assert m, running
    accel, speed, out = (int(x) for x in m.groups()[1:])
    assert 70 <= accel <= 130 and 35 <= speed <= 65, running  # the drive: accel 100 Hz, speed 50 Hz
    assert 25 <= out <= 60, running  # period_ms = 20 from /etc/slope-daemon/vcan0.toml (a 1 s sample)


def test_publishes_road_slope_while_the_drive_plays(tier: h.Results) -> None:
    outs = frames(tier, "drive")
    healthy = between(outs, tier.ev("drive-started")["wall"], tier.ev("sigstop")["wall"])
    assert len(healthy) > 100, len(outs)
    assert all(o.f.crc_ok for o in outs)
    assert sum(o.f.lost or 0 for o in healthy) == 0
    assert any(o.f.status == Status.VALID for o in healthy)
    gaps = [b.t - a.t for a, b in itertools.pairwise(healthy)]
    period, rate = statistics.median(gaps), (len(healthy) - 1) / (healthy[-1].t - healthy[0].t)
    measured("ROAD_SLOPE before the watchdog test",
             f"{len(healthy)} frames, median period {period * 1e3:.1f} ms, {rate:.1f} frames/s, "
             f"longest gap {max(gaps) * 1e3:.0f} ms, all CRCs ok, no counter gap")
    nominal = h.OUTPUT_PERIOD_MS / 1000
    assert abs(period - nominal) < 0.1 * nominal, period
    assert rate >= 0.8 / nominal, rate  # the slow UML guest delays some frames; none is lost (counter)


def test_hardened_sandbox_still_reads_the_config_and_opens_can(tier: h.Results) -> None:
    proc = tier.ev("running")["proc"]
    uid = int(proc["Uid"].split()[0])
    assert 61184 <= uid <= 65519, proc  # a DynamicUser= uid
    assert all(int(proc[k], 16) == 0 for k in ("CapEff", "CapPrm", "CapBnd", "CapAmb")), proc
    assert proc["NoNewPrivs"] == "1", proc
    assert "socket:" in proc["fds"], proc  # the CAN_RAW socket (and the notify/journal sockets)
    assert proc["config_in_namespace"] == h.CONFIG_TOML, proc
    measured("sandbox", f"uid {uid}, CapEff/CapBnd {proc['CapEff']}/{proc['CapBnd']}, NoNewPrivs "
             f"{proc['NoNewPrivs']}, Seccomp {proc.get('Seccomp')} ({proc.get('Seccomp_filters')} filters), "
             f"fds {proc['fds']}")
    # Read, not just visible: the daemon publishes at its period_ms (20 ms, the default is 10 ms); see
    # test_publishes_road_slope_while_the_drive_plays for the measured period.


def test_watchdog_kills_a_hung_daemon_and_restarts_it(tier: h.Results) -> None:
    before, after = tier.props("sigstop"), tier.props("after-watchdog")
    stop_mono = tier.ev("sigstop")["sent_mono"]
    t_wd = first(tier, r"Watchdog timeout \(limit 5s\)!", stop_mono)
    assert t_wd - stop_mono <= WATCHDOG_S + 0.5
    back = tier.ev("after-watchdog")["waited_s"]
    measured("watchdog", f"timeout {t_wd - stop_mono:.2f} s after SIGSTOP, NRestarts "
             f"{before['NRestarts']} -> {after['NRestarts']}, new PID active {back:.2f} s after SIGSTOP")
    first(tier, r"Failed with result 'watchdog'", stop_mono)
    assert int(after["NRestarts"]) == int(before["NRestarts"]) + 1
    assert after["MainPID"] != before["MainPID"] and after["ActiveState"] == "active"
    resumed = between(frames(tier, "drive"), tier.ev("after-watchdog")["wall"], tier.ev("sigkill")["wall"])
    assert len(resumed) > 50 and all(o.f.crc_ok for o in resumed)
    assert any(o.f.status == Status.VALID for o in resumed)


def test_crash_is_restarted_after_restart_sec(tier: h.Results) -> None:
    before, after = tier.props("sigkill"), tier.props("after-crash")
    kill_mono = tier.ev("sigkill")["sent_mono"]
    t_exit = first(tier, r"Main process exited, code=killed, status=9/KILL", kill_mono)
    t_sched = first(tier, r"Scheduled restart job", t_exit)
    assert RESTART_S - 0.1 <= t_sched - t_exit <= RESTART_S + 1.0, (t_exit, t_sched)
    back = tier.ev("after-crash")["waited_s"]
    measured("crash", f"restart job {t_sched - t_exit:.2f} s after the SIGKILL exit (RestartSec=2s), "
             f"NRestarts {before['NRestarts']} -> {after['NRestarts']}, active {back:.2f} s after SIGKILL")
    assert int(after["NRestarts"]) == int(before["NRestarts"]) + 1
    assert after["MainPID"] != before["MainPID"] and after["ActiveState"] == "active"
    resumed = between(frames(tier, "drive"), tier.ev("after-crash")["wall"], tier.ev("stop")["wall"])
    assert len(resumed) > 50 and all(o.f.crc_ok for o in resumed)


def test_systemctl_stop_ends_it_within_a_second_with_status_0(tier: h.Results) -> None:
    pid = tier.props("resumed-after-crash")["MainPID"]
    stop = tier.props("stop")
    assert tier.ev("stop")["rc"] == 0, tier.ev("stop")
    assert (stop["ActiveState"], stop["Result"]) == ("inactive", "success"), stop
    assert (stop["ExecMainCode"], stop["ExecMainStatus"]) == ("1", "0"), stop  # CLD_EXITED with status 0
    assert stop["ExecMainPID"] == pid, stop
    requested = tier.ev("stop")["requested_mono"]
    t_stopping = first(tier, rf"Got notification message from PID {pid} \(STOPPING=1", requested)
    t_exit = first(tier, r"Main process exited, code=exited, status=0/SUCCESS", requested)
    first(tier, r"Deactivated successfully", t_exit)
    assert t_stopping <= t_exit
    assert t_exit - requested < 1.0, (requested, t_exit)
    measured("stop", f"STOPPING=1 {t_stopping - requested:.2f} s, exit status 0 "
             f"{t_exit - requested:.2f} s after systemctl stop")


def test_binds_to_the_interface_device(tier: h.Results) -> None:
    assert tier.props("start-again")["ActiveState"] == "active"
    gone = tier.ev("link-deleted")
    assert gone["props"]["ActiveState"] == "inactive" and gone["device"] == "inactive", gone
    assert gone["waited_s"] is not None and gone["waited_s"] < 5.0, gone
    back = tier.ev("start-after-recreate")
    assert back["rc"] == 0 and back["props"]["ActiveState"] == "active", back
    outs = frames(tier, "recreated")
    assert len(outs) > 20 and all(o.f.crc_ok for o in outs), len(outs)
    measured("BindsTo", f"inactive {gone['waited_s']:.2f} s after ip link del vcan0; after re-creating it, "
             f"systemctl start took {back['took_s']:.2f} s and {len(outs)} frames followed")
