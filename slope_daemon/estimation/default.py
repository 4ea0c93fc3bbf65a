"""The ``default`` profile: our estimator (:class:`DefaultEstimator`).

Data flow per sample: the calibration and :class:`.prefilter.PitchModel` correct the accelerometer ->
the 4-state :class:`.kalman.KalmanFilter` (predict to the sample's time, gated update) with ``R`` from
:class:`.adaptive.VibrationNoise` and grade changes from :class:`.adaptive.ManeuverDetector` ->
:class:`.records.Estimate` (sigma with the calibration's offset uncertainty, status and reason).

``default`` (:class:`DefaultEstimator`): the model of :class:`.model.DefaultModel` (``F``, ``Q``,
``H`` and its constants, shared with the RTS smoother :mod:`.smooth`), a 4-state filter
``x = [v, a, s, c]`` (speed m/s, vehicle
acceleration dv/dt m/s^2, ``s = sin(slope)``, its rate ``c = ds/dt`` 1/s) on the samples' own timestamps.
Every sample predicts the state to its own time (``dt`` from the timestamps, clamped) and updates with what
arrived:

* speed ``z_v = v`` (times the calibrated tyre scale); accelerometer ``z_a = (1 + g K) (a + g s)`` after
  removing the calibrated offset: the body pitches with the load transfer of the tyres' force ``a + g s``
  (``h_a``); a calibrated pitch mode's dynamic rest, ``g cos(i) (theta - K f)``, is taken off ``z`` (the
  mode driven by the predicted ``f = a + g s``, started settled at the force it reads);
* process noise in physical units: white jerk ``q_jerk`` (m^2/s^5) integrated over ``dt`` (the discrete
  constant-acceleration ``Q``); the road's slope a random walk while moving (``q_slope_per_s``, per metre at
  a crawl, per second above it, falling with the speed: see :mod:`.model`), sized on real drives; with the
  optional slope-rate state (``slope_rate_state``, off by default: it did not help on the real drives) also
  white curvature (``q_curv``, 1/m^3). The road cannot change under a car that stands still, which makes
  standstill averaging automatic;
* the accelerometer noise variance (sensor + vibration, growing with speed) is measured on line from the
  sample-to-sample differences (:class:`.adaptive.VibrationNoise`);
* optionally (``grade_change_detector``, off by default: it trips on real, processed wheel speeds and
  doubled the RAV4's error) a CUSUM on the normalised speed innovations (:class:`.adaptive.ManeuverDetector`)
  detects a grade change and inflates the slope, slope-rate and speed covariance once;
* the reported sigma is ``sqrt(P_ss)`` plus, in quadrature, the calibration's offset uncertainty, a model
  floor and the lag while the grade changes (0.2 s times the recent slope rate);
* chi-square gating (1 dof) of both inputs; a rejected accelerometer sample is a bump kick, and for the
  next 1.5 s (the body's ringing) the kick's variance, decaying over ``ring_tau_s``, is added to R, so the
  slope leans on the prediction and the speed while its covariance grows honestly (status DEGRADED "accel
  rejected"); a long burst of outliers (judged by the sensor's own noise, also while de-weighted) re-opens
  the gate (:class:`.adaptive.BumpRinging`);
* the speed's noise variance is the model's plus the signal's quantisation, ``step^2 / 12`` with the step
  measured on line (:class:`.prefilter.Resolution`): a coarse speed signal (a cluster's 0.5 km/h) is not
  read as a run of jumps and grade changes;
* a speed reading of 0 is "below the wheel-speed sensors' threshold" (about 2 km/h), not a measurement of 0:
  it only bounds the speed to ``[0, dropout]``; with a quiet accelerometer it is a standstill, where zero
  speed, acceleration and slope rate are pseudo-measurements and the slope is the averaged gravity
  component (:class:`.standstill.Standstill`);
* every feature above can be switched off (``FilterConfig.pitch_compensation`` ... ``vibration_noise``, for
  the ablation benchmark :mod:`.ablation`): the switch is applied once in ``__init__`` by choosing
  constants (an infinite gate or threshold, a zero gain or variance), so the per-sample code is the same;
* windows are in seconds (``quiet_window_s``, ``vib_tau_s``, ``reject_reopen_s``, ...) and become sample
  counts with the accelerometer's *measured* frame period (:class:`.prefilter.SamplePeriod` over blocks of
  20 frames, flagged frames included; the nominal 10 ms until measured, re-counted when the period moves
  more than 5 %), so a 10 Hz input keeps the time constants and 100 Hz gives the former counts; each input
  is stale (DEGRADED "speed missing" / "accel missing") after 2.5 (speed) or 1.5 (accelerometer) of its
  own measured periods (:class:`.freshness.InputClock`);
* the convergence latch (INIT "converging" until the sigma is below ``sigma_valid_rad``) is set by the
  accelerometer updates, after which the pipeline publishes; :meth:`DefaultEstimator.estimate` is a pure read;
* time going back more than ``BACK_RESET_S`` or jumping forward more than the model's ``gap_s`` resets the
  filter
  (INIT until it has re-converged); smaller reorderings (jitter between the two messages) count as dt = 0.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from slope_daemon.estimation.adaptive import BumpRinging, ManeuverDetector, VibrationNoise
from slope_daemon.estimation.base import (
    ACCEL_LIMIT_MPS2,
    SIGMA_LIMIT_RAD,
    SLOPE_LIMIT_SIN,
    SPEED_LIMIT_MPS,
    Estimator,
    finite_or,
)
from slope_daemon.estimation.freshness import InputClock
from slope_daemon.estimation.kalman import KalmanFilter
from slope_daemon.estimation.model import DIM_X, A, C, DefaultModel, S, V
from slope_daemon.estimation.prefilter import PitchModel, Resolution, samples_in
from slope_daemon.estimation.standstill import Standstill
from slope_daemon.records import Estimate, Kind, Status
from slope_daemon.units import G_MPS2

if TYPE_CHECKING:
    from slope_daemon.config import CalibrationConfig, FilterConfig

BACK_RESET_S = 0.5  # time going back more than this is a new time base: reset
SPEED_STALE_S = 0.1  # no good speed for this long: DEGRADED "speed missing" (or 2.5 of its own periods)
ACCEL_STALE_S = 0.05  # ... accelerometer (or 1.5 of its periods: a 10 Hz input is 0.1 s old at each frame)
SPEED_STALE_PERIODS = 2.5
ACCEL_STALE_PERIODS = 1.5
NOMINAL_PERIOD_S = 0.01  # the accelerometer's period until measured, when neither config nor DBC gives one, s
PERIOD_BAND = 0.05  # the windows' sample counts are re-counted when the period moves more than this (5 %)
PERIOD_BLOCK = 20  # the accelerometer period is measured over blocks of this many frame intervals ...
PERIOD_MEMORY = 25  # ... averaged over about this many blocks (500 frames, 5 s at 100 Hz)
SPEED_PERIOD_BLOCK = 4  # the speed's period over blocks of this many intervals (0.4 s at 10 Hz: measured
# before the first VALID; it only sets when the speed is stale)
CONVERGE_MIN_S = 0.5  # INIT for at least this long after start-up or a reset, s
RATE_MAX_DT_S = 0.1  # the slope-rate average takes accelerometer intervals shorter than this, s
LOST_SIN = 0.9  # |sin(slope)| beyond this, |v| beyond LOST_SPEED_MPS or P_ss not > 0: numerically lost
LOST_SPEED_MPS = 1e3
INIT_SIN_LIMIT = 0.5  # the first accelerometer sample's slope sine is clamped to this
INIT_SLOPE_VAR = 1e-6  # ... and its variance is the acceleration's share plus this (sine^2)
Z_V, Z_A = 0, 1  # the filter's measurement slots (its y[j], S[j]): speed, accelerometer
_PSS = S * DIM_X + S  # P[S, S] in the filter's flat P (KalmanFilter.Pm)


class DefaultEstimator(Estimator):
    """Our estimator; see the module docstring. The model's constants are in :attr:`model`
    (:class:`.model.DefaultModel`), the estimator's own tuning constants are class attributes."""

    profile = "default"
    r_accel0 = 0.03**2  # initial white-equivalent accelerometer noise variance, m^2/s^4 (then measured)
    vib_tau_s = 1.0  # time constant of the vibration-level average (VibrationNoise's beta = period / this), s
    vib_scale = 3.0  # R = this * measured variance + floor: vibration is coloured (see VibrationNoise)
    init_accel_var = 1.0  # vehicle acceleration variance at start-up (and after a gap), m^2/s^4
    gate_speed = 64.0  # chi-square gate of a speed sample, 1 dof (8 sigma)
    bump_hold_s = 1.5  # after a rejected accelerometer sample the body rings at most this long, s ...
    ring_tau_s = 1.0  # ... its variance decaying with this time constant, s (see adaptive.BumpRinging)
    reject_reopen_s = 0.3  # rejected accelerometer samples in a row for longer than this re-open the gate, s
    reject_degraded_s = 0.03  # ... and for this long make the status DEGRADED "accel rejected", s
    lag_s = 0.2  # the estimate lags a grade change by about this: sigma^2 += (lag * slope rate)^2, s
    cusum_drift = 0.5  # manoeuvre detector on the normalised speed innovations: drift ...
    cusum_drift_per_mps = 0.015  # ... growing above cusum_drift_from_mps (vertical curves get longer with
    cusum_drift_from_mps = 10.0  # design speed, and highway vibration colours the innovations), m/s ...
    cusum_threshold = 6.0  # ... and threshold
    step_var = math.radians(2.0) ** 2  # slope variance added when it trips (a grade change), rad^2
    step_rate_var = 1e-4  # ... and slope-rate variance, 1/s^2
    step_speed_gain = 0.6  # ... and the speed variance added, times the squared speed innovation
    rate_tau_s = 0.2  # time constant of the slope-rate average, s
    sigma_valid_rad = math.radians(1.0)  # INIT until the slope sigma is below this

    def __init__(self, cfg: FilterConfig, cal: CalibrationConfig, model: DefaultModel | None = None, *,
                 accel_period_s: float | None = None, speed_period_s: float | None = None) -> None:
        model = DefaultModel() if model is None else model
        self.offset = float(cal.accel_offset_mps2)
        offset_sigma = float(cal.accel_offset_sigma_mps2) / G_MPS2  # as a slope sine
        self.sigma_sys2 = model.sigma_floor_rad**2 + offset_sigma * offset_sigma
        self.accel_sign = float(cal.accel_sign)
        self.speed_scale = float(cal.speed_scale)
        if cfg.pitch_compensation:
            self.pitch = PitchModel(cal.pitch_gain_rad_per_mps2, cal.pitch_freq_hz, cal.pitch_damping)
        else:  # static zero pitch: theta = 0 * a
            self.pitch = PitchModel(0.0, 0.0, 0.0)
        self._pitch_step = self.pitch.step
        self.dropout_handling = bool(cfg.dropout_handling)
        # switches as constants: the hot path below is the same whichever are on
        self.gate_a = model.gate if cfg.bump_rejection else math.inf  # accel gate: inf = never reject
        # -inf: no variance is below it, never standstill
        quiet_var = model.quiet_std_mps2**2 if cfg.standstill_mode else -math.inf
        if not cfg.slope_rate_state:  # the rate state stays at c = 0 with zero variance for ever
            model = dataclasses.replace(model, q_curv=0.0, init_rate_var=0.0)
            self.step_rate_var = 0.0
        self.model = model
        self._fill = model.fill  # bound once: the hot path calls it per sample
        self._gap_s = model.gap_s
        self.vib_on = bool(cfg.vibration_noise)  # off: beta = 0, R stays at the initial value
        self.kf = KalmanFilter(DIM_X, 2)
        self.h_v = model.h_v(float(cfg.speed_delay_s))
        self.h_a = model.h_a(self.pitch.gain)  # the static pitch: a gain on a + g s
        self.noise_a = VibrationNoise(self.r_accel0, 0.0, self.vib_scale, model.r_accel_floor)
        self.speed_res = Resolution()  # the speed signal's, kept through resets (a property of the input)
        threshold = self.cusum_threshold if cfg.grade_change_detector else math.inf  # inf: never trips
        self.cusum = ManeuverDetector(self.cusum_drift, threshold)
        # the expected period (configured or the DBC's) until measured; without one the example vehicle's
        known = accel_period_s is not None and accel_period_s > 0.0
        nominal_s = accel_period_s if accel_period_s is not None and known else NOMINAL_PERIOD_S
        self.accel_in = InputClock(nominal_s, model.gap_s, PERIOD_MEMORY, PERIOD_BLOCK, ACCEL_STALE_S,
                                   ACCEL_STALE_PERIODS)
        self.period = self.accel_in.period  # the accelerometer's measured period
        # the speed's: a property of the input, kept through resets (until measured, the expected one, else
        # the accelerometer's)
        nominal_v = speed_period_s if speed_period_s is not None and speed_period_s > 0.0 else nominal_s
        self.speed_in = InputClock(nominal_v, model.gap_s, PERIOD_MEMORY, SPEED_PERIOD_BLOCK, SPEED_STALE_S,
                                   SPEED_STALE_PERIODS)
        self.speed_period = self.speed_in.period
        self.still = Standstill(model.quiet_window_s, quiet_var, model.standstill_s, nominal_s)
        self.bumps = BumpRinging(self.bump_hold_s, self.ring_tau_s, self.reject_reopen_s,
                                 self.reject_degraded_s, nominal_s)
        self.accel_gain = self.h_a.item(A)  # what the accelerometer reads per m/s^2 of a + g s (1 + g K)
        self.reset()

    def _set_period(self, period_s: float) -> None:
        """Turn the windows in seconds into sample counts for the accelerometer period ``period_s``."""
        self._p_lo = period_s * (1.0 - PERIOD_BAND)
        self._p_hi = period_s * (1.0 + PERIOD_BAND)
        self.still.resize(period_s)
        self.noise_a.beta = 1.0 / samples_in(self.vib_tau_s, period_s) if self.vib_on else 0.0
        self.bumps.resize(period_s)
        self.accel_in.restale(period_s)

    def reset(self) -> None:
        kf = self.kf
        kf.x[:] = 0.0
        kf.P[:] = self.model.p0()
        kf.Q[:] = 0.0
        kf.F[:] = np.eye(DIM_X)
        self.pitch.reset()
        self.pitch_f = 0.0  # the specific force a + g s that drove the pitch model last, m/s^2
        self.noise_a.reset()
        self.still.reset()
        self.bumps.reset()
        self.cusum.reset()
        self.accel_in.frames.reset()
        self._set_period(self.period.period_s)
        self.t = math.nan  # time of the state, s
        self.t_start = math.nan
        self.speed_in.forget()  # the last good and missing samples (the speed's period is kept)
        self.accel_in.forget()
        self.v_in = math.nan
        self.a_in = math.nan
        self.have_speed = False
        self.have_accel = False
        self.s_prev = 0.0
        self.s_rate = 0.0  # recent slope rate of the estimate, 1/s
        self.valid_once = False  # the convergence latch (set by the accelerometer updates)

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
        if dt > self._gap_s:  # a gap: speed, acceleration and the road under the car are unknown again
            self.reset()
            self.t = self.t_start = t
            return True
        self._fill(kf.Fm, kf.Qm, dt, kf.xm[V])  # the model's F and Q for dt at the speed v
        kf.predict()  # x = F x, P = F P F^T + Q
        # the body pitches with the load transfer of the tyres' force a + g s (model.h_a): its static part
        # is in h_a, the mode's dynamic rest (theta - K f: 0 for a static pitch) is taken off z
        f = kf.xm[A] + G_MPS2 * kf.xm[S]
        self.pitch_f = f
        self._pitch_step(dt, f)
        self.t = t
        return True

    # -- inputs -----------------------------------------------------------------------------------------
    def on_missing(self, t_s: float, kind: Kind) -> None:
        if kind is Kind.ACCEL:  # a frame of the accelerometer's stream all the same
            self.accel_in.t_missing = t_s
            if self.accel_in.frames.frame(t_s):
                self._accel_period()
        else:
            self.speed_in.t_missing = t_s
            if self.speed_in.frames.frame(t_s):
                self._speed_period()

    def _accel_period(self) -> None:
        """A block of accelerometer frames measured: re-count the windows if the period moved."""
        p = self.period.period_s
        if not self._p_lo <= p <= self._p_hi:
            self._set_period(p)

    def _speed_period(self) -> None:
        """A block of speed frames measured: the speed is stale after 2.5 of its own periods."""
        self.speed_in.restale(self.speed_period.period_s)

    def on_speed(self, t_s: float, speed_mps: float) -> None:
        if self.speed_in.frames.frame(t_s, speed_mps):
            self._speed_period()
        if not (math.isfinite(speed_mps) and abs(speed_mps) <= SPEED_LIMIT_MPS and math.isfinite(t_s)):
            self.speed_in.t_missing = t_s
            return
        v = speed_mps * self.speed_scale
        self.v_in = speed_mps
        # the speed's noise includes its measured resolution: a 0.5 km/h signal steps by 12 sigma of the
        # fine one, and each step then read as a jump and a grade change (the slope rate wound up)
        r_v = self.model.r_speed + self.speed_res.push(v)
        if not self._advance(t_s):
            return
        self.speed_in.t_good = t_s
        kf = self.kf
        model = self.model
        if v < model.v_zero_mps:  # reads 0: the speed is somewhere in [0, dropout]
            self.still.reads_zero(t_s)
            if self.dropout_handling:
                xv = kf.xm[V]
                dropout = model.dropout_mps
                if not self.have_speed:  # uniform in [0, dropout]: its mean and variance
                    kf.x[V] = 0.5 * dropout
                    kf.P[V, V] = dropout**2 / 12.0
                elif xv > dropout:
                    kf.update_state(V, dropout, model.r_speed)
                elif xv < 0.0:
                    kf.update_state(V, 0.0, model.r_speed)
                self.have_speed = True
                return
            # dropout handling off: the 0 is a speed measurement like any other (below)
        else:
            self.still.moving()
        if not self.have_speed:
            kf.x[V] = v
            kf.P[V, V] = r_v
        elif kf.update_row(self.h_v, v, r_v, Z_V, self.gate_speed):
            fast = v - self.cusum_drift_from_mps
            self.cusum.drift = self.cusum_drift + self.cusum_drift_per_mps * (fast if fast > 0.0 else 0.0)
            if self.cusum.push(kf.ym[Z_V] / math.sqrt(kf.Sm[Z_V])):
                # innovations biased: the grade changed. Let the slope and its rate move, and the speed
                # error that piled up go into the speed (not into an overshoot of the slope)
                kf.P[S, S] += self.step_var
                kf.P[C, C] += self.step_rate_var
                kf.P[V, V] += self.step_speed_gain * kf.ym[Z_V] ** 2
        else:
            kf.P[V, V] += kf.ym[Z_V] ** 2  # a jump the model did not expect: trust the sensor
            kf.update_row(self.h_v, v, r_v, Z_V)
        self.have_speed = True

    def on_accel(self, t_s: float, accel_mps2: float) -> bool:
        accel_in = self.accel_in
        if accel_in.frames.frame(t_s, accel_mps2):  # counted per frame, measured per block
            self._accel_period()
        if not (math.isfinite(accel_mps2) and abs(accel_mps2) <= ACCEL_LIMIT_MPS2 and math.isfinite(t_s)):
            accel_in.t_missing = t_s
            return False
        self.a_in = accel_mps2
        if not self.have_speed or not self._advance(t_s):
            return False
        dt_a = t_s - accel_in.t_good
        accel_in.t_good = t_s
        kf = self.kf
        model = self.model
        x = kf.xm  # the state's numbers (a memoryview: x[S] is x_s)
        s = x[S]
        c2 = 1.0 - s * s  # cos^2(slope); remove offset and the pitch mode's dynamic rest (see _advance)
        g_cos = G_MPS2 * math.sqrt(c2) if c2 > 0.0 else 0.0
        pitch = self.pitch
        z = self.accel_sign * accel_mps2 - self.offset - g_cos * (pitch.theta - pitch.gain * self.pitch_f)
        standing = self.still.push(t_s, z, x[A])  # the speed reads 0: standing or creeping?
        if not self.have_accel:  # first sample: a + g*s = z is known, the split is not
            self._init_accel(z)
            self._latch(t_s)
            return True
        if standing:
            kf.update_state(V, 0.0, model.r_zupt_v)  # standing: v = 0 ...
            kf.update_state(A, 0.0, model.r_zupt_a)  # ... and a = 0 ...
            # ... and the slope rate 0: the road stands still under the car, but c is a rate in time that F
            # (s += c dt) would carry through the stop and ramp the slope with (as the smoother does)
            kf.update_state(C, 0.0, model.r_zupt_c)
        bumps = self.bumps
        hold = bumps.holding(t_s)
        r = self.noise_a.push(z, hold)  # R from the vibration level
        # the body still rings after a bump: its decaying variance on top of R (lean on the speed)
        ring = bumps.ring(t_s) if hold else 0.0
        r_used = r + ring
        accepted = kf.update_row(self.h_a, z, r_used, Z_A, self.gate_a)
        if accepted:
            # judged by the sensor's own noise (S - ring: the innovation variance with the sensor's R), a
            # sample that passed only because the ringing inflated R is still an outlier
            y = kf.ym[Z_A]
            bumps.passed(hold and not y * y <= self.gate_a * (kf.Sm[Z_A] - ring))
            s_new = x[S]
            # an average in time, not per sample: frames stamped in pairs (USB adapters)
            if 0.0 < dt_a < RATE_MAX_DT_S:
                # must not turn filter noise over a tiny dt into a large rate
                w = min(dt_a / self.rate_tau_s, 1.0)
                self.s_rate += w * ((s_new - self.s_prev) / dt_a - self.s_rate)
            self.s_prev = s_new
        else:
            bumps.kicked(t_s, kf.ym[Z_A] ** 2, ring)
        if bumps.reopen():  # not a bump any more: the model is off, re-open the gate
            kf.P[A, A] += kf.ym[Z_A] ** 2
            if not accepted:
                kf.update_row(self.h_a, z, r, Z_A)  # with the sensor's own noise, also within a hold
            elif ring > 0.0:  # used already with the hold's r_used: only the rest of its information, as
                kf.update_row(self.h_a, z, r * r_used / ring, Z_A)  # 1/r = 1/r_used + 1/r_rest
        p_ss = kf.Pm[_PSS]
        if not (abs(x[S]) < LOST_SIN and abs(x[V]) < LOST_SPEED_MPS and 0.0 < p_ss < math.inf):
            # numerically lost: a slope variance that is not positive (rounding in a nearly singular P,
            # e.g. standstill updates right after a reset with one implausible accelerometer sample) would
            # hold INIT "converging" at sigma 1 rad for good; start again instead
            self.reset()
        if not self.valid_once:
            self._latch(t_s)
        return True

    def _latch(self, t_s: float) -> None:
        """The convergence latch, at an accelerometer update (the pipeline publishes after those):
        VALID from now on (until a reset) once :meth:`_converged`, as :meth:`estimate` sees it."""
        if self._converged(self.estimate(t_s).sigma_rad, t_s):
            self.valid_once = True

    def _init_accel(self, z: float) -> None:
        kf = self.kf
        sa2 = self.init_accel_var
        kf.x[A] = 0.0
        kf.x[S] = finite_or(z / self.h_a.item(S), 0.0, INIT_SIN_LIMIT)  # z = (1 + gK) g s
        P = kf.P
        P[V, A] = P[A, V] = P[V, S] = P[S, V] = P[A, C] = P[C, A] = P[S, C] = P[C, S] = 0.0
        kf.x[C] = 0.0
        P[A, A] = sa2
        P[S, S] = sa2 / G_MPS2**2 + INIT_SLOPE_VAR
        P[A, S] = P[S, A] = -sa2 / G_MPS2
        # the pitch mode settled at the force it reads (a + g s = z / (1 + g K)): from 0, its dynamic rest
        # would start at -K f on a slope and decay at the mode's own pace, past the convergence latch
        f = z / self.h_a.item(A)
        self.pitch.reset(f)
        self.pitch_f = f
        self.have_accel = True

    # -- output -----------------------------------------------------------------------------------------
    def _converged(self, sigma: float, t_s: float) -> bool:
        """Data from both inputs, the sigma below ``sigma_valid_rad`` and ``CONVERGE_MIN_S`` since start."""
        return (self.have_speed and self.accel_in.t_good != -math.inf and sigma < self.sigma_valid_rad
                and t_s - self.t_start >= CONVERGE_MIN_S)

    def estimate(self, t_s: float) -> Estimate:
        """The estimate at ``t_s`` (a pure read: the state does not change, however often it is asked)."""
        kf = self.kf
        s = finite_or(kf.xm[S], 0.0, SLOPE_LIMIT_SIN)
        slope = math.asin(s)
        p_ss = kf.Pm[_PSS]
        var = p_ss / (1.0 - s * s) if p_ss == p_ss and p_ss > 0.0 else SIGMA_LIMIT_RAD**2
        lag = self.lag_s * self.s_rate  # while the grade changes the estimate lags: say so
        var += lag * lag
        sigma = min(math.sqrt(var + self.sigma_sys2), SIGMA_LIMIT_RAD)
        status, reason = Status.VALID, ""
        if not self.have_speed or self.accel_in.t_good == -math.inf:
            status, reason = Status.INIT, "no data"
        elif not (self.valid_once or self._converged(sigma, t_s)):
            status, reason = Status.INIT, "converging"
        if status is Status.VALID:
            if self.speed_in.stale(t_s):
                status, reason = Status.DEGRADED, "speed missing"
            elif self.accel_in.stale(t_s):
                status, reason = Status.DEGRADED, "accel missing"
            elif self.bumps.degraded(t_s):
                status, reason = Status.DEGRADED, "accel rejected"
        return Estimate(t_s, slope, sigma, status, self.v_in, self.a_in, reason)
