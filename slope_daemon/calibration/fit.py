"""The calibration's least-squares fit (the model is in :mod:`slope_daemon.tools.calibrate`'s docstring): the
pitch mode's frequency and damping and the speed lag found by a grid and pattern search around a linear
least-squares solve, the result as a :class:`CalibrationFit` with its quality and refusals."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slope_daemon.calibration.inputs import GRID_DT_S, MIN_FIT_S, FitData, Samples, prepare, with_road
from slope_daemon.calibration.signal import FloatArray, moving_mean, pitch_mode
from slope_daemon.config import CalibrationConfig
from slope_daemon.errors import CalibrationError
from slope_daemon.units import G_MPS2

MIN_EXCITATION_MPS2 = 1.0  # accelerations and brakings must reach this
FLAT_WINDOW_S = 4.0  # the residual's slow part: a moving average over this
FLAT_LIMIT_MPS2 = 0.03  # its RMS above this is a slope signal (0.18 deg), not a flat road
FREQ_RANGE_HZ = (0.5, 4.0)
DAMP_RANGE = (0.05, 0.95)
DELAY_RANGE_S = (-0.05, 0.15)
OFFSET_SIGMA_FLOOR_MPS2 = 0.005  # the offset's reported 1-sigma is at least this (model error the fit misses)
TAU_WINDOW_C = 5.0  # integrated autocorrelation time summed up to the first lag M >= this * tau(M) (Sokal)


def _shifted(t: FloatArray, x: FloatArray, d: float) -> FloatArray:
    return np.asarray(np.interp(t + d, t, x), dtype=np.float64)


def _mode_per_segment(data: FitData, x: FloatArray, freq_hz: float, damping: float) -> FloatArray:
    out = np.empty_like(x)
    for k in np.unique(data.seg):
        sel = data.seg == k
        out[sel] = pitch_mode(x[sel], freq_hz, damping, GRID_DT_S)
    return out


def _design(data: FitData, hY: FloatArray, d: float, sign: float,
            scale: float) -> tuple[FloatArray, FloatArray]:
    """The least-squares problem of :func:`_solve` on the fitted rows: design matrix ``X``, target ``z``."""
    m = data.use
    z = _shifted(data.t_s, data.v, d)[m]
    if sign == 0.0:
        X = np.column_stack((data.Y[m], hY[m], data.tr[m]))
    else:
        X = np.column_stack((hY[m], data.tr[m]))
        z = scale * z - sign * data.Y[m]
    if data.road_q is not None:  # the road profile's share projected out: z - Q Q^T z, X - Q Q^T X
        q = data.road_q
        z = z - q @ (q.T @ z)
        X = X - q @ (q.T @ X)
    return X, z


def _solve(data: FitData, hY: FloatArray, d: float, sign: float, scale: float) -> tuple[FloatArray, float]:
    """Least squares ``scale v(t+d) - sign Y = l2 H'Y + l3 t`` (all high-passed alike): (l2, l3), RSS.
    ``sign = 0``: the unconstrained ``v(t+d) = l1 Y + l2 H'Y + l3 t`` instead, (l1, l2, l3)."""
    X, z = _design(data, hY, d, sign, scale)
    coef, *_ = np.linalg.lstsq(X, z, rcond=None)
    r = z - X @ coef
    return np.asarray(coef, dtype=np.float64), float(r @ r)


def _road_coef(data: FitData, hY: FloatArray, d: float, sign: float, scale: float,
               coef: FloatArray) -> FloatArray:
    """The road columns' coefficients given the others (least squares on what the others leave)."""
    if data.road is None:
        return np.zeros(0)
    m = data.use
    rest = (scale * _shifted(data.t_s, data.v, d)[m] - sign * data.Y[m] - coef[0] * hY[m]
            - coef[1] * data.tr[m])
    beta, *_ = np.linalg.lstsq(data.road, rest, rcond=None)
    return np.asarray(beta, dtype=np.float64)


def _autocorr_time(r: FloatArray) -> float:
    """Integrated autocorrelation time of ``r`` in samples, ``tau = 1 + 2 sum_k rho_k`` (>= 1), summed up to
    the first lag ``M >= TAU_WINDOW_C * tau(M)``: ``n / tau`` samples are as good as independent ones."""
    n = len(r)
    if n < 4:
        return 1.0
    x = r - r.mean()
    f = np.fft.rfft(x, 2 * n)  # zero-padded: the linear (not circular) autocovariance
    acov = np.fft.irfft(f * np.conj(f))[:n]
    if not acov[0] > 0.0:
        return 1.0
    taus = 1.0 + 2.0 * np.cumsum(acov[1:] / acov[0])  # tau(M) for M = 1 .. n-1
    ok = np.flatnonzero(np.arange(1, n) >= TAU_WINDOW_C * taus)
    tau = float(taus[ok[0]]) if ok.size else float(taus[-1])
    return max(tau, 1.0)


def _offset_sigma(data: FitData, hY: FloatArray, d: float, sign: float, scale: float) -> float:
    """1-sigma of the fitted offset ``b = -l3 / (1 - kappa)``, ``kappa = -sign l2`` (m/s^2): the least-squares
    covariance ``s^2 (X^T X)^-1`` (``s^2 = RSS / (n - p)``, ``p`` counting the road columns projected out),
    inflated by the residual's integrated autocorrelation time (the velocity-domain residual is integrated
    noise, strongly correlated: ``n / tau`` effective samples), through the delta method; at least
    :data:`OFFSET_SIGMA_FLOOR_MPS2`."""
    X, z = _design(data, hY, d, sign, scale)
    coef, *_ = np.linalg.lstsq(X, z, rcond=None)
    r = z - X @ coef
    n, p = X.shape
    p += 0 if data.road_q is None else data.road_q.shape[1]
    if n <= p:
        return math.inf
    cov = float(r @ r) / (n - p) * _autocorr_time(r) * np.linalg.pinv(X.T @ X)
    l2, l3 = float(coef[0]), float(coef[1])
    one_k = 1.0 + sign * l2  # 1 - kappa
    grad = np.array([sign * l3 / one_k**2, -1.0 / one_k])  # d b / d (l2, l3)
    var = float(grad @ cov @ grad)
    return max(math.sqrt(var), OFFSET_SIGMA_FLOOR_MPS2) if var == var and var >= 0.0 else math.inf


def _clamp(x: float, lo_hi: tuple[float, float]) -> float:
    return min(max(x, lo_hi[0]), lo_hi[1])


def _search(data: FitData, sign: float, scale: float, delay_s: float | None) -> tuple[float, float, float]:
    """(f', zeta', d) minimising the residual: a coarse grid, then a pattern search with halving steps."""
    cache: dict[tuple[float, float], FloatArray] = {}

    def rss(f: float, z: float, d: float) -> float:
        key = (round(_clamp(f, FREQ_RANGE_HZ), 6), round(_clamp(z, DAMP_RANGE), 6))
        if key not in cache:
            cache[key] = _mode_per_segment(data, data.Y, *key)
        return _solve(data, cache[key], _clamp(d, DELAY_RANGE_S), sign, scale)[1]

    delays = np.arange(DELAY_RANGE_S[0], DELAY_RANGE_S[1], 0.025) if delay_s is None else [delay_s]
    best = min((rss(f, z, d), f, z, d) for f in np.geomspace(FREQ_RANGE_HZ[0], FREQ_RANGE_HZ[1], 8)
               for z in np.linspace(0.1, 0.9, 5) for d in delays)
    cur, f, z, d = best
    steps = [0.15 * f, 0.1, 0.0125 if delay_s is None else 0.0]
    while steps[1] > 1e-3:
        improved = False
        for i in range(3 if delay_s is None else 2):
            for sgn in (1.0, -1.0):
                cand = [f, z, d]
                cand[i] += sgn * steps[i]
                val = rss(*cand)
                if val < cur:
                    cur, (f, z, d), improved = val, cand, True
        if not improved:
            steps = [s * 0.5 for s in steps]
    return _clamp(f, FREQ_RANGE_HZ), _clamp(z, DAMP_RANGE), _clamp(d, DELAY_RANGE_S)


@dataclass(frozen=True)
class CalibrationFit:
    """The fitted car, and how well the data supports it."""

    accel_offset_mps2: float
    accel_offset_sigma_mps2: float  # its 1-sigma uncertainty (least squares, residual correlation), m/s^2
    pitch_gain_rad_per_mps2: float
    pitch_freq_hz: float
    pitch_damping: float
    accel_sign: float
    speed_scale: float
    speed_delay_s: float
    residual_rms_mps2: float
    r2: float
    excitation_mps2: tuple[float, float]  # 1st and 99th percentile of the fitted accelerations
    samples: int
    fit_s: float  # fitted time (moving + standstill), s
    still_s: float
    flat_rms_mps2: float  # RMS of the residual's slow part
    problems: tuple[str, ...]  # why the data cannot support it (empty: it can)
    road_max_deg: float = math.nan  # there-and-back: the steepest fitted road slope (NaN: flat road assumed)

    def calibration(self) -> CalibrationConfig:
        return CalibrationConfig(
            accel_offset_mps2=round(float(self.accel_offset_mps2), 5),
            accel_offset_sigma_mps2=round(float(self.accel_offset_sigma_mps2), 5),
            pitch_gain_rad_per_mps2=round(float(self.pitch_gain_rad_per_mps2), 7),
            pitch_freq_hz=round(float(self.pitch_freq_hz), 3),
            pitch_damping=round(float(self.pitch_damping), 3),
            accel_sign=float(self.accel_sign), speed_scale=round(float(self.speed_scale), 5))

    def format(self) -> str:
        lo, hi = self.excitation_mps2
        rows = [
            ("accelerometer sign", "reversed (-1)" if self.accel_sign < 0 else "as configured (+1)"),
            ("mounting offset", f"{self.accel_offset_mps2:+.4f} +- {self.accel_offset_sigma_mps2:.4f} m/s^2 "
                                f"({math.degrees(self.accel_offset_mps2 / G_MPS2):+.3f} +- "
                                f"{math.degrees(self.accel_offset_sigma_mps2 / G_MPS2):.3f} deg of slope, "
                                "1 sigma)"),
            ("pitch gain", f"{math.degrees(self.pitch_gain_rad_per_mps2):.3f} deg per m/s^2"),
            ("pitch mode", f"{self.pitch_freq_hz:.2f} Hz, damping {self.pitch_damping:.2f} "
                           "(weakly determined)"),
            ("speed scale", f"{self.speed_scale:.4f} (kept: not separable from the pitch gain without a "
                            "distance reference; the gain includes the tyre error)"),
            ("speed lag", f"{1000 * self.speed_delay_s:.0f} ms behind the accelerometer "
                          "(reported, not written)"),
            ("residual RMS", f"{self.residual_rms_mps2:.4f} m/s^2"),
            ("R^2", f"{self.r2:.5f}"),
            ("excitation", f"{lo:+.2f} .. {hi:+.2f} m/s^2 (1st..99th percentile)"),
            ("samples", f"{self.samples} ({self.fit_s:.0f} s, of which {self.still_s:.0f} s standing)"),
            ("flatness", f"slow residual {self.flat_rms_mps2:.4f} m/s^2 RMS (limit {FLAT_LIMIT_MPS2})"),
            ("road", "flat (assumed)" if math.isnan(self.road_max_deg) else
                     f"there-and-back, cancelled (fitted slopes up to {self.road_max_deg:.2f} deg)"),
        ]
        width = max(len(r[0]) for r in rows)
        return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def fit(samples: Samples, speed_scale: float = 1.0, delay_s: float | None = None,
        there_and_back: bool = False) -> CalibrationFit:
    """Fit the model of :mod:`.calibrate`; ``problems`` says why the data cannot support it, if so.

    Velocity domain (no differentiated speed, whose noise would bias the fit): with ``Y = integral a_meas``
    and the exact inverse ``(1 + gK H)^-1 = 1 - kappa H'`` (``kappa = gK / (1 + gK)``, ``H'`` the mode with
    ``w' = w sqrt(1 + gK)``, ``zeta' = zeta / sqrt(1 + gK)``),
    ``c v(t+d) - s Y = -kappa s H'Y - b (1 - kappa) t + const``, linear in ``kappa`` and ``b`` (the speed
    scale ``c`` is the configured one; the sign ``s`` comes from the unconstrained fit first). Both sides
    are high-passed alike (:func:`.signal.highpass`) so that the integrated accelerometer noise does not
    dominate.
    ``there_and_back``: the road's slope profile is fitted too (:func:`with_road`); a slow slope passes the
    pitch mode unchanged, so its columns enter as ``-g (1 - kappa) slope_j``.
    """
    data = prepare(samples)
    if there_and_back:
        data = with_road(data)
    n = int(data.use.sum())
    if n * GRID_DT_S < MIN_FIT_S:
        raise CalibrationError(f"too short: {n * GRID_DT_S:.1f} s of usable driving, need {MIN_FIT_S:.0f} s")
    l1 = _solve(data, data.Y, 0.0 if delay_s is None else delay_s, 0.0, 1.0)[0][0]
    sign = 1.0 if l1 >= 0.0 else -1.0
    c = speed_scale
    fp, zp, d = _search(data, sign, c, delay_s)
    hY = _mode_per_segment(data, data.Y, fp, zp)
    coef, _ = _solve(data, hY, d, sign, c)
    l2, l3 = float(coef[0]), float(coef[1])
    kappa = -sign * l2
    gk = kappa / (1.0 - kappa) if kappa < 1.0 else math.inf
    root = math.sqrt(1.0 + gk) if gk > -1.0 else math.nan
    offset = -l3 / (1.0 - kappa)
    offset_sigma = _offset_sigma(data, hY, d, sign, c)
    f, z = fp / root, zp * root
    # acceleration domain: quality and flatness, a_meas = s (c u(t+d) + c g K H u(t+d) + b)
    m = data.use
    ud = _shifted(data.t_s, data.u, d)
    pd = _shifted(data.t_s, pitch_mode(data.u, f, z, GRID_DT_S) if f > 0 else data.u, d)
    road = np.zeros_like(data.y)
    road_deg = math.nan
    if data.road_acc is not None:
        slopes = -_road_coef(data, hY, d, sign, c, coef) / (G_MPS2 * (1.0 - kappa))  # rad at each knot
        road = G_MPS2 * (data.road_acc @ slopes)
        road_deg = math.degrees(float(np.max(np.abs(slopes))))
    resid = np.where(m, data.y - sign * (c * ud + c * gk * pd + offset + road), 0.0)
    slow, weight = moving_mean(resid, m, round(FLAT_WINDOW_S / GRID_DT_S))
    judged = m & (weight > 0.5)
    flat_rms = float(np.sqrt(np.mean(slow[judged] ** 2))) if judged.any() else math.inf
    ym = data.y[m]
    rss = float(np.sum(resid[m] ** 2))
    r2 = 1.0 - rss / float(np.sum((ym - ym.mean()) ** 2)) if ym.size > 1 else 0.0
    moving_u = ud[m & ~data.still]
    lo, hi = ((float(np.percentile(moving_u, 1)), float(np.percentile(moving_u, 99))) if moving_u.size
              else (0.0, 0.0))
    problems = []
    if lo > -MIN_EXCITATION_MPS2 or hi < MIN_EXCITATION_MPS2:
        problems.append(f"too little excitation (accelerations {lo:+.2f} .. {hi:+.2f} m/s^2, "
                        f"need beyond +-{MIN_EXCITATION_MPS2:.1f})")
    if flat_rms > FLAT_LIMIT_MPS2:
        problems.append(f"not flat (the residual has a slow part of {flat_rms:.3f} m/s^2 RMS = "
                        f"{math.degrees(flat_rms / G_MPS2):.2f} deg of slope, limit {FLAT_LIMIT_MPS2})")
    if not (math.isfinite(c) and math.isfinite(f) and math.isfinite(gk) and math.isfinite(offset_sigma)):
        problems.append("the fit is degenerate (no relation between speed and accelerometer)")
    return CalibrationFit(
        accel_offset_mps2=offset, accel_offset_sigma_mps2=offset_sigma, pitch_gain_rad_per_mps2=gk / G_MPS2,
        pitch_freq_hz=f, pitch_damping=z,
        accel_sign=sign, speed_scale=c, speed_delay_s=d, residual_rms_mps2=math.sqrt(rss / max(n, 1)), r2=r2,
        excitation_mps2=(lo, hi), samples=n, fit_s=n * GRID_DT_S, still_s=float(data.still.sum()) * GRID_DT_S,
        flat_rms_mps2=flat_rms, problems=tuple(problems), road_max_deg=road_deg)
