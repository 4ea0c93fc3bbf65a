"""``check``'s cross-check of the acceleration against dv/dt from the speed: the accelerometer's sign (the
correlation of the changes of both), and whether the signal has gravity in it at all (the residual
``a - dv/dt`` near zero at every speed while the estimate shows no grade anywhere). Both inputs are
resampled per clock segment (:mod:`slope_daemon.pipeline.segments`) on a grid as long as the segment, and
the statistics are pooled over the segments.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Series = tuple[FloatArray, FloatArray, NDArray[np.int64]]  # (t, value, clock segment)

GRID_S = 0.1  # the cross-check resamples both inputs on this grid, s
SMOOTH_S = 1.0  # centred moving average applied to both before differentiating, s
MOVING_MPS = 1.0  # the cross-check uses only the moving parts of the log
RESIDUAL_MPS = 2.0  # the residual bands start above the wheel-speed dropout (about 2 km/h) and its smear
HIGHPASS_S = 4.0  # the sign test compares the changes: both minus their moving average over this, s
MIN_DVDT_STD = 0.2  # m/s^2: less than this much acceleration/braking cannot tell the sign
SIGN_CORR = 0.5  # |correlation| beyond this is a verdict
NO_GRAVITY_MPS2 = 0.05  # |median residual| below this in every speed band ...
NO_GRAVITY_STD = 0.1  # ... with this little scatter ...
# ... while the estimate never leaves +-1 deg: probably no gravity in the signal (1, not 0.5: the typical
# body pitch an uncalibrated default assumes, 0.26 deg per m/s^2, reads as a slope in a dv/dt signal)
FLAT_DEG = 1.0
SPEED_BANDS = ((RESIDUAL_MPS, 5.0), (5.0, 15.0), (15.0, 25.0), (25.0, math.inf))  # m/s


def _smooth(x: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    if n <= 1 or len(x) < n:
        return x
    kernel = np.ones(n) / n
    padded = np.concatenate((np.full(n // 2, x[0]), x, np.full(n - 1 - n // 2, x[-1])))
    return np.convolve(padded, kernel, mode="valid")


def _grids(speed: Series, accel: Series) -> tuple[list[NDArray[np.float64]], float]:
    """Per clock segment with enough of both inputs: the rows (v, a, dv/dt, their high-passed changes,
    moving and not in a hole) on the cross-check grid; and the longest time both inputs are together."""
    ts_all, vs_all, ks = speed
    ta_all, va_all, ka = accel
    out, longest = [], 0.0
    n = max(1, round(SMOOTH_S / GRID_S))
    hp = max(3, round(HIGHPASS_S / GRID_S))
    for k in np.intersect1d(ks, ka).tolist():
        ts, vs = ts_all[ks == k], vs_all[ks == k]
        ta, va = ta_all[ka == k], va_all[ka == k]
        t0, t1 = max(ts[0], ta[0]), min(ts[-1], ta[-1])
        longest = max(longest, t1 - t0)
        if len(ts) < 10 or len(ta) < 10 or t1 - t0 < 10 * SMOOTH_S:
            continue
        grid = np.arange(t0, t1, GRID_S)
        v = _smooth(np.interp(grid, ts, vs), n)
        a = _smooth(np.interp(grid, ta, _smooth(va, max(1, round(GRID_S / max(_period(ta), 1e-3))))), n)
        dvdt = np.gradient(v, GRID_S)
        gap_ok = _near_samples(grid, ts, 1.0) & _near_samples(grid, ta, 1.0)
        mask = (np.abs(v) > MOVING_MPS) & gap_ok
        out.append(np.vstack((v, a, dvdt, a - _smooth(a, hp), dvdt - _smooth(dvdt, hp), mask)))
    return out, longest


def cross_check(speed: Series, accel: Series, max_slope_deg: float | None, warnings: list[str]) -> list[str]:
    """The report lines of the cross-check of ``speed`` and ``accel`` ((t, value, segment) in segment and
    time order); its findings are appended to ``warnings``. ``max_slope_deg``: the estimate's 95th
    percentile of |slope| (None: no valid estimate)."""
    lines = ["cross-check: acceleration against dv/dt from the speed"]
    if len(speed[0]) < 10 or len(accel[0]) < 10:
        return [*lines, "  not enough samples of both inputs"]
    parts, longest = _grids(speed, accel)
    if not parts:
        return [*lines, f"  both inputs together for only {max(longest, 0.0):.1f} s: too short to check"]
    v, a, dvdt, a_hp, dvdt_hp, moving = np.hstack(parts)
    mask = moving > 0.5
    moving_s = float(mask.sum()) * GRID_S
    if moving_s < 5.0 or float(np.std(dvdt[mask])) < MIN_DVDT_STD:
        return [*lines, f"  not enough driving to check the sign ({moving_s:.0f} s above {MOVING_MPS:g} m/s"
                        + (f", dv/dt std {np.std(dvdt[mask]):.2f} m/s^2)" if moving_s > 0 else ")")]
    # the sign test on the changes only: the slow gravity term of a on a grade would dilute the correlation
    corr = float(np.corrcoef(a_hp[mask], dvdt_hp[mask])[0, 1])
    lines.append(f"  {moving_s:.0f} s moving; correlation of acceleration with dv/dt {corr:+.2f}")
    if corr <= -SIGN_CORR:
        warnings.append(f"SIGN REVERSED: the acceleration reads opposite to dv/dt (correlation {corr:+.2f}); "
                        "set scale = -1 under [accel]")
    elif corr < SIGN_CORR:
        warnings.append(f"WEAK: acceleration and dv/dt hardly agree (correlation {corr:+.2f}): is it the "
                        "longitudinal axis?")
    else:
        lines.append("  sign: OK (acceleration follows dv/dt)")
    resid = a - dvdt
    flat_everywhere = True
    for lo, hi in SPEED_BANDS:
        band = mask & (np.abs(v) >= lo) & (np.abs(v) < hi)
        if band.sum() < 20:
            continue
        med, std = float(np.median(resid[band])), float(np.std(resid[band]))
        lines.append(f"  residual a - dv/dt at {lo:g}-{hi:g} m/s: median {med:+.3f}, std {std:.3f} m/s^2 "
                     f"(gravity on a 1 % grade: 0.098)")
        flat_everywhere &= abs(med) < NO_GRAVITY_MPS2 and std < NO_GRAVITY_STD
    if flat_everywhere and corr >= SIGN_CORR and max_slope_deg is not None and max_slope_deg < FLAT_DEG:
        warnings.append("NO GRAVITY: the acceleration equals dv/dt at every speed and the estimate shows no "
                        "grade anywhere: probably a signal computed from the wheel speeds, useless for a "
                        "slope (or the whole log is on a flat road); use the accelerometer's own signal")
    return lines


def _period(t: NDArray[np.float64]) -> float:
    return float(np.median(np.diff(t))) if len(t) > 1 else 0.0


def _near_samples(grid: NDArray[np.float64], t: NDArray[np.float64], max_gap_s: float) -> NDArray[np.bool_]:
    idx = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    return (t[idx] - t[idx - 1]) <= max_gap_s
