"""The calibration fit (the model is in :mod:`slope_daemon.tools.calibrate`'s docstring): the sign, the
velocity-domain solution of :mod:`.solver` (with or without the pitch mode, with a reference grade's road
term and its gain), then in the acceleration domain the fit's quality, the road's share of its residual
and what it leaves in the offset, and the refusals, as a :class:`.result.CalibrationFit`."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from slope_daemon.calibration.inputs import GRID_DT_S, MIN_FIT_S, Grade, Samples, prepare, with_road
from slope_daemon.calibration.result import (
    FLAT_LIMIT_MPS2,
    USELESS_OFFSET_SIGMA_MPS2,
    CalibrationFit,
    road_scale,
)
from slope_daemon.calibration.signal import pitch_mode
from slope_daemon.calibration.solver import (
    FREQ_RANGE_HZ,
    mode_per_segment,
    referenced,
    road_coef,
    search,
    shifted,
    solution,
    solve,
)
from slope_daemon.calibration.uncertainty import SlowResidual, slow_residual
from slope_daemon.config import CalibrationConfig
from slope_daemon.errors import CalibrationError
from slope_daemon.units import G_MPS2

MIN_EXCITATION_MPS2 = 1.0  # accelerations and brakings must reach this
FLAT_WINDOW_S = 4.0  # the residual's slow part: a moving average over this
OFFSET_SIGMA_FLOOR_MPS2 = 0.005  # the offset's reported 1-sigma is at least this (model error the fit misses)
DYNAMICS_MIN_SNR = 3.0  # the pitch mode is kept when its frequency is at least this many of its sigmas


ROAD_GAIN_MIN_SNR = 2.0  # a reference's road gain is applied when it is at least this many of its sigmas ...


def _speed_scale_range() -> tuple[float, float]:
    """... and the speed scale it asks for is one the config accepts (a larger gain is no body pitch)."""
    meta = next(f.metadata for f in dataclasses.fields(CalibrationConfig) if f.name == "speed_scale")
    return float(meta["range"].lo), float(meta["range"].hi)


def fit(samples: Samples, speed_scale: float = 1.0, delay_s: float | None = None,
        there_and_back: bool = False, grade: Grade | None = None) -> CalibrationFit:
    """Fit the model of :mod:`.calibrate`; ``problems`` says why the data cannot support it, if so.

    Velocity domain (no differentiated speed, whose noise would bias the fit): with ``Y = integral a_meas``
    and the exact inverse ``(1 + gK H)^-1 = 1 - kappa H'`` (``kappa = gK / (1 + gK)``, ``H'`` the mode with
    ``w' = w sqrt(1 + gK)``, ``zeta' = zeta / sqrt(1 + gK)``),
    ``c v(t+d) - s Y = -kappa s H'Y - b (1 - kappa) t + const``, linear in ``kappa`` and ``b`` (the speed
    scale ``c`` is the configured one; the sign ``s`` comes from the unconstrained fit first). Both sides
    are high-passed alike (:func:`.signal.highpass`) so that the integrated accelerometer noise does not
    dominate. The pitch mode is kept only when the data determine it (its frequency at least
    :data:`DYNAMICS_MIN_SNR` of its sigmas, inside the searched range); else the pitch is static.
    The body pitches under the load transfer of ``a + g sin(grade)`` (the estimator's
    :meth:`.model.DefaultModel.h_a`), so the mode is driven by the whole accelerometer: ``(1 + g K H)^-1``
    of it is ``a + g sin(grade)``, and the road enters ``c v - s Y`` at gain 1.
    ``grade``: a reference grade; its road term ``R = integral g sin(grade)`` is known and taken off
    (``Y - s R``; the mode still sees the whole ``Y``). A gain on it beyond the load transfer (``a_meas``
    reading ``(1 + g K + gamma) g sin(grade)``: a suspension that pitches otherwise under a climb, or the
    reference's scale; a slow term that passes the inverse as ``-gamma (1 - kappa) R``) is fitted too, and
    kept when :data:`ROAD_GAIN_MIN_SNR` and :func:`_speed_scale_range` allow.
    ``there_and_back``: the road's slope profile is fitted too (:func:`with_road`), its columns entering as
    ``-g slope_j``.
    """
    data = prepare(samples, grade)
    if there_and_back:
        data = with_road(data)
    n = int(data.use.sum())
    if n * GRID_DT_S < MIN_FIT_S:
        raise CalibrationError(f"too short: {n * GRID_DT_S:.1f} s of usable driving, need {MIN_FIT_S:.0f} s")
    l1 = solve(data, data.Y, 0.0 if delay_s is None else delay_s, 0.0, 1.0)[0][0]
    sign = 1.0 if l1 >= 0.0 else -1.0
    c = speed_scale
    data = referenced(data, sign)
    sol = solution(data, sign, c, search(data, sign, c, delay_s), delay_s is None)
    dynamic_freq = (float(sol.values[2]), float(sol.sigma[2]))
    dynamics = (dynamic_freq[0] >= DYNAMICS_MIN_SNR * dynamic_freq[1]
                and FREQ_RANGE_HZ[0] < sol.fixed["fp"] < FREQ_RANGE_HZ[1])  # not at a bound of the search
    if not dynamics:
        sol = solution(data, sign, c, search(data, sign, c, delay_s, static=True), delay_s is None)
    gamma = gamma_sigma = math.nan
    applied = False
    if data.ref_int is not None:  # the gain on the known road term, at the same (f', zeta', d)
        found = (sol.fixed["fp"], sol.fixed["zp"], sol.fixed["d"])
        with_gain = solution(dataclasses.replace(data, extra=data.ref_int), sign, c, found, delay_s is None)
        gamma, gamma_sigma = float(with_gain.values[5]), float(with_gain.sigma[5])
        lo_c, hi_c = _speed_scale_range()
        scaled = c * road_scale(gamma, float(with_gain.values[1]))
        applied = abs(gamma) >= ROAD_GAIN_MIN_SNR * gamma_sigma and lo_c <= scaled <= hi_c
        if applied:
            sol = with_gain
    offset, gain, f, z, d, _ = sol.values.tolist()
    fit_sigma = (max(float(sol.sigma[0]), OFFSET_SIGMA_FLOOR_MPS2) if sol.sigma[0] == sol.sigma[0]
                 else math.inf)
    # acceleration domain: quality and flatness, a_meas = s (c u(t+d) + c g K H (u(t+d) + ref / c) + b + road)
    # (the body pitches under the reference's road too: the load transfer of a + g sin, model.h_a)
    m = data.use
    ud = shifted(data.t_s, data.u, d)
    pd = shifted(data.t_s, pitch_mode(data.u, f, z, GRID_DT_S) if f > 0 else data.u, d)
    if data.ref_acc is not None:
        r = data.ref_acc / c
        pd = pd + (pitch_mode(r, f, z, GRID_DT_S) if f > 0 else r)
    road = np.zeros_like(data.y)
    road_deg = math.nan
    if data.road_acc is not None:
        hY = mode_per_segment(data, data.pitch_input, sol.fixed["fp"], sol.fixed["zp"])
        # rad at each knot: the road enters the velocity domain at gain 1 (the pitch mode is driven by the
        # whole accelerometer, road included), the acceleration domain at 1 + g K (the body pitches under it)
        slopes = -road_coef(data, hY, d, sign, c, sol.coef) / G_MPS2
        road = G_MPS2 / (1.0 - (-sign * sol.coef[0])) * (data.road_acc @ slopes)
        road_deg = math.degrees(float(np.max(np.abs(slopes))))
    if applied and data.ref_acc is not None:
        road = gamma * data.ref_acc
    resid = np.where(m, data.y - sign * (c * ud + c * gain * G_MPS2 * pd + offset + road), 0.0)
    slow = slow_residual(resid, m, round(FLAT_WINDOW_S / GRID_DT_S))
    offset_sigma = fit_sigma if there_and_back else max(fit_sigma, slow.offset_sigma_mps2)
    ym = data.y[m]
    rss = float(np.sum(resid[m] ** 2))
    moving_u = ud[m & ~data.still]
    excitation = ((float(np.percentile(moving_u, 1)), float(np.percentile(moving_u, 99))) if moving_u.size
                  else (0.0, 0.0))
    mode = "there-and-back" if there_and_back else "reference" if grade is not None else "flat"
    problems = _problems(mode, excitation, slow, offset_sigma)
    if not (math.isfinite(c) and math.isfinite(f) and math.isfinite(gain) and math.isfinite(offset_sigma)):
        problems.append("the fit is degenerate (no relation between speed and accelerometer)")
    return CalibrationFit(
        accel_offset_mps2=offset, accel_offset_sigma_mps2=offset_sigma, pitch_gain_rad_per_mps2=gain,
        pitch_freq_hz=f, pitch_damping=z,
        accel_sign=sign, speed_scale=c, speed_delay_s=d, residual_rms_mps2=math.sqrt(rss / max(n, 1)),
        r2=1.0 - rss / float(np.sum((ym - ym.mean()) ** 2)) if ym.size > 1 else 0.0,
        excitation_mps2=excitation, samples=n, fit_s=n * GRID_DT_S,
        still_s=float(data.still.sum()) * GRID_DT_S, flat_rms_mps2=slow.rms_mps2, problems=tuple(problems),
        road_max_deg=road_deg, fit_offset_sigma_mps2=fit_sigma, pitch_gain_sigma=float(sol.sigma[1]),
        pitch_freq_sigma_hz=float(sol.sigma[2]) if dynamics else math.nan,
        pitch_damping_sigma=float(sol.sigma[3]) if dynamics else math.nan,
        speed_delay_sigma_s=float(sol.sigma[4]), dynamics=dynamics, dynamic_freq_hz=dynamic_freq,
        road_gain=gamma, road_gain_sigma=gamma_sigma, road_gain_applied=applied,
        slow=None if there_and_back else slow, mode=mode)


def _problems(mode: str, excitation: tuple[float, float], slow: SlowResidual,
              offset_sigma: float) -> list[str]:
    """Why the data cannot support the calibration: too little excitation, a there-and-back fit that
    leaves a slope, or an offset no better known than an uncalibrated car's."""
    lo, hi = excitation
    problems = []
    if lo > -MIN_EXCITATION_MPS2 or hi < MIN_EXCITATION_MPS2:
        problems.append(f"too little excitation (accelerations {lo:+.2f} .. {hi:+.2f} m/s^2, "
                        f"need beyond +-{MIN_EXCITATION_MPS2:.1f})")
    if mode == "there-and-back":
        if slow.rms_mps2 > FLAT_LIMIT_MPS2:
            problems.append(f"not flat with the road cancelled (the residual has a slow part of "
                            f"{slow.rms_mps2:.3f} m/s^2 RMS = {math.degrees(slow.rms_mps2 / G_MPS2):.2f} "
                            f"deg of slope, limit {FLAT_LIMIT_MPS2})")
    elif offset_sigma >= USELESS_OFFSET_SIGMA_MPS2:
        what = "the reference does not explain" if mode == "reference" else "the road"
        problems.append(f"not flat enough: {what} ({slow.road_mps2:.3f} m/s^2 RMS = "
                        f"{math.degrees(slow.road_mps2 / G_MPS2):.2f} deg of slope over "
                        f"{slow.stretches:.0f} independent stretches) leaves the offset uncertain by "
                        f"+-{offset_sigma:.3f} m/s^2, no better than an uncalibrated car "
                        f"(+-{USELESS_OFFSET_SIGMA_MPS2})")
    return problems
