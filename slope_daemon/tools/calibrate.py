"""``slope-daemon calibrate``: the accelerometer's mounting offset and sign, the body pitch and the speed
signal's lag fitted on a drive (nearly flat, there and back, or on any road against a reference grade),
each with its 1-sigma, written into a config the daemon then uses.

Model. The longitudinal accelerometer reads (``sensors`` of the simulator, the estimator's inverse)::

    a_meas(t) = s * (a(t) + g * theta(t) + b + (1 + gamma) g sin(grade(t))),   a = c * dv_m/dt(t + d),
    theta'' + 2 zeta w theta' + w^2 theta = w^2 K (a + g sin(grade))             (w = 2 pi f)

with ``s`` the sign (+1, or -1 for a sensor mounted backwards), ``b`` the offset (m/s^2), ``v_m`` the CAN
speed, ``c`` the speed scale (true / reported, tyres), ``d`` the speed signal's lag (s), ``K`` the steady
pitch gain (rad per m/s^2; the body pitches with the load transfer of the tyres' whole force, ``a + g
sin(grade)``, as in the estimator's :meth:`.model.DefaultModel.h_a`), ``f``, ``zeta`` the pitch mode,
``gamma`` the accelerometer's extra gain on the road beyond that (a suspension geometry that pitches
differently under a climb, or the reference's scale). On a road assumed flat the grade term is 0; with a
reference grade it is known, and ``gamma`` is fitted. The fit is in the velocity domain
(:func:`.fit.fit`, :mod:`.solver`): linear in the offset, the gain and ``gamma`` for each ``(f, zeta,
d)``, which a grid and pattern search finds. The steady gain ``c (1 + g K)`` is what the data pins best;
``c`` and ``K`` separate only through the pitch mode's dynamics, so a drive with brisk changes of
acceleration is needed for both. The pitch mode is kept only where the data determine it (else static).

Both sides are smoothed by the same zero-phase Gaussian (the derivative of the Gaussian applied to the
speed gives ``u``), which leaves the linear model exact. Samples near the wheel-speed dropout (speed under
1 m/s, where 0 is read while the car creeps) are left out, except the inside of a standstill, which pins
the offset; so are those where a reference is unknown. Refusals (:class:`CalibrationError`, nothing
written): too short, too little excitation (accelerations not spanning +-1 m/s^2), or an offset no better
known than an uncalibrated car's (:data:`.result.USELESS_OFFSET_SIGMA_MPS2`).

Time. A log whose clock steps or pauses (:mod:`slope_daemon.pipeline.segments`) is fitted on its longest
segment (:meth:`.inputs.Samples.longest`), on a grid as long as that segment. A reference's ``t`` is the
log's clock.

Uncertainty. Every 1-sigma comes from the least-squares Jacobian, the residual's variance inflated by its
integrated autocorrelation time (``n / tau`` effective samples), carried to each parameter by the delta
method (:mod:`.uncertainty`); the offset's has a floor of 0.005 m/s^2 (0.03 deg). Without a reference, the
residual's slow part (a 4 s mean) that the noise does not explain is the road: the offset takes the drive's
mean slope, which one-way data cannot see, so its sigma is at least the road's RMS over the square root of
(its independent stretches - 1) (:class:`.uncertainty.SlowResidual`). It is written as
``accel_offset_sigma_mps2``, which the ``default`` estimator adds to its published sigma.

Written. The fitted ``[calibration]`` and ``[filter] speed_delay_s`` = the lag (``--keep-speed-delay``
keeps the config's), searched in :data:`.solver.DELAY_RANGE_S` (an accelerometer 50 ms late .. a speed
150 ms late; a fit near either end says so; by hand the key takes -0.1 .. 0.5 s). A negative lag is a speed
that leads: the accelerometer is the later signal (filtered in its ECU), and the estimator's speed row
``v(t - delay) ~ v - delay * a`` models that as well. Real drives decide: replayed with their fitted
7-13 ms the calibrated KITTI drives do better than with 0 (README "Calibration"), and so does the RAV4 with
its -45 ms, although on the simulator the ``default`` estimator, tuned with 0, does worse with the
simulated cars' 25 ms on four of five scenarios. A reference's road gain, when determined and within a
body's pitch, is written by dividing ``[accel] scale``, ``speed_scale`` and the offset by ``1 + gamma``
(:attr:`.result.CalibrationFit.accel_scale_factor`), which keeps the estimator's model exact.

There and back. A drive out and back over the same road, turning (with a stop) at half the distance, sees
each slope once as ``+slope`` and once as ``-slope``, while offset and pitch keep their sign: when the
one-way fit shows a road (a slow residual above :data:`.result.FLAT_LIMIT_MPS2`) and the drive has a stop
at half its distance, the road's slope profile (every 25 m of position) is fitted as well
(:func:`with_road`), and that calibration is taken if the residual is then flat.

The speed scale and the pitch gain cannot be told apart without a distance reference (both scale the
accelerometer's response to dv/dt; only the pitch mode's lag differs, by a few ms, which the speed signal's
own lag and the ECU clocks' drift swamp): the speed scale stays the configured one (unless a road gain is
written) and the fitted gain is the effective one, ``(c (1 + g K) / c_cfg - 1) / g``.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import stat
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from slope_daemon.calibration.fit import fit
from slope_daemon.calibration.inputs import (
    Grade,
    Samples,
    decode_frames,
    decode_log,
    looks_there_and_back,
    prepare,
)
from slope_daemon.calibration.result import FLAT_LIMIT_MPS2
from slope_daemon.calibration.write import config_toml
from slope_daemon.config import CalibrationConfig, Config, load_config
from slope_daemon.errors import CalibrationError, ConfigError, LogError
from slope_daemon.outputs import atomic_output, check_outputs
from slope_daemon.tools.progress import Progress
from slope_daemon.tools.reference import load_reference, require_overlap


def load_grade(path: Path) -> Grade:
    """The reference grade of ``path``, read by the one reference reader (:func:`.reference.load_reference`):
    a LogError (exit 9) for a file that cannot be read or has no row with a known slope."""
    ref = load_reference(path)
    slope = np.radians(np.asarray(ref.columns["slope_deg"], dtype=np.float64))
    if not np.isfinite(slope).any():
        raise LogError(f"{path}: no row with a known slope")
    return Grade(ref.t_s, slope)


def require_grade_overlap(grade: Grade, samples: Samples, path: Path, log_path: Path) -> None:
    """A LogError unless the reference's known rows overlap the log's samples in time (another drive, or
    another clock)."""
    log_t = np.concatenate((samples.t_speed_s, samples.t_accel_s))
    if log_t.size:
        require_overlap(log_t, grade.t_s[np.isfinite(grade.slope_rad)], str(log_path), str(path))


def run_calibrate(cfg: Config, log_path: Path, out_path: Path, channel: str | None = None,
                  inputs: Iterable[Path] = (), reference: Path | None = None,
                  write_delay: bool = True) -> str:
    """``slope-daemon calibrate LOG --out CALIBRATED.toml [--reference REF.csv] [--keep-speed-delay]``: fit,
    check, write; the report text. The fitted speed lag is written as ``[filter] speed_delay_s`` (negative:
    the accelerometer is the later signal) unless ``write_delay`` is false (the config's stays).

    Raises OutputError (before reading anything) when ``out_path`` is the log or one of ``inputs`` or
    cannot be written, LogError when the log has no readable frame or the reference cannot be read or
    used, CalibrationError (nothing written) when the drive cannot support a calibration."""
    inputs = [log_path, *inputs, *([reference] if reference is not None else [])]
    check_outputs([out_path], inputs)
    grade = load_grade(reference) if reference is not None else None  # refused before the log is read
    with Progress("calibrate", 2) as bar:  # on stderr: decoding the log, then the fit (a long drive: minutes)
        samples = decode_log(cfg, log_path, channel)
        bar.advance(frames=len(samples.t_speed_s) + len(samples.t_accel_s))
        if grade is not None and reference is not None:
            require_grade_overlap(grade, samples, reference, log_path)
        result = fit(samples, speed_scale=cfg.calibration.speed_scale, grade=grade)
        if (grade is None and result.flat_rms_mps2 > FLAT_LIMIT_MPS2
                and looks_there_and_back(prepare(samples))):
            back = fit(samples, speed_scale=cfg.calibration.speed_scale, there_and_back=True)
            if not back.problems:
                result = back
        bar.advance()
    report = f"calibrate: {log_path}\n{result.format()}"
    if result.problems:
        raise CalibrationError(f"{log_path}: cannot calibrate: {'; '.join(result.problems)}")
    cal = result.calibration()  # relative to the decoded samples, which is what the estimator corrects
    # to 0.1 ms (+ 0.0: never -0.0); the searched range is inside the key's (solver.DELAY_RANGE_S)
    delay_s = round(result.speed_delay_s, 4) + 0.0 if write_delay else cfg.filter.speed_delay_s
    meaning = "the speed lags the accelerometer" if delay_s >= 0.0 else "the accelerometer lags the speed"
    delay_note = (f"[filter] speed_delay_s = {delay_s} written ({meaning})" if write_delay else
                  f"[filter] speed_delay_s kept at {delay_s} (--keep-speed-delay)")
    written = dataclasses.replace(
        cfg, filter=dataclasses.replace(cfg.filter, speed_delay_s=delay_s),
        accel=dataclasses.replace(cfg.accel, scale=round(cfg.accel.scale * result.accel_scale_factor, 6)))
    against = f" against {reference.name}" if reference is not None else ""
    header = (f"slope-daemon calibrate: {log_path.name}{against} ({cfg.source})\n"
              f"residual RMS {result.residual_rms_mps2:.4f} m/s^2, R^2 {result.r2:.5f}, "
              f"excitation {result.excitation_mps2[0]:+.2f} .. {result.excitation_mps2[1]:+.2f} m/s^2, "
              f"{result.samples} samples\n"
              f"speed lag {1000 * result.speed_delay_s:+.0f} +- {1000 * result.speed_delay_sigma_s:.0f} ms; "
              f"{delay_note}")
    with atomic_output(out_path, inputs) as out:
        out.write(config_toml(written, cal, header))
        out.flush()
        if stat.S_ISREG(os.fstat(out.fileno()).st_mode):  # it must load back before it replaces anything
            try:
                load_config(Path(out.name))
            except ConfigError as exc:  # pragma: no cover - a bug in config_toml, not the user's: exit 1
                raise RuntimeError(f"{out_path}: the written config does not load back: {exc}") from exc
    return f"{report}\n{delay_note}\nwrote {out_path}"


@functools.cache
def sim_calibrator(seed: int) -> CalibrationConfig:
    """The calibration of the simulated car ``seed`` fitted on its ``flat-calibration`` drive, through the
    default config's decode path: an :data:`.benchmark.Calibrator` for the benchmark. Deterministic, so it
    is computed once per seed and process (the benchmark asks for it once per case)."""
    from slope_daemon.sim import messages, simulate

    result = fit(decode_frames(load_config(), messages(simulate("flat-calibration", seed).frames)))
    if result.problems:  # pragma: no cover - the scenario is made to be calibratable
        raise CalibrationError(f"flat-calibration seed {seed}: {'; '.join(result.problems)}")
    return result.calibration()
