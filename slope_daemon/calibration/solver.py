"""The calibration's least-squares problem in the velocity domain (the model is in
:mod:`slope_daemon.tools.calibrate`'s docstring, the derivation in :func:`.fit.fit`): the design matrix for
a pitch mode ``(f', zeta')`` and a speed lag ``d``, its linear solve, the grid and pattern search over
``(f', zeta', d)``, and a :class:`Solution` with every parameter's 1-sigma from the Jacobian."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from slope_daemon.calibration.inputs import GRID_DT_S, FitData
from slope_daemon.calibration.signal import FloatArray, pitch_mode
from slope_daemon.calibration.uncertainty import covariance, propagate
from slope_daemon.units import G_MPS2

FREQ_RANGE_HZ = (0.5, 4.0)
DAMP_RANGE = (0.05, 0.95)
# the lag searched: an accelerometer 50 ms late .. a speed 150 ms late. The fit's residual is not smooth in
# the lag: on the RAV4 (speed at 41.5 Hz) a search down to -100 ms went to a second minimum at -75 ms, 30 ms
# from the -45 ms one, and the estimator replays worse with it (calibrated RMSE 0.401 against 0.362 deg)
DELAY_RANGE_S = (-0.05, 0.15)
DELAY_EDGE_S = 0.01  # a lag fitted this close to an end may be beyond it (a true -90 ms fits as -48)
STATIC = (0.0, 0.0)  # (f', zeta') of a static pitch: H' = 1
NUMERIC_STEPS = {"d": 0.002, "fp": 0.01, "zp": 0.01}  # central differences of the residual (s, Hz, 1)


def shifted(t: FloatArray, x: FloatArray, d: float) -> FloatArray:
    return np.asarray(np.interp(t + d, t, x), dtype=np.float64)


def mode_per_segment(data: FitData, x: FloatArray, freq_hz: float, damping: float) -> FloatArray:
    if freq_hz <= 0.0:  # static pitch
        return x
    out = np.empty_like(x)
    for k in np.unique(data.seg):
        sel = data.seg == k
        out[sel] = pitch_mode(x[sel], freq_hz, damping, GRID_DT_S)
    return out


def design(data: FitData, hY: FloatArray, d: float, sign: float,
            scale: float) -> tuple[FloatArray, FloatArray]:
    """The least-squares problem of :func:`solve` on the fitted rows: design matrix ``X``, target ``z``."""
    m = data.use
    z = shifted(data.t_s, data.v, d)[m]
    if sign == 0.0:
        cols = [data.Y, hY, data.tr] + ([] if data.ref_int is None else [data.ref_int])
        X = np.column_stack([c[m] for c in cols])
    else:
        X = np.column_stack([hY[m], data.tr[m]] + ([] if data.extra is None else [data.extra[m]]))
        z = scale * z - sign * data.Y[m]
    if data.road_q is not None:  # the road profile's share projected out: z - Q Q^T z, X - Q Q^T X
        q = data.road_q
        z = z - q @ (q.T @ z)
        X = X - q @ (q.T @ X)
    return X, z


def solve(data: FitData, hY: FloatArray, d: float, sign: float, scale: float) -> tuple[FloatArray, float]:
    """Least squares ``scale v(t+d) - sign Y = l2 H'Y + l3 t (+ extra)`` (all high-passed alike): the
    coefficients, RSS. ``sign = 0``: the unconstrained ``v(t+d) = l1 Y + l2 H'Y + l3 t (+ l4 R)`` instead."""
    X, z = design(data, hY, d, sign, scale)
    coef, *_ = np.linalg.lstsq(X, z, rcond=None)
    r = z - X @ coef
    return np.asarray(coef, dtype=np.float64), float(r @ r)


def road_coef(data: FitData, hY: FloatArray, d: float, sign: float, scale: float,
               coef: FloatArray) -> FloatArray:
    """The road columns' coefficients given the others (least squares on what the others leave)."""
    if data.road is None:
        return np.zeros(0)
    X, _ = design(dataclasses.replace(data, road_q=None), hY, d, sign, scale)
    m = data.use
    rest = scale * shifted(data.t_s, data.v, d)[m] - sign * data.Y[m] - X @ coef
    beta, *_ = np.linalg.lstsq(data.road, rest, rcond=None)
    return np.asarray(beta, dtype=np.float64)


def _clamp(x: float, lo_hi: tuple[float, float]) -> float:
    return min(max(x, lo_hi[0]), lo_hi[1])


def search(data: FitData, sign: float, scale: float, delay_s: float | None,
            static: bool = False) -> tuple[float, float, float]:
    """(f', zeta', d) minimising the residual: a coarse grid, then a pattern search with halving steps
    (``static``: :data:`STATIC`, the delay alone searched)."""
    cache: dict[tuple[float, float], FloatArray] = {}

    def rss(f: float, z: float, d: float) -> float:
        key = STATIC if static else (round(_clamp(f, FREQ_RANGE_HZ), 6), round(_clamp(z, DAMP_RANGE), 6))
        if key not in cache:
            cache[key] = mode_per_segment(data, data.pitch_input, *key)
        return solve(data, cache[key], _clamp(d, DELAY_RANGE_S), sign, scale)[1]

    delays = np.arange(DELAY_RANGE_S[0], DELAY_RANGE_S[1], 0.025) if delay_s is None else [delay_s]
    freqs, damps = ([1.0], [0.5]) if static else (np.geomspace(*FREQ_RANGE_HZ, 8), np.linspace(0.1, 0.9, 5))
    cur, f, z, d = min((rss(f, z, d), f, z, d) for f in freqs for z in damps for d in delays)
    steps = [0.15 * f, 0.1, 0.0125 if delay_s is None else 0.0]
    free = ([] if static else [0, 1]) + ([2] if delay_s is None else [])
    while steps[1] > 1e-3 and free:
        improved = False
        for i in free:
            for sgn in (1.0, -1.0):
                cand = [f, z, d]
                cand[i] += sgn * steps[i]
                val = rss(*cand)
                if val < cur:
                    cur, (f, z, d), improved = val, cand, True
        if not improved:
            steps = [s * 0.5 for s in steps]
    d = _clamp(d, DELAY_RANGE_S)
    return (*STATIC, d) if static else (_clamp(f, FREQ_RANGE_HZ), _clamp(z, DAMP_RANGE), d)


def referenced(data: FitData, sign: float) -> FitData:
    """With a reference grade the road term is known: taken off the accelerometer (``Y - s R``, ``y - s g
    sin``), which leaves the flat road's problem; the pitch mode is still driven by the whole accelerometer
    (``H'Y``: the body pitches with the load transfer of ``a + g sin``, :meth:`.model.DefaultModel.h_a`)."""
    if data.ref_int is None or data.ref_acc is None:
        return data
    return dataclasses.replace(data, Y=data.Y - sign * data.ref_int, y=data.y - sign * data.ref_acc,
                               Y_pitch=data.pitch_input)


def _jacobian(data: FitData, theta: FloatArray, sign: float, scale: float, free: tuple[str, ...],
              fixed: dict[str, float]) -> tuple[FloatArray, FloatArray]:
    """Residual and Jacobian of the velocity-domain problem at ``theta`` = the linear coefficients, then
    the nonlinear parameters named in ``free`` (of ``d``, ``fp``, ``zp``; the others from ``fixed``)."""
    n_lin = len(theta) - len(free)
    p = {**fixed, **dict(zip(free, theta[n_lin:].tolist(), strict=True))}
    modes = {(p["fp"], p["zp"]): mode_per_segment(data, data.pitch_input, p["fp"], p["zp"])}

    def resid(**change: float) -> FloatArray:
        q = {**p, **change}
        key = (q["fp"], q["zp"])
        if key not in modes:
            modes[key] = mode_per_segment(data, data.pitch_input, *key)
        X, z = design(data, modes[key], q["d"], sign, scale)
        return np.asarray(z - X @ theta[:n_lin], dtype=np.float64)

    X, _ = design(data, modes[(p["fp"], p["zp"])], p["d"], sign, scale)
    cols = [-X]  # d r / d coef
    for key in free:
        h = NUMERIC_STEPS[key]
        cols.append(((resid(**{key: p[key] + h}) - resid(**{key: p[key] - h})) / (2.0 * h))[:, None])
    return resid(), np.hstack(cols)


def _derived(sign: float, free: tuple[str, ...], fixed: dict[str, float],
             extra: int) -> Callable[[FloatArray], FloatArray]:
    """theta -> (offset, gain K, f, zeta, d, road gain) of the car (module :mod:`.calibrate`); ``extra``:
    the road gain's column follows l2, l3 (1) or not (0)."""
    road_gain = extra > 0

    def derive(th: FloatArray) -> FloatArray:
        n_lin = 2 + extra
        p = {**fixed, **dict(zip(free, th[n_lin:].tolist(), strict=True))}
        kappa = -sign * float(th[0])
        gk = kappa / (1.0 - kappa) if kappa < 1.0 else math.inf
        root = math.sqrt(1.0 + gk) if gk > -1.0 else math.nan
        gamma = -float(th[2]) / (1.0 - kappa) if road_gain else math.nan
        return np.array([-float(th[1]) / (1.0 - kappa), gk / G_MPS2, p["fp"] / root, p["zp"] * root, p["d"],
                         gamma])

    return derive


@dataclass(frozen=True)
class Solution:
    """One least-squares solution: the linear coefficients, the nonlinear parameters (``fixed``: d, fp, zp;
    ``free``: those fitted), the car's values (offset, K, f, zeta, d, road gain) and their 1-sigma."""

    coef: FloatArray
    fixed: dict[str, float]
    free: tuple[str, ...]
    values: FloatArray
    sigma: FloatArray


def solution(data: FitData, sign: float, scale: float, found: tuple[float, float, float],
              free_delay: bool) -> Solution:
    """The linear solve at ``found`` = (f', zeta', d) of :func:`search`, and the covariance of every
    parameter fitted (a static pitch, f' = 0, fits no mode) from the Jacobian, carried to the car's."""
    fp, zp, d = found
    fixed = {"d": d, "fp": fp, "zp": zp}
    free = (("d",) if free_delay else ()) + (("fp", "zp") if fp > 0.0 else ())
    coef = solve(data, mode_per_segment(data, data.pitch_input, fp, zp), d, sign, scale)[0]
    theta = np.array([*coef, *(fixed[k] for k in free)])
    r, jac = _jacobian(data, theta, sign, scale, free, fixed)
    removed = 0 if data.road_q is None else data.road_q.shape[1]
    derive = _derived(sign, free, fixed, len(coef) - 2)
    sigma = propagate(derive, theta, covariance(jac, r, removed), _steps(theta, free))
    return Solution(coef, fixed, free, derive(theta), sigma)


def _steps(theta: FloatArray, free: tuple[str, ...]) -> FloatArray:
    """Finite-difference steps for :func:`propagate`: relative for the linear coefficients, fixed for
    the nonlinear parameters."""
    n_lin = len(theta) - len(free)
    lin = np.maximum(np.abs(theta[:n_lin]) * 1e-4, 1e-8)
    return np.concatenate((lin, [1e-4 for _ in free]))
