"""Latency benchmark (not a test): accel input frame kernel timestamp -> the ROAD_SLOPE frame it caused.

    .venv/bin/python tests/vcan/bench_latency.py [--seconds 35]

Use the venv's python (tests/run installs the package there): the `slope-daemon` next to that interpreter
is measured. Runs natively where vcan0 exists, otherwise boots the user-mode Linux guest (tests/vcan/uml.py)
and runs itself there. Prints p50/p99/p99.9 and the environment. Each accel frame (100 Hz) advances the
estimator and triggers one output frame; its latency is the output's kernel timestamp minus the input's,
both from one `candump -L any` capture.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def measure(seconds: float) -> int:
    import numpy as np
    from livedrive import ACCEL_ID, OUT_ID, canplayer, capture, daemon, read_candump, simulate

    with tempfile.TemporaryDirectory() as tmp:
        wd = Path(tmp)
        log, _ = simulate(wd, "highway-hills", 5, first_s=seconds)
        with capture(wd, "bench") as cap, daemon(wd) as d:
            time.sleep(0.5)
            canplayer(log)
            d.stop()
        frames = read_candump(cap, "vcan0")
    lat, pending = [], None
    for f in frames:
        if f.can_id == ACCEL_ID:
            pending = f.t
        elif f.can_id == OUT_ID and pending is not None:
            lat.append(f.t - pending)
            pending = None
    a = np.array(lat) * 1e3
    env = "UML guest" if os.environ.get("SLOPE_GUEST") == "uml" else "native"
    print(f"environment: {env}, kernel {platform.release()}, python {platform.python_version()}")
    print(f"accel frames -> outputs: {len(a)} pairs over {seconds:.0f} s")
    print(
        "latency ms: p50 {:.3f}  p99 {:.3f}  p99.9 {:.3f}  max {:.3f}".format(
            *np.percentile(a, [50, 99, 99.9]), a.max()
        )
    )
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=35.0)
    a = p.parse_args()
    sys.path.insert(0, str(HERE))
    # this interpreter's venv first, so `slope-daemon` is the one installed next to it
    os.environ["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
    if Path("/sys/class/net/vcan0").exists():
        return measure(a.seconds)
    import uml

    out = HERE.parent / ".results" / "bench"
    r = uml.run(
        [sys.executable, str(Path(__file__).resolve()), "--seconds", str(a.seconds)],
        out,
        cwd=HERE.parents[1],
        timeout_s=a.seconds * 10 + 120,
    )
    return r.rc if r.rc is not None else 1


if __name__ == "__main__":
    sys.exit(main())
