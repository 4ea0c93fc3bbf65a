"""Whole-program measurements for :mod:`.run`: replay throughput of a simulated drive, and the
daemon's start-up time and resident memory in a subprocess on python-can's ``virtual`` bus.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import can

from slope_daemon.canio.logs import ReadStats, read_log
from slope_daemon.config import load_config
from slope_daemon.tools.replay import run_replay

REPLAY_SCENARIO = "wltc-hills"  # 30 min of a real drive cycle on hills; looped to one hour


@dataclass(frozen=True)
class ReplayFigures:
    drive_s: float  # simulated drive length, s
    frames: int
    rows: int  # estimates written
    ours_s: float  # run_replay end to end (read, parse, pipeline, CSV), s
    ours_cpu_s: float  # the same in process CPU time, s
    read_log_s: float  # our log reader alone
    logreader_s: float  # python-can's can.LogReader alone (baseline)

    @property
    def ours_fps(self) -> float:
        return self.frames / self.ours_s

    @property
    def hour_s(self) -> float:
        """Replay time of one hour of this drive, s."""
        return self.ours_s * 3600.0 / self.drive_s

    @property
    def hour_cpu_s(self) -> float:
        return self.ours_cpu_s * 3600.0 / self.drive_s


def write_drive(path: Path, drive_s: float, seed: int = 1) -> tuple[int, float]:
    """A candump log of at least ``drive_s`` seconds: the scenario repeated end to end (it starts and ends
    at rest). Returns (frames, drive length s)."""
    from slope_daemon.sim import simulate, write_candump

    scenario = REPLAY_SCENARIO if drive_s > 300.0 else "highway-hills"
    sim = simulate(scenario, seed)
    span = sim.duration_s + 0.01
    frames: list[tuple[float, int, bytes]] = []
    rep = 0
    while rep * span < drive_s:
        frames.extend((t + rep * span, fid, data) for t, fid, data in sim.frames)
        rep += 1
    length = min(drive_s, rep * span)
    end = sim.start_time_s + length
    frames = [f for f in frames if f[0] < end]
    write_candump(frames, path)
    return len(frames), length


def replay_figures(drive_s: float) -> ReplayFigures:
    cfg = load_config(None, preset=None, overrides={})
    with tempfile.TemporaryDirectory(prefix="slope-bench-") as tmp:
        log = Path(tmp) / "drive.log"
        frames, length = write_drive(log, drive_s)
        out = Path(tmp) / "est.csv"
        a, c = time.perf_counter(), time.process_time()
        with out.open("w", encoding="utf-8") as fh:
            result = run_replay(cfg, log, fh)
        ours, ours_cpu = time.perf_counter() - a, time.process_time() - c
        a = time.perf_counter()
        n_ours = sum(1 for _ in read_log(log, ReadStats()))
        read_s = time.perf_counter() - a
        a = time.perf_counter()
        reader = can.LogReader(str(log))
        try:
            n_base = sum(1 for _ in reader)
        finally:
            reader.stop()
        base = time.perf_counter() - a
    if not n_ours == n_base == frames == result.read.frames:
        raise RuntimeError(f"replay bench: frame counts differ ({frames}, {n_ours}, {n_base})")
    return ReplayFigures(length, frames, result.rows, ours, ours_cpu, read_s, base)


# The child: a feeder thread on the virtual bus, then the real CLI (``slope-daemon --bustype virtual``) in the
# main thread; the feeder notes the first ROAD_SLOPE frame, reads /proc/self/status after ``run_s`` and
# stops the daemon with SIGTERM (its own handler: exit 0).
_CHILD = r"""
import json, os, signal, sys, threading, time
T0 = time.perf_counter()
import can
CH, RUN_S, OUT_ID = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
FRAMES = [(int(i), bytes.fromhex(d)) for i, d in json.loads(sys.argv[4])]  # [accel, speed]
info = {}
ready = threading.Event()

def status():
    with open("/proc/self/status") as fh:
        return {k: int(v.split()[0]) for k, v in (ln.split(":", 1) for ln in fh) if k in ("VmRSS", "VmHWM")}

def feeder():
    bus = can.Bus(interface="virtual", channel=CH)
    ready.set()
    accel, speed = (can.Message(arbitration_id=i, data=d, check=False) for i, d in FRAMES)
    k, t_next, t_end = 0, time.monotonic(), None
    while t_end is None or time.monotonic() < t_end:
        msg = bus.recv(max(0.0, t_next - time.monotonic()))
        if msg is not None and msg.arbitration_id == OUT_ID and "first_s" not in info:
            info["first_s"] = time.perf_counter() - T0
            info["first_wall"] = time.time()
            info["first_cpu"] = time.process_time()
            t_end = time.monotonic() + RUN_S
        if time.monotonic() >= t_next:
            bus.send(accel)
            if k % 2 == 0:
                bus.send(speed)
            k += 1
            t_next += 0.01
    info.update(status())
    info["frames_in"] = k
    import gc
    info["gc_frozen_objects"] = gc.get_freeze_count()  # what the service froze after start-up
    t = time.perf_counter()
    gc.collect()  # a full collection as the running daemon would see one
    info["gc_full_s"] = time.perf_counter() - t
    gc.unfreeze()  # the same heap without the freeze (what it costs when nothing is frozen)
    gc.collect()
    info["gc_objects"] = len(gc.get_objects())
    t = time.perf_counter()
    gc.collect()
    info["gc_unfrozen_s"] = time.perf_counter() - t
    print("BENCH " + json.dumps(info), flush=True)
    bus.shutdown()
    os.kill(os.getpid(), signal.SIGTERM)

threading.Thread(target=feeder, daemon=True).start()
ready.wait()
from slope_daemon.cli import main
sys.exit(main(["--log-level", "WARNING", "--bustype", "virtual", "--iface", CH]))
"""


@dataclass(frozen=True)
class ProcessFigures:
    first_frame_s: float  # process start (Popen) to the first ROAD_SLOPE frame on the bus, s
    first_frame_in_s: float  # the same from the interpreter's first statement (imports included), s
    first_frame_cpu_s: float  # CPU time the child had used by then (all threads), s
    rss_mb: float  # VmRSS after running, MB
    hwm_mb: float  # VmHWM (peak resident), MB
    exit_code: int
    gc_frozen_objects: int  # objects the service froze (gc.freeze()) after start-up
    gc_full_s: float  # one full collection in the running daemon, s
    gc_objects: int  # objects the collector tracks in the daemon when nothing is frozen
    gc_unfrozen_s: float  # one full collection of all of them, s (the spike a daemon without freeze risks)


def process_figures(frames: list[tuple[int, bytes]], out_id: int, run_s: float = 2.0,
                    timeout_s: float = 60.0) -> ProcessFigures:
    """Start the daemon in a subprocess on a private virtual channel (python-can's virtual bus does not cross
    processes, so the feeder runs in the child, in a thread: 100 Hz ``frames[0]``, 50 Hz ``frames[1]``)."""
    channel = f"bench{os.getpid()}"
    arg = json.dumps([(fid, data.hex()) for fid, data in frames])
    launched = time.time()
    proc = subprocess.run([sys.executable, "-c", _CHILD, channel, str(run_s), str(out_id), arg],
                          capture_output=True, text=True, timeout=timeout_s, check=False)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH ")), None)
    if line is None:
        raise RuntimeError(f"bench child failed (exit {proc.returncode}): {proc.stderr.strip()[-500:]}")
    info = json.loads(line[6:])
    return ProcessFigures(info["first_wall"] - launched, info["first_s"], info["first_cpu"],
                          info["VmRSS"] / 1024.0, info["VmHWM"] / 1024.0, proc.returncode,
                          info["gc_frozen_objects"], info["gc_full_s"], info["gc_objects"],
                          info["gc_unfrozen_s"])
