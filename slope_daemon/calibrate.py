"""``slope-daemon calibrate``: the accelerometer's mounting offset and sign, the body pitch and the tyre scale
fitted on a drive over flat ground, written into a config the daemon then uses.

Model. On a flat road the longitudinal accelerometer reads (``sensors`` of the simulator, the estimator's
inverse)::

    a_meas(t) = s * (a(t) + g * theta(t) + b),      a = c * dv_m/dt(t + d),
    theta'' + 2 zeta w theta' + w^2 theta = w^2 K a                    (w = 2 pi f)

with ``s`` the sign (+1, or -1 for a sensor mounted backwards), ``b`` the offset (m/s^2), ``v_m`` the CAN
speed, ``c`` the speed scale (true / reported, tyres), ``d`` the speed signal's lag (s), ``K`` the steady
pitch gain (rad per m/s^2), ``f``, ``zeta`` the pitch mode. With ``u = dv_m/dt`` and ``p = H_{f,zeta} u`` (the
unit-gain pitch mode driven by ``u``) it is linear in three unknowns::

    a_meas(t) = alpha * u(t + d) + beta * p(t + d) + gamma,   alpha = s c,  beta = s c g K,  gamma = s b

so for each ``(f, zeta, d)`` a least-squares fit gives ``alpha, beta, gamma`` and the residual; ``(f, zeta,
d)`` are found by a grid search refined by a pattern search. The steady gain ``c (1 + g K)`` is what the
data pins best; ``c`` and ``K`` separate only through the pitch mode's dynamics (its lag and ringing after
each change of acceleration), so a drive with brisk changes of acceleration is needed for both.

Both sides are smoothed by the same zero-phase Gaussian (the derivative of the Gaussian applied to the
speed gives ``u``), which leaves the linear model exact. Samples near the wheel-speed dropout (speed under
1 m/s, where 0 is read while the car creeps) are left out, except the inside of a standstill, which pins
the offset. Refusals (:class:`CalibrationError`): too short, too little excitation (accelerations not
spanning +-1 m/s^2), or not flat (the residual's slow part, a 4 s average, is larger than a flat road and
the noise explain: a slope signal).

There and back. A drive out and back over the same road, turning (with a stop) at half the distance, sees
each slope once as ``+slope`` and once as ``-slope``, while offset and pitch keep their sign: when the flat
fit is refused as not flat and the drive has a stop at half its distance, the road's slope profile (every
25 m of position) is fitted as well (:func:`with_road`), and the calibration is accepted if the residual
is then flat.

The speed scale and the pitch gain cannot be told apart without a distance reference (both scale the
accelerometer's response to dv/dt; only the pitch mode's lag differs, by a few ms, which the speed signal's
own lag and the ECU clocks' drift swamp): the speed scale stays the configured one and the fitted gain is
the effective one, ``(c (1 + g K) / c_cfg - 1) / g``. The pitch mode's frequency and damping are weakly
determined (the residual changes by 0.1 % over 1.2-2 Hz); the speed lag is fitted and reported.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .config import CalibrationConfig, Config, ValidRule, load_config
from .dbc import VehicleDbc, load_vehicle
from .decode import build_decoder
from .errors import CalibrationError, ConfigError
from .logs import ReadStats, read_log
from .records import Kind
from .units import G_MPS2

FloatArray = NDArray[np.float64]

GRID_DT_S = 0.01  # fit grid, s
SMOOTH_SIGMA_S = 0.06  # Gaussian smoothing of both sides, s
V_MIN_MPS = 1.0  # below this the wheel-speed dropout makes dv/dt unreliable
DROPOUT_MARGIN_S = 1.0  # ... and this long around it
STANDSTILL_MARGIN_S = 2.0  # standstill samples count from this long after stopping until this before moving
GAP_S = 0.2  # a hole in either input longer than this is not interpolated over
MIN_FIT_S = 30.0  # fitted samples needed, s
MIN_EXCITATION_MPS2 = 1.0  # accelerations and brakings must reach this
FLAT_WINDOW_S = 4.0  # the residual's slow part: a moving average over this
FLAT_LIMIT_MPS2 = 0.03  # its RMS above this is a slope signal (0.18 deg), not a flat road
FREQ_RANGE_HZ = (0.5, 4.0)
DAMP_RANGE = (0.05, 0.95)
DELAY_RANGE_S = (-0.05, 0.15)
HP_CORNER_HZ = 0.5  # velocity-domain whitening: below this the integrated accelerometer noise dominates
HP_SETTLE_S = 6.0
ROAD_KNOT_M = 25.0  # there-and-back: the road profile's resolution, m
TURN_MARGIN_M = 30.0  # ... and the part around the turn left out, m
MIN_KNOT_SAMPLES = 50  # a road knot needs this many fitted samples near it


@dataclass(frozen=True)
class Samples:
    """The inputs as the daemon decodes them (SI, after the config's unit and scale, before calibration)."""

    t_speed_s: FloatArray
    speed_mps: FloatArray
    t_accel_s: FloatArray
    accel_mps2: FloatArray
    frames: int
    drops: Counter[str]


def decode_frames(cfg: Config, frames: Iterable[Any], vehicle: VehicleDbc | None = None) -> Samples:
    """Decode ``frames`` (python-can Messages) exactly as the pipeline does: same routing, frame checks,
    validity, SNA and plausibility rules, drops counted by reason. Samples are returned in time order."""
    if vehicle is None:
        vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    decoder = build_decoder(cfg, vehicle)
    out: dict[Kind, tuple[list[float], list[float]]] = {Kind.SPEED: ([], []), Kind.ACCEL: ([], [])}
    n = 0
    for msg in frames:
        n += 1
        if msg.is_error_frame:
            continue
        key = (msg.arbitration_id, msg.is_extended_id)
        decs = decoder.route(*key)
        t = float(msg.timestamp)
        if decs is None or not math.isfinite(t):
            continue
        if not decoder.check_frame(key, msg.data, msg.is_remote_frame, msg.is_fd):
            continue
        for dec in decs:
            value = dec.decode(msg.data, decoder.drops)
            if value == value:
                ts, vs = out[dec.kind]
                ts.append(t)
                vs.append(value)

    def arrays(kind: Kind) -> tuple[FloatArray, FloatArray]:
        t_arr, v_arr = np.array(out[kind][0]), np.array(out[kind][1])
        order = np.argsort(t_arr, kind="stable")
        return t_arr[order], v_arr[order]

    (ts_, vs_), (ta_, va_) = arrays(Kind.SPEED), arrays(Kind.ACCEL)
    return Samples(ts_, vs_, ta_, va_, n, decoder.drops)


def decode_log(cfg: Config, log_path: Path, channel: str | None) -> Samples:
    """:func:`decode_frames` on a log file read by the daemon's tolerant reader."""
    return decode_frames(cfg, read_log(log_path, ReadStats(), channel))


# -- signal helpers -------------------------------------------------------------------------------------
def gaussian(sigma_s: float, dt_s: float, derivative: bool = False) -> FloatArray:
    """A sampled unit-area Gaussian (or its time derivative, 1/s) over +-4 sigma."""
    n = max(1, math.ceil(4.0 * sigma_s / dt_s))
    t = np.arange(-n, n + 1) * dt_s
    g = np.exp(-0.5 * (t / sigma_s) ** 2)
    g /= g.sum()
    if derivative:  # scaled so that a ramp's slope comes out exactly (the truncated tails lose 0.2 %)
        return np.asarray(-t * g / float(np.sum(t * t * g)), dtype=np.float64)
    return np.asarray(g, dtype=np.float64)


def resample(t_grid: FloatArray, t_s: FloatArray, x: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Linear interpolation onto ``t_grid``, and where it is trustworthy (no hole longer than GAP_S)."""
    y = np.interp(t_grid, t_s, x)
    i = np.clip(np.searchsorted(t_s, t_grid), 1, len(t_s) - 1)
    ok = (t_s[i] - t_s[i - 1] <= GAP_S) & (t_grid >= t_s[0]) & (t_grid <= t_s[-1])
    return y, ok


def erode(mask: NDArray[np.bool_], n: int) -> NDArray[np.bool_]:
    """``mask`` true only where it is true over +-n samples."""
    if n <= 0:
        return mask
    bad = np.convolve((~mask).astype(np.float64), np.ones(2 * n + 1), mode="same") > 0.5
    return np.asarray(~bad)


def moving_mean(x: FloatArray, w: NDArray[np.bool_], n: int) -> tuple[FloatArray, FloatArray]:
    """Weighted centred moving mean of ``x`` over ``n`` samples (weights ``w``) and the weight in it."""
    k = np.ones(n)
    num = np.convolve(np.where(w, x, 0.0), k, mode="same")
    den = np.convolve(w.astype(np.float64), k, mode="same")
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0), den / n


def pitch_mode(u: FloatArray, freq_hz: float, damping: float, dt_s: float) -> FloatArray:
    """The unit-gain 2nd-order mode ``p'' + 2 zeta w p' + w^2 p = w^2 u`` (exact for ``u`` held over each
    step, from rest at ``u[0]``), by eigen-decomposition of the 2x2 system (``damping != 1``)."""
    w = 2.0 * math.pi * freq_hz
    A = np.array([[0.0, 1.0], [-w * w, -2.0 * damping * w]])  # x' = A x + B u, x = [p, p']
    lam, V = np.linalg.eig(A)
    Ad = np.real(V @ np.diag(np.exp(lam * dt_s)) @ np.linalg.inv(V))  # Ad = expm(A dt)
    Bd = np.linalg.solve(A, (Ad - np.eye(2)) @ np.array([0.0, w * w]))  # Bd = A^-1 (Ad - I) B
    a00, a01, a10, a11 = (float(v) for v in Ad.ravel())
    b0, b1 = float(Bd[0]), float(Bd[1])
    out = np.empty(len(u))
    x0, x1 = (float(u[0]) if len(u) else 0.0), 0.0
    for k, uk in enumerate(u.tolist()):
        out[k] = x0
        x0, x1 = a00 * x0 + a01 * x1 + b0 * uk, a10 * x0 + a11 * x1 + b1 * uk
    return out


# -- the fit ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FitData:
    """The inputs on the fit grid. Velocity domain: ``v`` (speed) and ``Y`` (the accelerometer integrated
    per segment without holes, ``seg``); acceleration domain: ``y`` (smoothed accelerometer) and ``u``
    (smoothed dv/dt), for the fit quality and the flatness test."""

    t_s: FloatArray
    v: FloatArray
    Y: FloatArray
    seg: NDArray[np.int64]
    tr: FloatArray  # the time ramp (for the offset), high-passed like v and Y
    y: FloatArray
    u: FloatArray
    use: NDArray[np.bool_]  # samples in the fit
    still: NDArray[np.bool_]  # ... of which standstill
    dist: FloatArray  # distance travelled (reported speed integrated), m
    road: FloatArray | None = None  # there-and-back: road columns (integrated, high-passed; fitted rows)
    road_q: FloatArray | None = None  # ... their orthonormal basis (projected out of every solve)
    road_acc: FloatArray | None = None  # ... and in the acceleration domain (sign * hat basis, all rows)


def prepare(samples: Samples) -> FitData:
    """Resample both inputs to the fit grid, integrate and smooth them, and choose the samples to fit."""
    if len(samples.t_speed_s) < 2 or len(samples.t_accel_s) < 2:
        raise CalibrationError("too short: the log has fewer than 2 speed or accelerometer samples")
    t0 = max(samples.t_speed_s[0], samples.t_accel_s[0])
    t1 = min(samples.t_speed_s[-1], samples.t_accel_s[-1])
    if t1 - t0 < MIN_FIT_S:
        raise CalibrationError(f"too short: {max(t1 - t0, 0.0):.1f} s with both inputs, "
                               f"need {MIN_FIT_S:.0f} s")
    t = t0 + np.arange(int((t1 - t0) / GRID_DT_S) + 1) * GRID_DT_S
    a, ok_a = resample(t, samples.t_accel_s, samples.accel_mps2)
    v, ok_v = resample(t, samples.t_speed_s, samples.speed_mps)
    seg = np.cumsum(np.concatenate(([0], (~ok_a[1:] & ok_a[:-1]).astype(np.int64))))
    Y = np.empty_like(a)
    for k in np.unique(seg):
        sel = seg == k
        Y[sel] = np.cumsum(np.where(ok_a[sel], a[sel], 0.0)) * GRID_DT_S  # Y = integral of a_meas dt
    g, dg = gaussian(SMOOTH_SIGMA_S, GRID_DT_S), gaussian(SMOOTH_SIGMA_S, GRID_DT_S, derivative=True)
    y = np.convolve(a, g, mode="same")  # G * a_meas
    u = np.convolve(v, dg, mode="same")  # G' * v = G * dv/dt
    half = len(g) // 2
    ok = erode(ok_a & ok_v, half)
    ok[:half] = ok[len(ok) - half:] = False
    moving = erode(v >= V_MIN_MPS, round(DROPOUT_MARGIN_S / GRID_DT_S))
    still = erode(v <= 0.0, round(STANDSTILL_MARGIN_S / GRID_DT_S))
    settled = np.ones(len(t), dtype=bool)
    for k in np.unique(seg):  # the high-pass's start transient
        first = int(np.argmax(seg == k))
        settled[first: first + round(HP_SETTLE_S / GRID_DT_S)] = False
    hp = functools.partial(highpass, seg=seg, corner_hz=HP_CORNER_HZ, dt_s=GRID_DT_S)
    dist = np.cumsum(np.maximum(v, 0.0)) * GRID_DT_S
    return FitData(t, hp(v), hp(Y), seg, hp(t - t0), y, u, ok & settled & (moving | still), ok & still, dist)


def with_road(data: FitData) -> FitData:
    """Add the road of a there-and-back drive as unknowns: the slope at position ``p`` (from the start, hat
    functions every :data:`ROAD_KNOT_M`) is seen as ``+slope(p)`` going out and ``-slope(p)`` coming back,
    the turn being half the distance; the turn itself (+-:data:`TURN_MARGIN_M`) is left out."""
    half = 0.5 * float(data.dist[-1])
    out = data.dist <= half
    pos = np.where(out, data.dist, 2.0 * half - data.dist)
    knots = np.linspace(0.0, half, max(2, round(half / ROAD_KNOT_M) + 1))
    step = knots[1] - knots[0]
    hats = np.clip(1.0 - np.abs(pos[:, None] - knots[None, :]) / step, 0.0, None)
    acc = hats * np.where(out, 1.0, -1.0)[:, None]
    use = data.use & (np.abs(data.dist - half) > TURN_MARGIN_M)
    acc = acc[:, np.sum(hats[use] > 0.5, axis=0) >= MIN_KNOT_SAMPLES]  # knots the fitted samples pin
    cols = np.column_stack([highpass(np.cumsum(acc[:, j]) * GRID_DT_S, data.seg, HP_CORNER_HZ, GRID_DT_S)
                            for j in range(acc.shape[1])])[use]
    q, _ = np.linalg.qr(cols)
    return dataclasses.replace(data, use=use, road=cols, road_q=q, road_acc=acc)


def looks_there_and_back(data: FitData) -> bool:
    """A stop within :data:`TURN_MARGIN_M` of half the distance (where a there-and-back drive turns)."""
    near = np.abs(data.dist - 0.5 * float(data.dist[-1])) <= TURN_MARGIN_M
    return bool(np.any(data.still & near))


def _shifted(t: FloatArray, x: FloatArray, d: float) -> FloatArray:
    return np.asarray(np.interp(t + d, t, x), dtype=np.float64)


def _mode_per_segment(data: FitData, x: FloatArray, freq_hz: float, damping: float) -> FloatArray:
    out = np.empty_like(x)
    for k in np.unique(data.seg):
        sel = data.seg == k
        out[sel] = pitch_mode(x[sel], freq_hz, damping, GRID_DT_S)
    return out


def _solve(data: FitData, hY: FloatArray, d: float, sign: float, scale: float) -> tuple[FloatArray, float]:
    """Least squares ``scale v(t+d) - sign Y = l2 H'Y + l3 t`` (all high-passed alike): (l2, l3), RSS.
    ``sign = 0``: the unconstrained ``v(t+d) = l1 Y + l2 H'Y + l3 t`` instead, (l1, l2, l3)."""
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


def highpass(x: FloatArray, seg: NDArray[np.int64], corner_hz: float, dt_s: float) -> FloatArray:
    """First-order high-pass ``y' = x' - w y``, restarted (from 0) at every segment start."""
    b = 1.0 / (1.0 + 2.0 * math.pi * corner_hz * dt_s)
    out = np.empty(len(x))
    y, prev, seg_prev = 0.0, 0.0, -1
    for k, (xk, sk) in enumerate(zip(x.tolist(), seg.tolist(), strict=True)):
        y = 0.0 if sk != seg_prev else b * (y + xk - prev)  # y_k = b (y_{k-1} + x_k - x_{k-1})
        out[k] = y
        prev, seg_prev = xk, sk
    return out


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
            pitch_gain_rad_per_mps2=round(float(self.pitch_gain_rad_per_mps2), 7),
            pitch_freq_hz=round(float(self.pitch_freq_hz), 3),
            pitch_damping=round(float(self.pitch_damping), 3),
            accel_sign=float(self.accel_sign), speed_scale=round(float(self.speed_scale), 5))

    def format(self) -> str:
        lo, hi = self.excitation_mps2
        rows = [
            ("accelerometer sign", "reversed (-1)" if self.accel_sign < 0 else "as configured (+1)"),
            ("mounting offset", f"{self.accel_offset_mps2:+.4f} m/s^2 "
                                f"({math.degrees(self.accel_offset_mps2 / G_MPS2):+.3f} deg of slope)"),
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
    """Fit the model of the module docstring; ``problems`` says why the data cannot support it, if so.

    Velocity domain (no differentiated speed, whose noise would bias the fit): with ``Y = integral a_meas``
    and the exact inverse ``(1 + gK H)^-1 = 1 - kappa H'`` (``kappa = gK / (1 + gK)``, ``H'`` the mode with
    ``w' = w sqrt(1 + gK)``, ``zeta' = zeta / sqrt(1 + gK)``),
    ``c v(t+d) - s Y = -kappa s H'Y - b (1 - kappa) t + const``, linear in ``kappa`` and ``b`` (the speed
    scale ``c`` is the configured one; the sign ``s`` comes from the unconstrained fit first). Both sides
    are high-passed alike (:func:`highpass`) so that the integrated accelerometer noise does not dominate.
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
    if not (math.isfinite(c) and math.isfinite(f) and math.isfinite(gk)):
        problems.append("the fit is degenerate (no relation between speed and accelerometer)")
    return CalibrationFit(
        accel_offset_mps2=offset, pitch_gain_rad_per_mps2=gk / G_MPS2, pitch_freq_hz=f, pitch_damping=z,
        accel_sign=sign, speed_scale=c, speed_delay_s=d, residual_rms_mps2=math.sqrt(rss / max(n, 1)), r2=r2,
        excitation_mps2=(lo, hi), samples=n, fit_s=n * GRID_DT_S, still_s=float(data.still.sum()) * GRID_DT_S,
        flat_rms_mps2=flat_rms, problems=tuple(problems), road_max_deg=road_deg)


# -- the command -------------------------------------------------------------------------------------------
def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(int(value))
    if isinstance(value, float):
        return repr(float(value))
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {value!r}")


def _table(obj: Any) -> dict[str, Any]:
    """A config dataclass as a TOML table: None left out, ``signal``/``signals`` whichever is in use."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if value is None or (f.name == "signals" and not value):
            continue
        if f.name == "signal" and obj.signals:
            continue
        out[f.name] = dataclasses.asdict(value) if isinstance(value, ValidRule) else value
    return out


def config_toml(cfg: Config, calibration: CalibrationConfig, header: str = "") -> str:
    """The whole effective configuration ``cfg`` (every key explicit, DBC paths absolute) with
    ``calibration`` as its [calibration] table, as TOML text that :func:`load_config` reads back."""
    tables: dict[str, dict[str, Any]] = {
        "bus": _table(cfg.bus), "speed": _table(cfg.speed), "accel": _table(cfg.accel),
        "output": _table(cfg.output), "filter": _table(cfg.filter), "calibration": _table(calibration),
        "dbc": {"files": [str(p.resolve()) for p in cfg.dbc_files]}}
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    for name, table in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


def run_calibrate(cfg: Config, log_path: Path, out_path: Path, channel: str | None = None) -> str:
    """``slope-daemon calibrate LOG --out CALIBRATED.toml``: fit, check, write; the report text.

    Raises CalibrationError (nothing written) when the drive cannot support a calibration."""
    samples = decode_log(cfg, log_path, channel)
    if samples.frames == 0:
        where = f" on channel {channel!r}" if channel else ""
        raise CalibrationError(f"{log_path}: no readable CAN frames{where}")
    result = fit(samples, speed_scale=cfg.calibration.speed_scale)
    if any(p.startswith("not flat") for p in result.problems) and looks_there_and_back(prepare(samples)):
        back = fit(samples, speed_scale=cfg.calibration.speed_scale, there_and_back=True)
        if not back.problems:
            result = back
    report = f"calibrate: {log_path}\n{result.format()}"
    if result.problems:
        raise CalibrationError(f"{log_path}: cannot calibrate: {'; '.join(result.problems)}")
    cal = result.calibration()  # relative to the decoded samples, which is what the estimator corrects
    header = (f"slope-daemon calibrate: {log_path.name} ({cfg.source})\n"
              f"residual RMS {result.residual_rms_mps2:.4f} m/s^2, R^2 {result.r2:.5f}, "
              f"excitation {result.excitation_mps2[0]:+.2f} .. {result.excitation_mps2[1]:+.2f} m/s^2, "
              f"{result.samples} samples")
    tmp = out_path.with_name(out_path.name + ".tmp")
    try:
        tmp.write_text(config_toml(cfg, cal, header), encoding="utf-8")
        load_config(tmp)  # it must load back before it replaces anything
        tmp.replace(out_path)
    except OSError as exc:
        raise CalibrationError(f"{out_path}: cannot write: {exc.strerror}") from exc
    except ConfigError as exc:  # pragma: no cover - a bug in config_toml
        raise CalibrationError(f"{out_path}: the written config does not load back: {exc}") from exc
    finally:
        tmp.unlink(missing_ok=True)
    return f"{report}\nwrote {out_path}"


def sim_calibrator(seed: int) -> CalibrationConfig:
    """The calibration of the simulated car ``seed`` fitted on its ``flat-calibration`` drive, through the
    default config's decode path: an :data:`.accuracy.Calibrator` for the benchmark."""
    from .sim import messages, simulate

    result = fit(decode_frames(load_config(), messages(simulate("flat-calibration", seed).frames)))
    if result.problems:  # pragma: no cover - the scenario is made to be calibratable
        raise CalibrationError(f"flat-calibration seed {seed}: {'; '.join(result.problems)}")
    return result.calibration()
