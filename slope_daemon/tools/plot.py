"""One simulated run as a picture: truth, ``paper`` and ``default`` with its ±2 sigma band.

Needs the ``plot`` extra (matplotlib); imported only by ``slope-daemon benchmark --plot``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slope_daemon.errors import UsageError
from slope_daemon.sim import simulate
from slope_daemon.tools.benchmark import Calibrator, Case, estimate_table


def plot_run(scenario: str, seed: int, out_png: Path, calibrator: Calibrator | None = None) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise UsageError("--plot needs matplotlib: pip install 'slope-daemon[plot]'") from exc
    truth = simulate(scenario, seed).truth
    t0 = float(truth["t"][0])
    paper = estimate_table(Case(scenario, seed, "paper"))
    cal = calibrator(seed) if calibrator is not None else None
    default = estimate_table(Case(scenario, seed, "default", cal is not None), cal)

    fig, (ax, ax_v) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, height_ratios=(3, 1))
    ok = np.isin(default["status"], ("valid", "degraded"))
    td = default["t"] - t0
    band = 2.0 * default["sigma_deg"]
    ax.fill_between(td, default["slope_deg"] - band, default["slope_deg"] + band, where=ok, color="tab:blue",
                    alpha=0.2, lw=0, label="default ±2σ")
    ax.plot(truth["t"] - t0, truth["slope_deg"], color="black", lw=1.5, label="truth")
    okp = np.isin(paper["status"], ("valid", "degraded"))
    ax.plot((paper["t"] - t0)[okp], paper["slope_deg"][okp], color="tab:orange", lw=0.8, label="paper")
    ax.plot(td[ok], default["slope_deg"][ok], color="tab:blue", lw=1.0,
            label="default" + (" (calibrated)" if cal is not None else ""))
    ax.set_ylabel("slope (deg)")
    ax.set_title(f"{scenario}, seed {seed}")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax_v.plot(truth["t"] - t0, truth["speed_mps"] * 3.6, color="gray", lw=1.0)
    ax_v.set_ylabel("speed (km/h)")
    ax_v.set_xlabel("time (s)")
    ax_v.grid(alpha=0.3)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, format="png")  # the name as given: no ".png" appended
    plt.close(fig)
