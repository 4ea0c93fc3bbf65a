"""Speed profiles: smooth drives through speed knots, real drive cycles, and the kinematics that follow.

A profile is made piecewise linear through (time, speed) knots and then smoothed with a triangular kernel
(two box filters of ``smooth_s``), which gives a continuous acceleration with bounded jerk and leaves stops
exactly at 0 m/s. Acceleration is the derivative of that speed and distance its integral, so the three are
consistent to O(dt^2) and the accelerometer in ``sensors`` sees exactly the dv/dt of the speed it is
compared with. Drive cycles (1 Hz, shipped in the package's ``sim/cycles`` folder with their Apache-2.0
notice) go through the same smoothing.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from slope_daemon.errors import ConfigError

FloatArray = NDArray[np.float64]

DT_S = 0.01  # internal integration step (the truth's sample period), s
CYCLES_ENV = "SLOPE_DAEMON_CYCLES"  # overrides where drive cycles are looked for
PACKAGED_CYCLES = Path(__file__).resolve().parent / "cycles"  # package data (see its NOTICE)


@dataclass(frozen=True)
class Drive:
    """True kinematics on the internal grid ``t_s = k * DT_S``."""

    t_s: FloatArray
    speed_mps: FloatArray
    accel_mps2: FloatArray
    dist_m: FloatArray

    def time_at_distance(self, s_m: float) -> float:
        """First time the car reaches distance ``s_m`` (the end time if it never does)."""
        i = int(np.searchsorted(self.dist_m, s_m))
        return float(self.t_s[min(i, len(self.t_s) - 1)])

    def distance_at(self, t_s: float) -> float:
        return float(np.interp(t_s, self.t_s, self.dist_m))


def _box(x: FloatArray, width: int) -> FloatArray:
    """Centred moving average with edge padding (length preserved)."""
    if width <= 1:
        return x
    pad_lo, pad_hi = width // 2, width - 1 - width // 2
    padded = np.concatenate((np.full(pad_lo, x[0]), x, np.full(pad_hi, x[-1])))
    c = np.cumsum(np.concatenate(([0.0], padded)))
    return np.asarray((c[width:] - c[:-width]) / width, dtype=np.float64)


def smooth(x: FloatArray, smooth_s: float) -> FloatArray:
    """Triangular smoothing of total width ``2 * smooth_s``."""
    n = max(1, round(smooth_s / DT_S))
    return _box(_box(x, n), n)


def from_speed(speed_mps: FloatArray) -> Drive:
    """Kinematics of a speed trace on the internal grid (negative speeds are clipped to 0)."""
    v = np.maximum(np.asarray(speed_mps, dtype=np.float64), 0.0)
    t = np.arange(len(v), dtype=np.float64) * DT_S
    a = np.gradient(v, DT_S)
    s = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT_S)))
    return Drive(t, v, np.asarray(a, dtype=np.float64), s)


def knots(points: Sequence[tuple[float, float]], smooth_s: float = 0.4) -> FloatArray:
    """Speed trace through ``(t_s, speed_kmh)`` knots (linear between them), smoothed, to the last knot."""
    t_k = np.array([p[0] for p in points], dtype=np.float64)
    v_k = np.array([p[1] for p in points], dtype=np.float64) / 3.6
    if np.any(np.diff(t_k) < 0):
        raise ValueError("speed knots must be in time order")
    t = np.arange(round(t_k[-1] / DT_S) + 1) * DT_S
    return smooth(np.interp(t, t_k, v_k), smooth_s)


def fluctuate(speed_mps: FloatArray, rng: np.random.Generator, sigma_mps: float = 0.08,
              corr_s: float = 2.0) -> FloatArray:
    """Add a driver's / cruise control's slow speed wobble, faded out below 3 m/s so stops stay stops."""
    if sigma_mps <= 0.0:
        return speed_mps
    w = smooth(smooth(rng.standard_normal(len(speed_mps)), corr_s), 0.5 * corr_s)  # smooth jerk too
    w *= sigma_mps / max(float(np.std(w)), 1e-12)
    fade = np.clip((speed_mps - 1.0) / 2.0, 0.0, 1.0)
    return np.asarray(speed_mps + w * fade * np.minimum(speed_mps / 3.0, 1.0), dtype=np.float64)


def cycle_dir() -> Path:
    """Where the drive cycles live: ``$SLOPE_DAEMON_CYCLES``, else the package's own ``sim/cycles``."""
    env = os.environ.get(CYCLES_ENV)
    if env:
        return Path(env)
    return PACKAGED_CYCLES


def load_cycle(file_name: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A 1 Hz cycle CSV as (time s, speed m/s, grade rise/run). Either fastsim's ``cycSecs,cycMps,cycGrade``
    or the TSDC ``time_s,mps,grade`` columns; a UTF-8 BOM and CRLF line ends are accepted."""
    path = cycle_dir() / file_name
    try:
        with path.open(encoding="utf-8-sig", newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise ConfigError(f"{path}: drive cycle not readable ({e.strerror}); set {CYCLES_ENV}") from e
    if not rows:
        raise ConfigError(f"{path}: drive cycle is empty")
    cols = {k.strip().lower(): k for k in rows[0]}
    try:
        keys = [cols[n] for n in (("cycsecs", "cycmps", "cycgrade") if "cycsecs" in cols
                                  else ("time_s", "mps", "grade"))]
        data = np.array([[float(r[k]) for k in keys] for r in rows], dtype=np.float64)
    except (KeyError, ValueError) as e:
        raise ConfigError(f"{path}: not a drive cycle (need time, speed, grade columns): {e}") from e
    return data[:, 0], data[:, 1], data[:, 2]


CYCLE_LEAD_S = 2.0  # the cycle's first and last speeds are held this long before and after it, s


def cycle_speed(t_s: FloatArray, speed_mps: FloatArray, smooth_s: float = 0.8) -> FloatArray:
    """A cycle's 1 Hz speed on the internal grid, smoothed like :func:`knots`, with :data:`CYCLE_LEAD_S`
    of its first/last value before/after it (so a cycle from rest starts exactly at rest); cycle time
    ``t_s[0]`` is grid time ``CYCLE_LEAD_S``."""
    t = np.arange(round((t_s[-1] - t_s[0] + 2 * CYCLE_LEAD_S) / DT_S) + 1) * DT_S
    return smooth(np.interp(t - CYCLE_LEAD_S, t_s - t_s[0], speed_mps), smooth_s)


def synthetic_urban(rng: np.random.Generator, duration_s: float) -> list[tuple[float, float]]:
    """Built-in urban cycle knots (km/h): pull away, cruise at 30-50 km/h, brake to a stop, wait; repeat."""
    pts: list[tuple[float, float]] = [(0.0, 0.0), (float(rng.uniform(2.0, 4.0)), 0.0)]
    while pts[-1][0] < duration_s:
        t = pts[-1][0]
        cruise = float(rng.uniform(30.0, 50.0))
        t += cruise / 3.6 / float(rng.uniform(1.2, 2.2))  # accelerate
        pts.append((t, cruise))
        t += float(rng.uniform(5.0, 20.0))
        pts.append((t, cruise))
        t += cruise / 3.6 / float(rng.uniform(1.5, 3.0))  # brake
        pts.append((t, 0.0))
        t += float(rng.uniform(3.0, 10.0))
        pts.append((t, 0.0))
    return pts
