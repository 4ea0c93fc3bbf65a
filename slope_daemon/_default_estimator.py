"""The ``default`` profile: our estimator (:class:`DefaultEstimator`).

Data flow per sample: the calibration and :class:`.prefilter.PitchModel` correct the accelerometer ->
the 4-state :class:`.kalman.KalmanFilter` (predict to the sample's time, gated update) with ``R`` from
:class:`.adaptive.VibrationNoise` and grade changes from :class:`.adaptive.ManeuverDetector` ->
:class:`.records.Estimate` (sigma with the calibration's offset uncertainty, status and reason).

``default`` (:class:`DefaultEstimator`): a 4-state filter ``x = [v, a, s, c]`` (speed m/s, vehicle
acceleration dv/dt m/s^2, ``s = sin(slope)``, its rate ``c = ds/dt`` 1/s) on the samples' own timestamps.
Every sample predicts the state to its own time (``dt`` from the timestamps, clamped) and updates with what
arrived:

* speed ``z_v = v`` (times the calibrated tyre scale); accelerometer ``z_a = a + g*s`` after removing the
  calibrated offset and the body pitch of the calibrated suspension model (``g*cos(i)*theta``);
* process noise in physical units: white jerk ``q_jerk`` (m^2/s^5) integrated over ``dt`` (the discrete
  constant-acceleration ``Q``); the road's slope as a function of *distance* with white curvature
  (``q_curv``, 1/m^3, so ``|v|^3`` in time: the slope-rate state lets rolling hills be followed with a long
  averaging time, which the vibration needs) plus a small random walk per metre (``q_slope_per_m * |v|``).
  The road cannot change under a car that stands still, which makes standstill averaging automatic;
* the accelerometer noise variance (sensor + vibration, growing with speed) is measured on line from the
  sample-to-sample differences (:class:`.adaptive.VibrationNoise`);
* a CUSUM on the normalised speed innovations (:class:`.adaptive.ManeuverDetector`) detects a grade change
  the slow slope model lags behind and inflates the slope, slope-rate and speed covariance once (its drift
  grows with speed: vertical curves are longer on fast roads, and highway vibration colours the innovations);
* the reported sigma is ``sqrt(P_ss)`` plus, in quadrature, the calibration's offset uncertainty, a model
  floor and the lag while the grade changes (0.2 s times the recent slope rate);
* chi-square gating (1 dof) of both inputs; a rejected accelerometer sample is a bump kick, and for the
  next 1.5 s (the body's pitch ringing) the accelerometer is de-weighted 1e4x, so the slope coasts on the
  prediction and the speed while its covariance grows honestly (status DEGRADED "accel rejected"); a long
  burst of rejections re-opens the gate;
* a speed reading of 0 is "below the wheel-speed sensors' threshold" (about 2 km/h), not a measurement of 0:
  it only bounds the speed to ``[0, dropout]``; with a quiet accelerometer it is a standstill, where zero
  speed and acceleration are pseudo-measurements and the slope is the averaged gravity component;
* every feature above can be switched off (``FilterConfig.pitch_compensation`` ... ``vibration_noise``, for
  the ablation benchmark :mod:`.ablation`): the switch is applied once in ``__init__`` by choosing
  constants (an infinite gate or threshold, a zero gain or variance), so the per-sample code is the same;
* time going back more than ``BACK_RESET_S`` or jumping forward more than ``GAP_S`` resets the filter
  (INIT until it has re-converged); smaller reorderings (jitter between the two messages) count as dt = 0.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ._estimator_base import ACCEL_LIMIT_MPS2, SIGMA_LIMIT_RAD, SPEED_LIMIT_MPS, Estimator, finite_or
from .adaptive import ManeuverDetector, VibrationNoise
from .kalman import G_MPS2, KalmanFilter
from .prefilter import PitchModel, RollingVariance
from .records import Estimate, Kind, Status

if TYPE_CHECKING:
    from .config import CalibrationConfig, FilterConfig

BACK_RESET_S = 0.5  # time going back more than this is a new time base: reset
GAP_S = 1.0  # a gap longer than this re-initialises speed and acceleration
V_ZERO_MPS = 0.05  # a speed reading below this is "0": below the wheel-speed sensors' threshold
A_STILL_MPS2 = 0.05  # ... and the estimated acceleration below this (a car pulling away is not standing)
STANDSTILL_S = 0.3  # speed must read 0 this long before a quiet accelerometer means standstill
SPEED_STALE_S = 0.1  # no good speed for this long: DEGRADED "speed missing"
ACCEL_STALE_S = 0.05


class DefaultEstimator(Estimator):
    """Our estimator; see the module docstring. Tuning constants are class attributes (SI units)."""

    profile = "default"
    q_jerk = 4.0  # white jerk spectral density, (m/s^3)^2 * s = m^2/s^5
    q_slope_per_m = 1e-7  # slope (sine) random-walk density per metre travelled, 1/m
    q_curv = 1e-10  # slope curvature (d2 sin(slope)/dx2) white noise density, 1/m^3
    init_rate_var = 1e-6  # initial slope-rate variance, 1/s^2
    q_slope_floor = 1e-9  # ... and per second at standstill, 1/s
    r_speed = 0.012**2  # speed noise variance (sensor noise 0.01 m/s + 0.01 km/h quantisation), m^2/s^2
    r_accel0 = 0.03**2  # initial white-equivalent accelerometer noise variance, m^2/s^4 (then measured)
    r_zupt_v = 0.01**2  # standstill pseudo-measurements: speed 0, m^2/s^2 ...
    r_zupt_a = 0.01**2  # ... and acceleration 0, m^2/s^4
    vib_beta = 0.01  # vibration-level average weight per accelerometer sample (~1 s)
    vib_scale = 3.0  # R = this * measured variance + floor: vibration is coloured (see VibrationNoise)
    r_accel_floor = 0.01**2  # sensor noise and quantisation, m^2/s^4
    init_accel_var = 1.0  # vehicle acceleration variance at start-up (and after a gap), m^2/s^4
    gate = 16.0  # chi-square gate, 1 dof (4 sigma)
    bump_hold_s = 1.5  # after a rejected accelerometer sample the pitch mode rings this long, s ...
    bump_r_scale = 1e4  # ... and the accelerometer noise variance is multiplied by this meanwhile
    max_rejects = 30  # consecutive rejected accelerometer samples before the gate re-opens
    quiet_var = 0.05**2  # accelerometer variance over the quiet window that allows standstill, m^2/s^4
    dropout_mps = 2.0 / 3.6  # wheel-speed sensors read 0 below this, m/s
    cusum_drift = 0.5  # manoeuvre detector on the normalised speed innovations: drift ...
    cusum_drift_per_mps = 0.015  # ... growing above 10 m/s (vertical curves get longer with design speed)
    cusum_threshold = 6.0  # ... and threshold
    step_var = math.radians(2.0) ** 2  # slope variance added when it trips (a grade change), rad^2
    step_rate_var = 1e-4  # ... and slope-rate variance, 1/s^2
    step_speed_gain = 0.6  # ... and the speed variance added, times the squared speed innovation
    lag_s = 0.2  # the estimate lags a grade change by about this: sigma^2 += (lag * slope rate)^2, s
    rate_tau_s = 0.2  # time constant of the slope-rate average (0.05 per sample at 10 ms)
    sigma_floor_rad = math.radians(0.05)  # model error not in P, added in quadrature (with the offset's)
    sigma_valid_rad = math.radians(1.0)  # INIT until the slope sigma is below this

    def __init__(self, cfg: FilterConfig, cal: CalibrationConfig) -> None:
        self.offset = float(cal.accel_offset_mps2)
        offset_sigma = float(cal.accel_offset_sigma_mps2) / G_MPS2  # as a slope sine
        self.sigma_sys2 = self.sigma_floor_rad**2 + offset_sigma * offset_sigma
        self.accel_sign = float(cal.accel_sign)
        self.speed_scale = float(cal.speed_scale)
        if cfg.pitch_compensation:
            self.pitch = PitchModel(cal.pitch_gain_rad_per_mps2, cal.pitch_freq_hz, cal.pitch_damping)
        else:  # static zero pitch: theta = 0 * a
            self.pitch = PitchModel(0.0, 0.0, 0.0)
        self.dropout_handling = bool(cfg.dropout_handling)
        # switches as constants: the hot path below is the same whichever are on
        self.gate_a = self.gate if cfg.bump_rejection else math.inf  # accel gate: inf = never reject
        if not cfg.standstill_mode:
            self.quiet_var = -math.inf  # no variance is below this: never standstill
        if not cfg.slope_rate_state:  # the rate state stays at c = 0 with zero variance for ever
            self.q_curv = self.init_rate_var = self.step_rate_var = 0.0
        vib_beta = self.vib_beta if cfg.vibration_noise else 0.0  # beta = 0: R stays at the initial value
        delay = float(cfg.speed_delay_s)
        self.kf = KalmanFilter(4, 2)
        self.h_v = np.array([1.0, -delay, 0.0, 0.0])  # z_v = v(t - delay) ~ v - delay * a
        self.h_a = np.array([0.0, 1.0, G_MPS2, 0.0])  # z_a = a + g * s
        self.noise_a = VibrationNoise(self.r_accel0, vib_beta, self.vib_scale, self.r_accel_floor)
        self.quiet = RollingVariance(50)
        threshold = self.cusum_threshold if cfg.grade_change_detector else math.inf  # inf: never trips
        self.cusum = ManeuverDetector(self.cusum_drift, threshold)
        self.reset()

    def reset(self) -> None:
        kf = self.kf
        kf.x[:] = 0.0
        kf.P[:] = np.diag([1.0, 2.0**2, 0.2**2, self.init_rate_var])
        kf.Q[:] = 0.0
        kf.F[:] = np.eye(4)
        self.pitch.reset()
        self.noise_a.reset()
        self.quiet.reset()
        self.cusum.reset()
        self.t = math.nan  # time of the state, s
        self.t_start = math.nan
        self.t_speed = -math.inf  # last good speed / accelerometer sample
        self.t_accel = -math.inf
        self.t_zero = math.nan  # since when the speed reads 0 (NaN: it does not)
        self.missing = {Kind.SPEED: -math.inf, Kind.ACCEL: -math.inf}
        self.v_in = math.nan
        self.a_in = math.nan
        self.have_speed = False
        self.have_accel = False
        self.rejects = 0
        self.s_prev = 0.0
        self.s_rate = 0.0  # recent slope rate of the estimate, 1/s
        self.t_bump = -math.inf  # last rejected accelerometer sample (a bump kick)
        self.valid_once = False
        self.standstill = False

    # -- time -------------------------------------------------------------------------------------------
    def _advance(self, t: float) -> bool:
        """Predict the state to ``t``. False when the sample must be dropped (time went back: reset)."""
        dt = t - self.t
        if dt != dt:  # first sample
            self.t = self.t_start = t
            return True
        if dt <= 0.0:
            if dt < -BACK_RESET_S:
                self.reset()
                return False
            return True  # out of order by jitter: treat as simultaneous
        kf = self.kf
        if dt > GAP_S:  # a gap: speed, acceleration and the road under the car are unknown again
            self.reset()
            self.t = self.t_start = t
            return True
        v = kf.x.item(0)
        av = v if v > 0.0 else -v
        q_s = self.q_slope_per_m * av + self.q_slope_floor
        qj = self.q_jerk
        dt2 = dt * dt
        F = kf.F
        Q = kf.Q
        F[0, 1] = dt  # v(k) = v(k-1) + a(k-1) dt
        Q[0, 0] = qj * dt2 * dt / 3.0  # Q = qj [[dt^3/3, dt^2/2], [dt^2/2, dt]] (white jerk) ...
        Q[0, 1] = Q[1, 0] = qj * dt2 / 2.0
        Q[1, 1] = qj * dt
        F[2, 3] = dt  # s(k) = s(k-1) + c(k-1) dt
        qc = self.q_curv * av * av * av  # slope-rate noise: white slope curvature per metre, ~ |v|^3 in time
        Q[2, 2] = q_s * dt + qc * dt2 * dt / 3.0  # ... + slope random walk q_s dt + integrated rate noise
        Q[2, 3] = Q[3, 2] = qc * dt2 / 2.0
        Q[3, 3] = qc * dt
        kf.predict()  # x = F x, P = F P F^T + Q
        self.pitch.step(dt, kf.x.item(1))
        self.t = t
        return True

    # -- inputs -----------------------------------------------------------------------------------------
    def on_missing(self, t_s: float, kind: Kind) -> None:
        self.missing[kind] = t_s

    def on_speed(self, t_s: float, speed_mps: float) -> None:
        if not (math.isfinite(speed_mps) and abs(speed_mps) <= SPEED_LIMIT_MPS and math.isfinite(t_s)):
            self.missing[Kind.SPEED] = t_s
            return
        v = speed_mps * self.speed_scale
        self.v_in = speed_mps
        if not self._advance(t_s):
            return
        self.t_speed = t_s
        kf = self.kf
        if v < V_ZERO_MPS:  # reads 0: the speed is somewhere in [0, dropout]
            if self.t_zero != self.t_zero:
                self.t_zero = t_s
            if self.dropout_handling:
                xv = kf.x.item(0)
                if not self.have_speed:
                    kf.x[0] = 0.5 * self.dropout_mps
                    kf.P[0, 0] = self.dropout_mps**2 / 12.0
                elif xv > self.dropout_mps:
                    kf.update_state(0, self.dropout_mps, self.r_speed)
                elif xv < 0.0:
                    kf.update_state(0, 0.0, self.r_speed)
                self.have_speed = True
                return
            # dropout handling off: the 0 is a speed measurement like any other (below)
        elif self.t_zero == self.t_zero:  # moving again: the next stop starts a new quiet window
            self.quiet.reset()
            self.t_zero = math.nan
        if not self.have_speed:
            kf.x[0] = v
            kf.P[0, 0] = self.r_speed
        elif kf.update_row(self.h_v, v, self.r_speed, 0, self.gate * 4.0):
            self.cusum.drift = self.cusum_drift + self.cusum_drift_per_mps * max(v - 10.0, 0.0)
            if self.cusum.push(kf.y.item(0) / math.sqrt(kf.S.item(0))):
                # innovations biased: the grade changed. Let the slope and its rate move, and the speed
                # error that piled up go into the speed (not into an overshoot of the slope)
                kf.P[2, 2] += self.step_var
                kf.P[3, 3] += self.step_rate_var
                kf.P[0, 0] += self.step_speed_gain * kf.y.item(0) ** 2
        else:
            kf.P[0, 0] += kf.y.item(0) ** 2  # a jump the model did not expect: trust the sensor
            kf.update_row(self.h_v, v, self.r_speed, 0)
        self.have_speed = True

    def on_accel(self, t_s: float, accel_mps2: float) -> bool:
        if not (math.isfinite(accel_mps2) and abs(accel_mps2) <= ACCEL_LIMIT_MPS2 and math.isfinite(t_s)):
            self.missing[Kind.ACCEL] = t_s
            return False
        self.a_in = accel_mps2
        if not self.have_speed or not self._advance(t_s):
            return False
        dt_a = t_s - self.t_accel
        self.t_accel = t_s
        kf = self.kf
        x = kf.x
        s = x.item(2)
        c2 = 1.0 - s * s  # cos^2(slope); remove offset and pitch: f = a + g sin(i + theta) + offset
        g_cos = G_MPS2 * math.sqrt(c2) if c2 > 0.0 else 0.0
        z = self.accel_sign * accel_mps2 - self.offset - g_cos * self.pitch.theta
        zero = self.t_zero
        if zero == zero:  # speed reads 0: standing or creeping? (the quiet window runs only meanwhile)
            var = self.quiet.push(z)
            self.standstill = (t_s - zero >= STANDSTILL_S and var < self.quiet_var
                               and abs(x.item(1)) < A_STILL_MPS2)
        else:
            self.standstill = False
        if not self.have_accel:  # first sample: a + g*s = z is known, the split is not
            self._init_accel(z)
            return True
        if self.standstill:
            kf.update_state(0, 0.0, self.r_zupt_v)  # standing: v = 0 ...
            kf.update_state(1, 0.0, self.r_zupt_a)  # ... and a = 0
        hold = t_s - self.t_bump < self.bump_hold_s
        r = self.noise_a.push(z, hold)  # R from the vibration level
        if hold:  # the body still rings after a bump: lean on the speed
            r *= self.bump_r_scale
        if kf.update_row(self.h_a, z, r, 1, self.gate_a):
            self.rejects = 0
            s_new = x.item(2)
            if 0.0 < dt_a < 0.1:  # an average in time, not per sample: frames stamped in pairs (USB adapters)
                # must not turn filter noise over a tiny dt into a large rate
                w = min(dt_a / self.rate_tau_s, 1.0)
                self.s_rate += w * ((s_new - self.s_prev) / dt_a - self.s_rate)
            self.s_prev = s_new
        else:
            self.rejects += 1
            self.t_bump = t_s
            if self.rejects > self.max_rejects:  # not a bump any more: the model is off, re-open the gate
                kf.P[1, 1] += kf.y.item(1) ** 2
                kf.update_row(self.h_a, z, r, 1)
                self.rejects = 0
        if not (abs(x.item(2)) < 0.9 and abs(x.item(0)) < 1e3 and math.isfinite(kf.P.item(10))):
            self.reset()  # numerically lost (cannot happen with plausible inputs): start again
        return True

    def _init_accel(self, z: float) -> None:
        kf = self.kf
        sa2 = self.init_accel_var
        kf.x[1] = 0.0
        kf.x[2] = finite_or(z / G_MPS2, 0.0, 0.5)
        P = kf.P
        P[0, 1] = P[1, 0] = P[0, 2] = P[2, 0] = P[1, 3] = P[3, 1] = P[2, 3] = P[3, 2] = 0.0
        kf.x[3] = 0.0
        P[1, 1] = sa2
        P[2, 2] = sa2 / G_MPS2**2 + 1e-6
        P[1, 2] = P[2, 1] = -sa2 / G_MPS2
        self.have_accel = True

    # -- output -----------------------------------------------------------------------------------------
    def estimate(self, t_s: float) -> Estimate:
        kf = self.kf
        s = finite_or(kf.x.item(2), 0.0, 0.7)
        slope = math.asin(s)
        p_ss = kf.P.item(10)
        var = p_ss / (1.0 - s * s) if p_ss == p_ss and p_ss > 0.0 else SIGMA_LIMIT_RAD**2
        lag = self.lag_s * self.s_rate  # while the grade changes the estimate lags: say so
        var += lag * lag
        sigma = min(math.sqrt(var + self.sigma_sys2), SIGMA_LIMIT_RAD)
        status, reason = Status.VALID, ""
        if not self.have_speed or self.t_accel == -math.inf:
            status, reason = Status.INIT, "no data"
        elif not self.valid_once:
            if sigma < self.sigma_valid_rad and t_s - self.t_start >= 0.5:
                self.valid_once = True
            else:
                status, reason = Status.INIT, "converging"
        if status is Status.VALID:
            # a missing sample counts only if it is newer than the last good one and not in the future
            # (after a clock step back, a flag stamped in the old base must not hold DEGRADED for an hour)
            if t_s - self.t_speed > SPEED_STALE_S or self.t_speed < self.missing[Kind.SPEED] <= t_s:
                status, reason = Status.DEGRADED, "speed missing"
            elif t_s - self.t_accel > ACCEL_STALE_S or self.t_accel < self.missing[Kind.ACCEL] <= t_s:
                status, reason = Status.DEGRADED, "accel missing"
            elif self.rejects >= 3 or t_s - self.t_bump < self.bump_hold_s:
                status, reason = Status.DEGRADED, "accel rejected"
        return Estimate(t_s, slope, sigma, status, self.v_in, self.a_in, reason)
