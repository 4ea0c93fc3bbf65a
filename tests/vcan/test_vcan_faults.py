"""Faults around the real daemon on vcan0: link down/up, interface deleted and re-created, a flood of other
IDs, and a second interface carrying garbage on the same IDs."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from livedrive import (
    ACCEL_ID,
    CAN_UTILS,
    DEGRADED,
    MAX_GAP_S,
    MIN_VALID_SHARE,
    PERIOD_S,
    SPEED_ID,
    VALID,
    Output,
    Player,
    canplayer,
    capture,
    daemon,
    decode_outputs,
    ip,
    need_iface,
    need_tools,
    not_starved,
    periods,
    read_candump,
    report,
    simulate,
    starved,
)

pytestmark = pytest.mark.vcan
# `cangen -g 0` floods as fast as the CPU allows. The UML guest has one CPU and ~20 us per syscall, so
# there the flood would measure CPU starvation, not the kernel filters: 1 ms gaps (~10x the input rate).
FLOOD_GAP_MS = "1" if os.environ.get("SLOPE_GUEST") == "uml" else "0"


@pytest.fixture(scope="module")
def drive_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    need_tools(*CAN_UTILS)
    need_iface("vcan0")
    log, _ = simulate(tmp_path_factory.mktemp("faults"), "grade-step", 11, first_s=12.0)
    return log


@pytest.fixture
def restore_vcan0(root: None) -> Iterator[None]:
    yield
    if not Path("/sys/class/net/vcan0").exists():
        ip("link", "add", "dev", "vcan0", "type", "vcan")
    ip("link", "set", "up", "vcan0")


def outs_on(cap: Path, iface: str = "vcan0") -> list[Output]:
    return decode_outputs(read_candump(cap, iface))


def valid_after(outs: list[Output], t: float, within_s: float) -> bool:
    return any(t < o.t <= t + within_s and o.status == VALID for o in outs)


def drive_through(
    drive_log: Path, tmp_path: Path, breaking: list[str], repairing: list[list[str]]
) -> tuple[list[Output], int | None, float, Player]:
    """Play the drive; 4 s in run `ip <breaking>`, 1 s later the `ip` repair commands. Returns the outputs,
    the daemon's SIGTERM exit code, the (wall-clock = kernel timestamp) time of the repair, the player."""
    with capture(tmp_path) as cap, daemon(tmp_path) as d:
        player = Player(drive_log)
        player.start()
        time.sleep(4.0)
        ip(*breaking)
        time.sleep(1.0)
        for cmd in repairing:
            ip(*cmd)
        t_back = time.time()
        player.join(timeout=30)
        assert d.alive(), d.log_text()
        rc, _ = d.stop()
        assert any(o.t > t_back for o in outs_on(cap)), "no output after the repair:\n" + d.log_text()[-2000:]
    return outs_on(cap), rc, t_back, player


def test_link_down_up_daemon_survives_and_resumes(
    drive_log: Path, tmp_path: Path, restore_vcan0: None
) -> None:
    outs, rc, t_up, player = drive_through(
        drive_log, tmp_path, ["link", "set", "down", "vcan0"], [["link", "set", "up", "vcan0"]]
    )
    assert rc == 0
    assert player.failed > 0  # the link really was down
    assert valid_after(outs, t_up, 3.0), "not valid again within 3 s of link up"


def test_vcan0_deleted_and_recreated_daemon_resumes(
    drive_log: Path, tmp_path: Path, restore_vcan0: None
) -> None:
    outs, rc, t_back, player = drive_through(
        drive_log,
        tmp_path,
        ["link", "del", "dev", "vcan0"],
        [["link", "add", "dev", "vcan0", "type", "vcan"], ["link", "set", "up", "vcan0"]],
    )
    assert rc == 0
    assert player.failed > 0  # the interface really was gone
    assert valid_after(outs, t_back, 4.0), "not valid again within 4 s of re-creation"


def test_flood_of_other_ids_does_not_disturb_cadence(drive_log: Path, tmp_path: Path) -> None:
    with capture(tmp_path) as cap, daemon(tmp_path) as d:
        player = threading.Thread(target=canplayer, args=(drive_log,), daemon=True)
        player.start()
        time.sleep(2.0)
        flood = subprocess.Popen(
            ["cangen", "vcan0", "-g", FLOOD_GAP_MS, "-I", "100", "-i"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            time.sleep(1.0)  # starting a process costs the guest's CPU for a while: judge the steady flood
            t0 = time.time()
            time.sleep(4.0)
            t1 = time.time()
        finally:
            flood.send_signal(signal.SIGINT)
            flood.wait(timeout=5)
        player.join(timeout=30)
        assert d.alive(), d.log_text()
        d.stop()
    frames = [f for f in read_candump(cap, "vcan0") if t0 <= f.t <= t1]
    n_flood = sum(f.can_id == 0x100 for f in frames)
    n_in = sum(f.can_id in (ACCEL_ID, SPEED_ID) for f in frames)
    assert n_flood > 2 * n_in, f"flood too small: {n_flood} flood frames, {n_in} input frames"
    during = decode_outputs(frames)
    p = periods(during)
    assert len(p) > 100
    report(
        f"flood: {n_flood / (t1 - t0):.0f} frames/s (inputs {n_in / (t1 - t0):.0f}/s); output median "
        f"{np.median(p) * 1e3:.2f} ms, max {p.max() * 1e3:.1f} ms"
    )
    assert abs(float(np.median(p)) - PERIOD_S) <= 0.1 * PERIOD_S, f"median {np.median(p) * 1e3:.2f} ms"
    assert float(p.max()) <= MAX_GAP_S, f"gap {p.max() * 1e3:.1f} ms with {n_flood} flood frames"
    judged = not_starved(during, frames)
    assert len(judged) > 0.5 * len(during)
    assert {o.status for o in judged} <= {VALID, DEGRADED}


def test_garbage_on_vcan1_does_not_affect_vcan0(drive_log: Path, tmp_path: Path) -> None:
    need_iface("vcan1")
    with capture(tmp_path) as cap, daemon(tmp_path) as d:
        junk = [
            subprocess.Popen(
                ["cangen", "vcan1", "-I", ident, "-L", "8", "-D", "r", "-g", "10"],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for ident in ("130", "1A4")
        ]
        try:
            canplayer(drive_log)
        finally:
            for j in junk:
                j.terminate()
                j.wait()
        assert d.alive(), d.log_text()
        d.stop()
    frames = read_candump(cap)
    n_junk = sum(f.iface == "vcan1" for f in frames)
    assert n_junk > 500  # the garbage really was there
    inputs = [f.t for f in frames if f.iface == "vcan0" and f.can_id != 0x3F0]
    outs = [o for o in decode_outputs([f for f in frames if f.iface == "vcan0"]) if inputs[0] + 3.0 < o.t]
    # an input timeout is right where the player itself paused (a starved guest): those frames are excused
    gaps = starved(frames)
    healthy = not_starved([o for o in outs if o.t <= inputs[-1]], frames)
    assert len(healthy) > 0.5 * len(outs)
    assert {o.status for o in healthy} <= {VALID, DEGRADED}
    share = sum(o.status == VALID for o in healthy) / len(healthy)
    report(f"vcan1 garbage: {n_junk} frames; {share:.1%} of vcan0 outputs valid ({len(gaps)} player pauses)")
    assert share >= MIN_VALID_SHARE
    assert all(o.crc_ok for o in outs)
