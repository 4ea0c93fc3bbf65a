"""What the ECUs put on the bus: sampled, noisy, late, sometimes lost or not available.

Accelerometer (airbag unit, 10 ms by default: ``SensorParams.accel_period_s``) at each of its sample
times t::

    f_x = sign * (a cos(phi + m) + g sin(theta + phi + m) + offset + noise + vibration(v) + bump kicks)

with ``a`` the true dv/dt, ``theta`` the chassis slope and ``phi`` the suspension pitch (all interpolated
from the 100 Hz truth grid), ``m`` the sensor's mounting tilt (``CarParams.mount_pitch_rad``) and ``sign``
-1 only for a sensor mounted backwards (``CarParams.accel_sign``). Vibration is band-limited noise whose
sigma grows linearly with speed; ``SensorParams.vib_low_share`` of its power can be slow instead
(first-order noise of ``vib_low_corr_s``: body and road roughness, what a real car's vibration has and a
sample-to-sample difference does not see); a bump kick is a decaying 12 Hz ring each time an axle hits a
bump (or a pothole), its size proportional to speed and bump height. The value is rounded to the sensor's
own resolution (``accel_quantum_mps2``) if one is set.

Wheel speeds (brake controller, 20 ms by default: ``speed_period_s``): each wheel reads
``v_f(t - delay) * tyre_scale * (1 + scatter_i)`` plus noise (``v_f``: the true speed through the ESC's
first-order low-pass ``speed_smoothing_s``, none by default), rounded to ``speed_quantum_mps`` if set, and
0 below the dropout speed (passive wheel-speed sensors see no pulses there); VehicleSpeed is their mean,
0 as soon as the car is below the dropout speed.

Each ECU has its own clock (drift in ppm) and phase; every frame has scheduling jitter and bus latency, may
be lost, and may carry the signal-not-available value. Values here are physical; the DBC's resolution is
applied when the frames are encoded (``writer``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slope_daemon.sim.params import G_MPS2, CarParams, SensorParams
from slope_daemon.sim.road import Bump
from slope_daemon.sim.vehicle import Drive

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Frames:
    """One message's frames as sent (lost ones already removed): log times and physical signal values."""

    message: str
    t_s: FloatArray  # receive timestamps, s from the start of the drive
    values: dict[str, FloatArray]
    sna: dict[str, BoolArray]  # signals sent as signal-not-available


def sample_times(duration_s: float, period_s: float, sensors: SensorParams, rng: np.random.Generator
                 ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """(sample times, receive times, lost mask) of one cyclic message over ``[0, duration_s)``."""
    drift = 1.0 + sensors.clock_drift_ppm * 1e-6 * float(rng.uniform(-1.0, 1.0))
    phase = float(rng.uniform(0.0, period_s))
    n = max(0, math.ceil((duration_s - phase) / (period_s * drift)))
    jitter = np.clip(rng.standard_normal(n), -3.0, 3.0) * sensors.jitter_s
    t = phase + np.arange(n) * period_s * drift + jitter
    t = np.clip(t, 0.0, None)
    lo, hi = sensors.latency_s
    t_rx = t + rng.uniform(lo, hi, n)
    lost = rng.random(n) < sensors.loss_prob
    keep = t_rx < duration_s
    return t[keep], t_rx[keep], lost[keep]


def _band_noise(rng: np.random.Generator, n: int) -> FloatArray:
    """Unit-variance noise with a [1 2 1] low-pass (vibration is not white at 100 Hz)."""
    w = rng.standard_normal(n + 2)
    return np.asarray((w[:-2] + 2.0 * w[1:-1] + w[2:]) / math.sqrt(6.0), dtype=np.float64)


def _slow_noise(rng: np.random.Generator, t_s: FloatArray, corr_s: float) -> FloatArray:
    """Unit-variance first-order (Ornstein-Uhlenbeck) noise of correlation time ``corr_s`` at the times
    ``t_s``, exact for any spacing."""
    out = np.empty(len(t_s))
    w = rng.standard_normal(len(t_s))
    rho = np.exp(-np.diff(t_s, prepend=t_s[:1]) / max(corr_s, 1e-9)).tolist()
    x = 0.0
    for k, (r, e) in enumerate(zip(rho, w.tolist(), strict=True)):
        x = e if k == 0 else r * x + math.sqrt(max(1.0 - r * r, 0.0)) * e
        out[k] = x
    return out


def _quantise(x: FloatArray, quantum: float) -> FloatArray:
    """``x`` rounded to multiples of ``quantum`` (0: unchanged; the DBC's own resolution comes later)."""
    return x if quantum <= 0.0 else np.asarray(np.rint(x / quantum) * quantum, dtype=np.float64)


def bump_kicks(t_s: FloatArray, hits: list[tuple[float, float]], sensors: SensorParams) -> FloatArray:
    """Sum of the decaying rings started at each ``(t_hit_s, peak_mps2)``."""
    out = np.zeros_like(t_s)
    w = 2.0 * math.pi * sensors.bump_kick_freq_hz
    for t_hit, peak in hits:
        dt = t_s - t_hit
        on = (dt >= 0.0) & (dt < 8.0 * sensors.bump_kick_tau_s)
        out[on] -= peak * np.exp(-dt[on] / sensors.bump_kick_tau_s) * np.sin(w * dt[on])
    return out


def axle_hits(drive: Drive, bumps: tuple[Bump, ...], car: CarParams, sensors: SensorParams
              ) -> list[tuple[float, float]]:
    """(time, kick peak) for the front and the rear axle crossing each bump."""
    hits = []
    for b in bumps:
        for axle_s, share in ((b.s_m - 0.5 * car.wheelbase_m, 1.0), (b.s_m + 0.5 * car.wheelbase_m, 0.8)):
            t_hit = drive.time_at_distance(axle_s)
            v = float(np.interp(t_hit, drive.t_s, drive.speed_mps))
            hits.append((t_hit, share * sensors.bump_kick_per_mps_m * v * b.height_m))
    return hits


def accelerometer(drive: Drive, slope_rad: FloatArray, pitch_rad: FloatArray, hits: list[tuple[float, float]],
                  car: CarParams, sensors: SensorParams, rng: np.random.Generator) -> Frames:
    """The ``Accelerometer`` frames (every ``sensors.accel_period_s``)."""
    duration = float(drive.t_s[-1]) + 0.01
    t, t_rx, lost = sample_times(duration, sensors.accel_period_s, sensors, rng)
    n = len(t)
    a = np.interp(t, drive.t_s, drive.accel_mps2)
    v = np.interp(t, drive.t_s, drive.speed_mps)
    theta = np.interp(t, drive.t_s, slope_rad)
    phi = np.interp(t, drive.t_s, pitch_rad) + car.mount_pitch_rad  # the sensor's axis against the level
    band = _band_noise(rng, n)
    white = rng.standard_normal(n)
    share = sensors.vib_low_share  # coloured: this share of the vibration's power is slow
    slow = _slow_noise(rng, t, sensors.vib_low_corr_s) if share > 0.0 else 0.0
    vib = (sensors.vib_idle_mps2 + sensors.vib_per_mps * v) * (math.sqrt(1.0 - share) * band
                                                                + math.sqrt(share) * slow)
    f_x = car.accel_sign * (a * np.cos(phi) + G_MPS2 * np.sin(theta + phi) + car.accel_offset_mps2
                            + sensors.accel_noise_mps2 * white + vib + bump_kicks(t, hits, sensors))
    f_x = _quantise(f_x, sensors.accel_quantum_mps2)
    lat = _lateral(drive, t, rng)
    yaw = np.degrees(lat / np.maximum(v, 1.0))
    startup = t < sensors.startup_invalid_s
    invalid = (rng.random(n) < sensors.invalid_prob) | startup
    f_x = np.where(invalid, f_x + rng.uniform(-3.0, 3.0, n), f_x)  # junk behind a cleared valid bit
    sna = (rng.random(n) < sensors.sna_prob) | startup
    valid = (~invalid).astype(np.float64)
    counter = (np.arange(n) % 16).astype(np.float64)
    keep = ~lost
    values = {"LongAccel": f_x, "LatAccel": lat, "YawRate": yaw, "LongAccelValid": valid,
              "LatAccelValid": np.where(startup, 0.0, 1.0), "YawRateValid": np.where(startup, 0.0, 1.0),
              "AccelCounter": counter}
    masks = {"LongAccel": sna, "LatAccel": startup, "YawRate": startup}
    return Frames("Accelerometer", t_rx[keep], {k: x[keep] for k, x in values.items()},
                  {k: m[keep] for k, m in masks.items()})


def _lateral(drive: Drive, t_s: FloatArray, rng: np.random.Generator) -> FloatArray:
    """A plausible lateral acceleration: random gentle curves, v^2 times a smooth curvature (1/m)."""
    k = np.cumsum(rng.standard_normal(len(drive.t_s))) * 1e-4
    k = (k - np.linspace(k[0], k[-1], len(k))) * 0.05
    lat = np.clip(drive.speed_mps**2 * np.clip(k, -0.02, 0.02), -4.0, 4.0)
    return np.asarray(np.interp(t_s, drive.t_s, lat), dtype=np.float64)


def low_pass(t_s: FloatArray, x: FloatArray, tau_s: float) -> FloatArray:
    """``x`` on the grid ``t_s`` through a first-order low-pass of time constant ``tau_s`` (exact for a
    signal linear between the grid points; 0: ``x`` unchanged), starting settled at ``x[0]``."""
    if tau_s <= 0.0 or len(x) == 0:
        return x
    out = np.empty(len(x))
    xs = x.tolist()
    y = xs[0]
    dt = np.diff(t_s, prepend=t_s[:1]).tolist()
    for k, (d, xk) in enumerate(zip(dt, xs, strict=True)):
        if k:
            e = math.exp(-d / tau_s)
            slope = (xk - xs[k - 1]) / d if d > 0.0 else 0.0  # ramp-invariant (first-order hold) step
            y = xk - tau_s * slope + e * (y - xs[k - 1] + tau_s * slope)
        out[k] = y
    return out


def wheel_speeds(drive: Drive, car: CarParams, sensors: SensorParams, rng: np.random.Generator) -> Frames:
    """The ``WheelSpeeds`` frames (every ``sensors.speed_period_s``); speeds in km/h as the DBC has them."""
    duration = float(drive.t_s[-1]) + 0.01
    t, t_rx, lost = sample_times(duration, sensors.speed_period_s, sensors, rng)
    n = len(t)
    speed = low_pass(drive.t_s, drive.speed_mps, sensors.speed_smoothing_s)
    v_true = np.interp(t - sensors.speed_delay_s, drive.t_s, speed)
    below = v_true < sensors.dropout_mps
    q = sensors.speed_quantum_mps
    values: dict[str, FloatArray] = {}
    for name, scatter in zip(("FL", "FR", "RL", "RR"), car.wheel_scatter, strict=True):
        w = v_true * car.tyre_scale * (1.0 + scatter) + sensors.wheel_noise_mps * rng.standard_normal(n)
        values["WheelSpeed" + name] = np.where(below, 0.0, np.maximum(_quantise(w, q), 0.0)) * 3.6
    ref = v_true * car.tyre_scale * (1.0 + float(np.mean(car.wheel_scatter)))
    ref = ref + sensors.speed_noise_mps * rng.standard_normal(n)
    values["VehicleSpeed"] = np.where(below, 0.0, np.maximum(_quantise(ref, q), 0.0)) * 3.6
    values["WheelSpeedCounter"] = (np.arange(n) % 16).astype(np.float64)
    startup = t < sensors.startup_invalid_s
    sna = (rng.random(n) < sensors.sna_prob) | startup
    keep = ~lost
    masks = {k: sna[keep] for k in values if k != "WheelSpeedCounter"}
    return Frames("WheelSpeeds", t_rx[keep], {k: x[keep] for k, x in values.items()}, masks)
