"""One run as a picture: a simulated run (truth, ``paper``, ``default`` with its ±2 sigma band), or a real
drive of a manifest (reference, ``default`` with its ±2 sigma band, the ``plain-kf`` baseline).

Needs the ``plot`` extra (matplotlib); imported only by ``slope-daemon benchmark --plot`` (and ``--real``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from slope_daemon.errors import UsageError
from slope_daemon.outputs import atomic_output
from slope_daemon.sim import simulate
from slope_daemon.tools.benchmark import Calibrator, Case, columns, estimate_table
from slope_daemon.tools.drives import reference_of
from slope_daemon.tools.manifest import DriveSpec
from slope_daemon.tools.realbench import drive_estimates


def require_matplotlib() -> Any:
    """``matplotlib.pyplot`` (Agg backend), or the UsageError that says how to install it."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise UsageError("--plot needs matplotlib: pip install 'slope-daemon[plot]'") from exc
    return plt


def _save(fig: Any, out_png: Path) -> None:
    try:
        with atomic_output(out_png, binary=True) as out:
            fig.savefig(out, format="png", dpi=110)
    finally:
        require_matplotlib().close(fig)


def plot_run(scenario: str, seed: int, out_png: Path, calibrator: Calibrator | None = None) -> None:
    """Draw ``scenario``/``seed`` (truth, ``paper``, ``default``) into the PNG ``out_png``."""
    plt = require_matplotlib()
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
    _save(fig, out_png)


def plot_real(drive: DriveSpec, out_png: Path) -> None:
    """Draw a real drive: its reference, ``default`` with its ±2 sigma band and ``plain-kf``, uncalibrated
    unless the drive's config says otherwise; masked and unknown reference times are gaps."""
    plt = require_matplotlib()
    ref = {k: np.asarray(v, dtype=np.float64) for k, v in reference_of(drive).items()}
    rows = {p: drive_estimates(drive, drive.load_config(p)) for p in ("default", "plain-kf")}
    runs = {p: columns(r) for p, r in rows.items()}
    t0 = float(ref["t"][0])
    fig, (ax, ax_v) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, height_ratios=(3, 1))
    d = runs["default"]
    ok = np.isin(d["status"], ("valid", "degraded"))
    td = d["t"] - t0
    band = 2.0 * d["sigma_deg"]
    ax.fill_between(td, d["slope_deg"] - band, d["slope_deg"] + band, where=ok, color="tab:blue", alpha=0.2,
                    lw=0, label="default ±2σ")
    ax.plot(ref["t"] - t0, ref["slope_deg"], color="black", lw=1.5, label="reference")
    p = runs["plain-kf"]
    okp = np.isin(p["status"], ("valid", "degraded"))
    ax.plot((p["t"] - t0)[okp], p["slope_deg"][okp], color="tab:green", lw=0.8, label="plain-kf (baseline)")
    ax.plot(td[ok], d["slope_deg"][ok], color="tab:blue", lw=1.0, label="default")
    ax.set_ylabel("slope (deg)")
    ax.set_title(f"{drive.name} (real drive, uncalibrated)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax_v.plot(td, np.array([e.speed_mps for e in rows["default"]]) * 3.6, color="gray", lw=1.0)
    ax_v.set_ylabel("speed (km/h)")
    ax_v.set_xlabel("time (s)")
    ax_v.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, out_png)
