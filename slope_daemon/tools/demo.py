"""``slope-daemon demo``: the real live service on python-can's ``virtual`` bus (or a real interface),
fed in real time by the simulator, watched by a consumer that checks every ROAD_SLOPE frame.

Three parties share one bus: the simulator plays the drive (``sim.play``), the :class:`Service` publishes,
and a consumer thread decodes the output frames (CRC, alive counter) like another ECU would. A line a second
shows time, true slope, the estimate on the bus, sigma, status and frame counts; at the end the metrics
against the simulator's truth.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import threading
import time
from collections import Counter
from typing import TextIO

import can
import numpy as np

from slope_daemon import sim
from slope_daemon.canio.encode import FrameChecker, SlopeFrame
from slope_daemon.config import load_config
from slope_daemon.errors import BusError
from slope_daemon.records import Estimate, Status
from slope_daemon.service.daemon import build_runtime
from slope_daemon.service.loop import Service
from slope_daemon.tools import evaluate as metrics
from slope_daemon.tools.calibrate import sim_calibrator

DEMO_SCENARIO = "demo"
PRINT_EVERY_S = 1.0


class _Consumer:
    """Another ECU on the bus: decodes ROAD_SLOPE frames and checks CRC and counter."""

    def __init__(self, bus: can.BusABC, frame_id: int) -> None:
        self.bus = bus
        self.frame_id = frame_id
        self.checker = FrameChecker()
        self.frames = 0
        self.last: SlopeFrame | None = None
        self._quit = threading.Event()
        self.thread = threading.Thread(target=self._run, name="demo-consumer", daemon=True)

    def _run(self) -> None:
        while not self._quit.is_set():
            msg = self.bus.recv(0.1)
            if msg is not None and msg.arbitration_id == self.frame_id and len(msg.data) == 8:
                self.last = self.checker.check(bytes(msg.data))
                self.frames += 1

    def stop(self) -> None:
        self._quit.set()
        self.thread.join(2.0)


def _line(t_s: float, true_deg: float, frame: SlopeFrame | None, n_in: int, n_out: int) -> str:
    if frame is None:
        est = sig = "     -"
        word = "-"
    else:
        est = f"{frame.slope_deg:6.2f}"
        sig = f"{frame.sigma_deg:5.2f}"
        word = Status(frame.status).word if frame.status <= Status.FAULT else f"reserved {frame.status}"
    return f"{t_s:6.1f}  {true_deg:7.2f}  {est}  {sig}  {word:<14}{n_in:7d}  {n_out:7d}"


def run_demo(iface: str | None = None, seed: int = 1, profile: str = "default", *,
             scenario: str = DEMO_SCENARIO, rate: float = 1.0, out: TextIO | None = None) -> int:
    """Play ``scenario`` (seed ``seed``) through the live service; exit code 0 when it ran."""
    out = out if out is not None else sys.stdout
    drive = sim.simulate(scenario, seed)
    if iface is None:
        interface, channel = "virtual", f"slope-demo-{os.getpid()}"
    else:
        interface, channel = "socketcan", iface
    cfg = load_config(overrides={"bus": {"interface": interface, "channel": channel},
                                 "filter": {"profile": profile}})
    # as a user does once per vehicle: `slope-daemon calibrate` on a flat drive of this (simulated) car
    cal = sim_calibrator(seed)
    cfg = dataclasses.replace(cfg, calibration=cal)
    runtime = build_runtime(cfg)
    try:
        feeder = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
        watcher = can.Bus(interface=interface, channel=channel, receive_own_messages=False,
                          can_filters=[{"can_id": runtime.encoder.frame_id, "can_mask": 0x7FF}])
    except (can.CanError, OSError) as exc:
        raise BusError(f"--iface {channel}: cannot open ({exc})") from exc

    published: list[Estimate] = []
    svc = Service(lambda: runtime, on_publish=published.append)
    consumer = _Consumer(watcher, runtime.encoder.frame_id)
    errors: list[BaseException] = []

    def serve() -> None:
        try:
            svc.run()
        except BaseException as exc:  # re-raised in the main thread below
            errors.append(exc)
            raise

    loop = threading.Thread(target=serve, name="slope-service", daemon=True)
    feeder_drops: Counter[str] = Counter()
    truth_t, truth_deg = drive.truth["t"], drive.truth["slope_deg"]
    t_first = drive.frames[0][0]
    start_wall = time.time()
    print(f"slope-daemon demo: scenario {scenario!r} seed {seed}, profile {profile}, "
          f"{drive.duration_s:.0f} s on {interface} {channel}", file=out)
    print(f"calibration (slope-daemon calibrate on this car's flat-calibration drive): offset "
          f"{cal.accel_offset_mps2:+.3f} m/s^2, body pitch {math.degrees(cal.pitch_gain_rad_per_mps2):.2f} "
          f"deg per m/s^2", file=out)
    print("  time  true deg  est deg  sigma  status            in      out", file=out)
    try:
        loop.start()
        consumer.thread.start()
        next_print = time.monotonic() + PRINT_EVERY_S
        for i, msg in enumerate(sim.play(drive.frames, channel, rate=rate)):
            if i == 0:
                start_wall = msg.timestamp
            try:
                feeder.send(msg)
            except can.CanError as exc:  # e.g. ENOBUFS on a busy vcan0: the car's frame is lost, go on
                feeder_drops[str(exc)[:60]] += 1
            if errors:
                break
            if time.monotonic() >= next_print:
                next_print += PRINT_EVERY_S
                t_sim = (time.time() - start_wall) * rate
                true_deg = float(np.interp(t_first + t_sim, truth_t, truth_deg))
                print(_line(t_sim, true_deg, consumer.last, svc.stats.frames_in, consumer.frames), file=out,
                      flush=True)
        time.sleep(0.2)
    finally:
        svc.stop()
        loop.join(3.0)
        consumer.stop()
        for bus in (feeder, watcher):
            with contextlib.suppress(can.CanError, OSError):
                bus.shutdown()
    if errors:
        raise errors[0]
    _summary(out, published, drive, start_wall, t_first, rate, svc, consumer)
    if feeder_drops:
        print(f"simulated car frames that could not be sent: {sum(feeder_drops.values())} "
              f"({', '.join(feeder_drops)})", file=out)
    return 0


def _summary(out: TextIO, published: list[Estimate], drive: sim.SimResult, start_wall: float, t_first: float,
             rate: float, svc: Service, consumer: _Consumer) -> None:
    if not published:
        print("no estimates were published", file=out)
        return
    t_est = np.array([t_first + (e.t - start_wall) * rate for e in published])  # back to the truth's clock
    table = {"t": t_est, "slope_deg": np.array([e.slope_deg for e in published]),
             "sigma_deg": np.array([e.sigma_deg for e in published]),
             "status": np.array([e.status.word for e in published])}
    m = metrics.evaluate(table, drive.truth)
    statuses = Counter(e.status.word for e in published)
    c = consumer.checker
    print("\nsummary", file=out)
    print(f"frames in {svc.stats.frames_in}, published {svc.stats.frames_out}, received by the consumer "
          f"{consumer.frames} (CRC errors {c.crc_errors}, lost {c.lost_frames}, repeated {c.repeated}), "
          f"tx dropped {svc.stats.tx_dropped}", file=out)
    print("status: " + ", ".join(f"{k} {100 * v / len(published):.0f} %" for k, v in statuses.most_common()),
          file=out)
    print(m.format(), file=out)
