"""``slope-daemon bench``: what the daemon costs on this machine, measured in one run against baselines.

Everything is measured in this process with ``time.perf_counter_ns`` (per call; the timer's own cost is
subtracted), except start-up and memory (a subprocess running the real CLI on python-can's ``virtual`` bus).
Inputs are simulated frames of the example vehicle (100 Hz accelerometer, 50 Hz wheel speeds). End-to-end
latency (kernel timestamp to kernel timestamp, on vcan natively or in the UML guest) is the vcan tier's
benchmark script. The CPU cost of a flood of other IDs is measured only on the virtual bus (software
filter); on SocketCAN the kernel's CAN_RAW_FILTER drops them, and that cost is measured by neither.

Medians are robust on a loaded machine; p99/p99.9 are not (another process taking the core shows up there):
the report prints the load average so a reader can judge.
"""

from __future__ import annotations

import math
import os
import platform
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version

import can

from slope_daemon.bench import stages as st
from slope_daemon.bench import system as sy
from slope_daemon.bench.timing import Timing, cpu_ns
from slope_daemon.tools.progress import Progress

RATES_HZ = {"accel": 100.0, "speed": 50.0, "output": 100.0}  # the example vehicle and the output period
FLOOD_FPS = 2000.0  # frames/s of other IDs on a loaded bus

# Every figure the report prints (tests check each is present with finite numbers).
TIMING_ROWS = (
    "decode ours", "decode cantools decode_simple",
    "filter default on_accel", "filter default on_speed", "filter default estimate",
    "filter paper on_accel", "filter paper on_speed", "filter paper estimate",
    "encode ours", "encode cantools encode",
    "frame floor", "frame ours gc-frozen", "frame ours gc-enabled",
    "frame ours accel", "frame ours speed", "frame floor accel", "frame floor speed",
    "service bookkeeping", "flood reject", "cpu time ours accel", "cpu time ours speed",
    "cpu time floor accel", "cpu time floor speed", "cpu time flood reject",
)
VALUE_ROWS = (
    "ratio decode ours/cantools", "ratio encode ours/cantools", "ratio frame ours/floor",
    "ratio frame ours/floor mean", "gc collections per 1000 frames enabled",
    "gc collections per 1000 frames frozen", "gc longest pause enabled", "gc longest pause frozen",
    "p99.9 gc-enabled", "p99.9 gc-frozen", "gc full collection daemon", "gc full collection daemon unfrozen",
    "cpu ours", "cpu ours wall", "cpu floor", "cpu flood virtual",
    "rss", "hwm", "startup first frame", "startup in-process", "startup cpu", "replay frames/s",
    "replay one hour", "replay one hour cpu", "replay LogReader frames/s", "replay read_log frames/s",
    "replay ours/LogReader",
)


@dataclass(frozen=True)
class Sizes:
    stage_frames: int
    loop_frames: int
    encode_calls: int
    flood_frames: int
    replay_drive_s: float
    run_s: float


FULL = Sizes(stage_frames=36000, loop_frames=60000, encode_calls=30000, flood_frames=30000,
             replay_drive_s=3600.0, run_s=2.0)
QUICK = Sizes(stage_frames=1500, loop_frames=1500, encode_calls=1000, flood_frames=1000,
              replay_drive_s=20.0, run_s=0.3)


@dataclass
class Report:
    lines: list[str] = field(default_factory=list)

    def add(self, text: str = "") -> None:
        self.lines.append(text)

    def timing(self, name: str, t: Timing, note: str = "") -> None:
        self.add(f"| {name} | {t.median_us:.2f} | {t.p99_us:.2f} | {t.p999_us:.2f} | {t.mean_us:.2f} | {t.n} "
                 f"| {note} |")

    def value(self, name: str, value: float, unit: str, target: str = "", verdict: str = "") -> None:
        self.add(f"| {name} | {value:.3f} | {unit} | {target} | {verdict} |")

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


def _version(pkg: str) -> str:
    try:
        return version(pkg)
    except PackageNotFoundError:
        return "not installed"


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def environment() -> list[str]:
    blas = {k: v for k, v in os.environ.items() if k.startswith(("OPENBLAS", "OMP_", "MKL_"))}
    try:
        load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "n/a"
    return [
        f"- CPU: {cpu_model()} ({os.cpu_count()} logical CPUs), {platform.system()} {platform.release()}",
        f"- Python {platform.python_version()} ({platform.python_implementation()}), numpy "
        f"{_version('numpy')}, python-can {_version('python-can')}, cantools {_version('cantools')}",
        f"- BLAS env: {', '.join(f'{k}={v}' for k, v in sorted(blas.items())) or 'none set'}",
        f"- load average (1/5/15 min) at start: {load}",
    ]


def _verdict(ok: bool) -> str:
    return "meets" if ok else "misses"


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.inf


def _cpu_pct(accel_us: float, speed_us: float, extra_us: float = 0.0) -> float:
    """% of one core: mean cost per accelerometer frame (publishing included) and per speed frame x rates."""
    per_s_us = (accel_us + extra_us) * RATES_HZ["accel"] + (speed_us + extra_us) * RATES_HZ["speed"]
    return per_s_us / 1e6 * 100.0


@contextmanager
def _section(r: Report, title: str, header: str) -> Iterator[None]:
    r.add()
    r.add(f"### {title}")
    r.add()
    r.add(header)
    r.add("|" + "---|" * (header.count("|") - 1))
    yield


TIMING_HEADER = "| figure (us) | median | p99 | p99.9 | mean | n | note |"
VALUE_HEADER = "| figure | value | unit | target | verdict |"


def run_bench(quick: bool = False) -> str:
    """Run every in-process measurement and return the report (markdown). ``quick``: few iterations."""
    z = QUICK if quick else FULL
    r = Report()
    r.add(f"## slope-daemon bench{' (quick: few samples, figures indicative only)' if quick else ''}")
    r.add()
    r.lines.extend(environment())
    msgs = st.input_frames(max(z.stage_frames, z.loop_frames))
    stage = msgs[:z.stage_frames]
    v: dict[str, tuple[float, str, str, str]] = {}
    bar = Progress("bench", 3)  # on stderr: the stages, the daemon subprocess, the replay (minutes in all)

    with _section(r, "Stages and per-frame path (us per call)", TIMING_HEADER):
        d_ours, d_cant = st.decode_stage(stage)
        r.timing("decode ours", d_ours, "route + frame checks + bits -> SI (pipeline's decoder)")
        r.timing("decode cantools decode_simple", d_cant, "baseline: all signals of the frame")
        v["ratio decode ours/cantools"] = (_ratio(d_ours.median_us, d_cant.median_us), "x", "", "")
        for profile in ("default", "paper"):
            acc, spd, est = st.filter_stage(stage, profile)
            ok = acc.median_us <= 10.0
            target = f"target <= 10 us median: {_verdict(ok)}" if profile == "default" else ""
            r.timing(f"filter {profile} on_accel", acc, target)
            r.timing(f"filter {profile} on_speed", spd, "")
            r.timing(f"filter {profile} estimate", est, "Estimate for a publish")
        e_ours, e_cant = st.encode_stage(z.encode_calls)
        r.timing("encode ours", e_ours, "struct + CRC-8 + can.Message")
        r.timing("encode cantools encode", e_cant, "baseline: Message.encode + CRC-8 + can.Message")
        v["ratio encode ours/cantools"] = (_ratio(e_ours.median_us, e_cant.median_us), "x", "", "")
        loop = msgs[:z.loop_frames]
        floor = st.floor_loop(loop, "frozen")
        ours_frozen, _ = st.ours_loop(loop, "frozen")
        ours_on, _ = st.ours_loop(loop, "enabled")
        r.timing("frame floor", floor.all, "recv + cantools decode + send pre-encoded (accel frames)")
        r.timing("frame ours gc-frozen", ours_frozen.all, "recv + Pipeline.on_message + Encoder + send")
        r.timing("frame ours gc-enabled", ours_on.all, "the same, collector not frozen")
        r.timing("frame ours accel", ours_frozen.accel, f"{ours_frozen.sent} published")
        r.timing("frame ours speed", ours_frozen.speed, "")
        r.timing("frame floor accel", floor.accel, f"{floor.sent} sent")
        r.timing("frame floor speed", floor.speed, "")
        cpu_ours, _ = st.ours_loop(loop, "frozen", clock=cpu_ns)
        cpu_floor = st.floor_loop(loop, "frozen", clock=cpu_ns)
        r.timing("cpu time ours accel", cpu_ours.accel, "thread CPU time (not wall): the CPU figure's input")
        r.timing("cpu time ours speed", cpu_ours.speed, "")
        r.timing("cpu time floor accel", cpu_floor.accel, "")
        r.timing("cpu time floor speed", cpu_floor.speed, "")
        book = st.service_bookkeeping(stage, z.encode_calls)
        r.timing("service bookkeeping", book, "FrameClock + deadline + clock reads per frame (service loop)")
        flood = st.flood_filter_cost(z.flood_frames)
        r.timing("flood reject", flood, "virtual bus: recv() rejecting one other-ID frame (software filter)")
        flood_cpu = st.flood_filter_cost(z.flood_frames, clock=cpu_ns)
        r.timing("cpu time flood reject", flood_cpu, "the same in thread CPU time")

    ratio = _ratio(ours_frozen.all.median_us, floor.all.median_us)
    v["ratio frame ours/floor"] = (ratio, "x (medians)", "<= 1.3", _verdict(ratio <= 1.3))
    mean_ratio = _ratio(ours_frozen.all.mean_us, floor.all.mean_us)
    v["ratio frame ours/floor mean"] = (mean_ratio, "x (means)", "", "")
    v["gc collections per 1000 frames enabled"] = (ours_on.gc_per_1000, "/1000 frames", "", "")
    v["gc collections per 1000 frames frozen"] = (ours_frozen.gc_per_1000, "/1000 frames", "", "")
    for mode, res in (("enabled", ours_on), ("frozen", ours_frozen)):
        v[f"gc longest pause {mode}"] = (res.gc_pause_max_us, f"us ({res.gc_full} full collections)", "", "")
    v["p99.9 gc-enabled"] = (ours_on.all.p999_us, "us", "", "")
    v["p99.9 gc-frozen"] = (ours_frozen.all.p999_us, "us", "", "")
    cpu = _cpu_pct(cpu_ours.accel.mean_us, cpu_ours.speed.mean_us, book.median_us)
    v["cpu ours"] = (cpu, "% of one core (thread CPU time)", "<= 1.5", _verdict(cpu <= 1.5))
    v["cpu ours wall"] = (_cpu_pct(ours_frozen.accel.mean_us, ours_frozen.speed.mean_us, book.mean_us),
                          "% of one core (from wall-clock means: includes preemption)", "", "")
    v["cpu floor"] = (_cpu_pct(cpu_floor.accel.mean_us, cpu_floor.speed.mean_us), "% of one core", "", "")
    flood_pct = flood_cpu.mean_us * FLOOD_FPS / 1e6 * 100.0
    v["cpu flood virtual"] = (flood_pct, "points (virtual bus, software filter)", "", "")

    bar.advance(frames=z.stage_frames + 2 * z.loop_frames)
    proc = sy.process_figures(_child_frames(msgs), _output_id(), run_s=z.run_s)
    bar.advance()
    v["rss"] = (proc.rss_mb, "MB VmRSS (daemon subprocess, after running)", "<= 60",
                _verdict(proc.rss_mb <= 60))
    v["hwm"] = (proc.hwm_mb, "MB VmHWM (peak)", "<= 60", _verdict(proc.hwm_mb <= 60))
    v["startup first frame"] = (proc.first_frame_s, "s (subprocess launch to first ROAD_SLOPE frame)",
                                "<= 1.5", _verdict(proc.first_frame_s <= 1.5))
    v["startup in-process"] = (proc.first_frame_in_s, "s (interpreter's first line to first frame)", "", "")
    v["gc full collection daemon"] = (proc.gc_full_s * 1e6, f"us (as it runs: {proc.gc_frozen_objects} "
                                      "objects frozen after start-up)", "", "")
    v["gc full collection daemon unfrozen"] = (proc.gc_unfrozen_s * 1e6, f"us (the same {proc.gc_objects} "
                                               "objects not frozen: the spike freeze avoids)", "", "")
    v["startup cpu"] = (proc.first_frame_cpu_s, "s CPU time of the child up to its first frame", "", "")

    rep = sy.replay_figures(z.replay_drive_s)
    bar.advance(frames=rep.frames)
    bar.close()
    fps = rep.ours_fps
    v["replay frames/s"] = (fps, f"frames/s ({rep.frames} frames, {rep.drive_s:.0f} s drive, "
                            f"{rep.rows} rows)", ">= 50000", _verdict(fps >= 50000))
    v["replay one hour"] = (rep.hour_s, "s for one hour of driving", "<= 20", _verdict(rep.hour_s <= 20.0))
    v["replay one hour cpu"] = (rep.hour_cpu_s, "s CPU time for one hour (what an idle core would take)",
                                "<= 20", _verdict(rep.hour_cpu_s <= 20.0))
    v["replay LogReader frames/s"] = (rep.frames / rep.logreader_s, "frames/s (can.LogReader alone)", "", "")
    v["replay read_log frames/s"] = (rep.frames / rep.read_log_s, "frames/s (logs.read_log alone)", "", "")
    v["replay ours/LogReader"] = (_ratio(rep.ours_s, rep.logreader_s), "x (time)", "", "")

    with _section(r, "Totals and ratios", VALUE_HEADER):
        for name in VALUE_ROWS:
            value, unit, target, verdict = v[name]
            r.value(name, value, unit, target, verdict)
    r.add()
    r.add("CPU = mean thread CPU time per frame on the virtual bus (publishing included) x 100 Hz accel "
          "+ 50 Hz speed (+ the service's bookkeeping per frame, median); the kernel's recvmsg/sendmsg and "
          "wake-ups are not in it. Wall-clock p99/p99.9 include preemption by other processes (see load).")
    r.add("cpu flood virtual = the flood's cost on the virtual bus (software filter); on SocketCAN the "
          "kernel's CAN_RAW_FILTER drops those frames, a cost not measured here (nor by the vcan tier).")
    r.add("Numpy floor (ns per call): " + ", ".join(f"{k} {ns:.0f}" for k, ns in st.numpy_floor().items()))
    with suppress(OSError):
        r.add(f"- load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return r.text()


def _child_frames(msgs: list[can.Message]) -> list[tuple[int, bytes]]:
    """An accelerometer and a speed frame from the middle of the drive, for the subprocess feeder."""
    cfg = st.config()
    from slope_daemon.canio.dbc import load_vehicle

    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    ids = [int(vehicle.find_message(ref, "bench").frame_id) for ref in (cfg.accel.message, cfg.speed.message)]
    mid = msgs[len(msgs) // 2:]
    return [next((m.arbitration_id, bytes(m.data)) for m in mid if m.arbitration_id == fid) for fid in ids]


def _output_id() -> int:
    from slope_daemon.canio.encode import Encoder

    return Encoder().frame_id
