"""The simulated car and its sensors: every imperfection is a field here, in SI units.

:class:`CarParams` is the vehicle (suspension, accelerometer mounting, tyres). It is drawn from the seed
alone, so one seed is one car in every scenario: a calibration fitted on ``flat-calibration`` with seed N
applies to every other scenario with seed N. :class:`SensorParams` is how the ECUs sample and send
(noise, jitter, lost frames, SNA values); it is the same for every seed. ``clean`` versions switch every
imperfection off except the DBC's quantisation, which no CAN signal escapes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

G_MPS2 = 9.80665  # standard gravity, m/s^2: the simulator keeps its own constants (independent of our code)


@dataclass(frozen=True)
class CarParams:
    """One vehicle. Pitch is positive nose-up; it settles at ``pitch_gain_rad_per_mps2 * accel``."""

    accel_offset_mps2: float = 0.1  # accelerometer bias (mounting tilt + sensor offset), m/s^2
    pitch_gain_rad_per_mps2: float = math.radians(0.3)  # steady-state body pitch per m/s^2 of accel
    pitch_freq_hz: float = 1.5  # undamped natural frequency of the body pitch mode, Hz
    pitch_damping: float = 0.35  # damping ratio of the pitch mode, dimensionless
    tyre_scale: float = 1.015  # reported speed / true speed (tyre radius error), dimensionless
    wheel_scatter: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # FL FR RL RR relative radius
    wheelbase_m: float = 2.7  # axle distance: the body rests on both axles, m
    accel_sign: float = 1.0  # -1: the sensor is mounted backwards and reports -(f_x + offset)
    # the body pitches with the load transfer of the tyres' total force, u = K (a + g sin slope): standing or
    # driving steadily on a slope transfers load like accelerating does (both forces act at the centre of
    # mass); 0: the pitch follows dv/dt alone (the simulator before 2026-12-22, physically wrong)
    grade_load_factor: float = 1.0
    mount_pitch_rad: float = 0.0  # the sensor's x axis tilted nose-up by this against the body, rad

    def calibration(self) -> dict[str, float]:
        """The values a perfect calibration would find, keyed like ``config.CalibrationConfig`` (a tilted
        mounting reads like an offset of ``g sin(tilt)`` on a flat road)."""
        return {
            "accel_offset_mps2": self.accel_offset_mps2 + G_MPS2 * math.sin(self.mount_pitch_rad),
            "pitch_gain_rad_per_mps2": self.pitch_gain_rad_per_mps2,
            "pitch_freq_hz": self.pitch_freq_hz,
            "pitch_damping": self.pitch_damping,
            "accel_sign": self.accel_sign,
            "speed_scale": 1.0 / self.tyre_scale,
        }


@dataclass(frozen=True)
class SensorParams:
    """How the ECUs measure and send. Probabilities are per frame."""

    accel_noise_mps2: float = 0.02  # white sensor noise, 1 sigma, m/s^2
    vib_idle_mps2: float = 0.015  # engine vibration at standstill, 1 sigma, m/s^2
    vib_per_mps: float = 0.004  # road/drivetrain vibration growth, (m/s^2) per (m/s) of speed
    speed_noise_mps: float = 0.01  # vehicle-speed noise, 1 sigma, m/s
    wheel_noise_mps: float = 0.03  # single wheel-speed noise, 1 sigma, m/s
    speed_delay_s: float = 0.02  # the ESC's speed filtering delay, s
    dropout_mps: float = 2.0 / 3.6  # wheel-speed sensors read 0 below this speed, m/s
    jitter_s: float = 0.0003  # sender scheduling jitter, 1 sigma (clipped at 3 sigma), s
    latency_s: tuple[float, float] = (0.0001, 0.0006)  # bus + receive latency, uniform range, s
    clock_drift_ppm: float = 40.0  # sender oscillator error, |max|, ppm (drawn per ECU)
    loss_prob: float = 0.002  # a frame is lost
    sna_prob: float = 0.001  # a frame carries the signal-not-available raw value
    invalid_prob: float = 0.0005  # an accelerometer frame has LongAccelValid = 0 (and a junk value)
    startup_invalid_s: float = 0.3  # the accelerometer reports invalid/SNA for this long at start, s
    bump_kick_per_mps_m: float = 10.0  # bump kick peak, (m/s^2) per (m/s speed * m bump height)
    bump_kick_freq_hz: float = 12.0  # ringing frequency of the bump kick, Hz
    bump_kick_tau_s: float = 0.06  # decay time constant of the bump kick, s
    accel_period_s: float = 0.01  # the accelerometer message's cycle time, s
    speed_period_s: float = 0.02  # the wheel-speed message's cycle time, s
    speed_smoothing_s: float = 0.0  # the ESC's first-order speed low-pass, time constant (0: none), s
    accel_quantum_mps2: float = 0.0  # the sensor's own resolution before the DBC's (0: the DBC's only)
    speed_quantum_mps: float = 0.0  # the ESC's own speed resolution before the DBC's (0: the DBC's only)
    vib_low_share: float = 0.0  # share of the vibration's variance in a slow (body/road) component, 0..1
    vib_low_corr_s: float = 0.3  # ... its correlation time (first-order, in time), s


CLEAN_SENSORS = SensorParams(
    accel_noise_mps2=0.0, vib_idle_mps2=0.0, vib_per_mps=0.0, speed_noise_mps=0.0, wheel_noise_mps=0.0,
    speed_delay_s=0.0, dropout_mps=0.0, jitter_s=0.0, latency_s=(0.0, 0.0), clock_drift_ppm=0.0,
    loss_prob=0.0, sna_prob=0.0, invalid_prob=0.0, startup_invalid_s=0.0, bump_kick_per_mps_m=0.0,
)


def draw_car(seed: int) -> CarParams:
    """The car of ``seed``: a realistic spread of offsets, pitch gains, suspensions and tyres."""
    rng = np.random.default_rng([seed, 0xCA2])
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return CarParams(
        accel_offset_mps2=sign * float(rng.uniform(0.05, 0.15)),
        pitch_gain_rad_per_mps2=math.radians(float(rng.uniform(0.2, 0.4))),
        pitch_freq_hz=float(rng.uniform(1.2, 1.8)),
        pitch_damping=float(rng.uniform(0.25, 0.45)),
        tyre_scale=1.0 + float(rng.uniform(-0.02, 0.02)),
        wheel_scatter=tuple(float(x) for x in rng.normal(0.0, 0.002, 4)),  # type: ignore[arg-type]
        wheelbase_m=float(rng.uniform(2.55, 2.9)),
    )


def clean_car(car: CarParams) -> CarParams:
    """The same car without pitch, offset or tyre error (wheelbase and suspension kept)."""
    return replace(car, accel_offset_mps2=0.0, pitch_gain_rad_per_mps2=0.0, tyre_scale=1.0,
                   wheel_scatter=(0.0, 0.0, 0.0, 0.0))
