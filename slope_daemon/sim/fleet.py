"""A randomised fleet: vehicles drawn from wide ranges, so that no one of them is the car we tuned on.

:func:`draw_vehicle` turns ``(fleet seed, index)`` into a :class:`Vehicle`: a :class:`.params.CarParams`,
a :class:`.params.SensorParams` and a :class:`.road.BumpStyle`, each value drawn uniformly (log-uniformly
for the input rates) from the ranges in :data:`RANGES`, which are wider than :func:`.params.draw_car`'s
spread of the standard car:

* the speed signal: delay 0-150 ms, a first-order smoothing of 0-100 ms, its own resolution (up to 0.5 km/h),
  10-100 Hz;
* the accelerometer: 10-100 Hz, its own resolution, vibration of 0.5-2x the standard level with up to half
  of its power slow (coloured: correlated over 50-500 ms, the body's and the road's), mounting tilt +-1 deg
  plus a sensor offset of +-0.05 m/s^2;
* the body: pitch gain 0-0.6 deg per m/s^2, pitch mode 1-2.5 Hz, damping 0.2-0.5, wheelbase 2.4-3.1 m;
* tyre scale +-3 %; bumps: shape (half-sine, speed table, ridge), length 0.5-2x, height 0.7-1.3x, and the
  kick's ring 8-16 Hz over 40-100 ms.

A vehicle is the same in every scenario (calibrate it on ``flat-calibration``, drive it elsewhere); its
drives' noise streams come from the scenario and the vehicle's :attr:`Vehicle.sim_seed`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slope_daemon.sim.params import CarParams, SensorParams
from slope_daemon.sim.road import BUMP_SHAPES, BumpStyle

# (low, high) of each drawn quantity, in the unit its name says
RANGES: dict[str, tuple[float, float]] = {
    "speed_delay_s": (0.0, 0.15),
    "speed_smoothing_s": (0.0, 0.1),
    "accel_rate_hz": (10.0, 100.0),
    "speed_rate_hz": (10.0, 100.0),
    "vib_scale": (0.5, 2.0),
    "vib_low_share": (0.0, 0.5),
    "vib_low_corr_s": (0.05, 0.5),
    "pitch_gain_deg_per_mps2": (0.0, 0.6),
    "pitch_freq_hz": (1.0, 2.5),
    "pitch_damping": (0.2, 0.5),
    "wheelbase_m": (2.4, 3.1),
    "tyre_scale": (0.97, 1.03),
    "mount_deg": (-1.0, 1.0),
    "sensor_offset_mps2": (-0.05, 0.05),
    "bump_length_scale": (0.5, 2.0),
    "bump_height_scale": (0.7, 1.3),
    "bump_kick_freq_hz": (8.0, 16.0),
    "bump_kick_tau_s": (0.04, 0.1),
}
ACCEL_QUANTA_MPS2 = (0.0, 0.02, 0.05)  # the sensor's own resolution (0: only the DBC's 0.01 m/s^2)
# ... the speed's (0: only the DBC's 0.01 km/h; 1/32 km/h as Hyundai's wheel speeds, 0.5 km/h as a cluster's
# display speed, the signal a user may pick when the wheel speeds are not on the bus)
SPEED_QUANTA_MPS = (0.0, 1.0 / 32.0 / 3.6, 0.1 / 3.6, 0.5 / 3.6)
SIM_SEED_BASE = 100_000  # a fleet vehicle's drives use simulator seeds from here (apart from the suite's)


@dataclass(frozen=True)
class Vehicle:
    """One fleet vehicle: what :func:`.core.simulate` takes for it."""

    fleet_seed: int
    index: int  # 1..N within the fleet
    car: CarParams
    sensors: SensorParams
    bump_style: BumpStyle

    @property
    def sim_seed(self) -> int:
        """The simulator seed of this vehicle's drives (noise streams and scenario randomness)."""
        return SIM_SEED_BASE + 1000 * self.fleet_seed + self.index

    def describe(self) -> str:
        """One line with the values that matter most."""
        c, s, b = self.car, self.sensors, self.bump_style
        return (f"#{self.index}: speed {1 / s.speed_period_s:.0f} Hz delay {1000 * s.speed_delay_s:.0f} ms "
                f"smooth {1000 * s.speed_smoothing_s:.0f} ms q {3.6 * s.speed_quantum_mps:.3f} km/h, "
                f"accel {1 / s.accel_period_s:.0f} Hz q {s.accel_quantum_mps2:.2f}, "
                f"vib x{s.vib_idle_mps2 / SensorParams().vib_idle_mps2:.2f} "
                f"slow {100 * s.vib_low_share:.0f} % {s.vib_low_corr_s:.2f} s, "
                f"pitch {math.degrees(c.pitch_gain_rad_per_mps2):.2f} deg/(m/s^2) "
                f"{c.pitch_freq_hz:.2f} Hz z {c.pitch_damping:.2f}, tyre {c.tyre_scale:.4f}, "
                f"mount {math.degrees(c.mount_pitch_rad):+.2f} deg offset {c.accel_offset_mps2:+.3f}, "
                f"bumps {b.shape} x{b.length_scale:.2f}")


def draw_vehicle(fleet_seed: int, index: int) -> Vehicle:
    """Vehicle ``index`` of fleet ``fleet_seed`` (deterministic; independent of the other vehicles)."""
    rng = np.random.default_rng([fleet_seed, index, 0xF1EE7])

    def u(name: str) -> float:
        lo, hi = RANGES[name]
        return float(rng.uniform(lo, hi))

    def log_u(name: str) -> float:
        lo, hi = RANGES[name]
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    car = CarParams(
        accel_offset_mps2=u("sensor_offset_mps2"),
        pitch_gain_rad_per_mps2=math.radians(u("pitch_gain_deg_per_mps2")),
        pitch_freq_hz=u("pitch_freq_hz"),
        pitch_damping=u("pitch_damping"),
        tyre_scale=u("tyre_scale"),
        wheel_scatter=tuple(float(x) for x in rng.normal(0.0, 0.002, 4)),  # type: ignore[arg-type]
        wheelbase_m=u("wheelbase_m"),
        mount_pitch_rad=math.radians(u("mount_deg")),
    )
    base = SensorParams()
    vib = u("vib_scale")
    sensors = SensorParams(
        vib_idle_mps2=base.vib_idle_mps2 * vib,
        vib_per_mps=base.vib_per_mps * vib,
        speed_delay_s=u("speed_delay_s"),
        speed_smoothing_s=u("speed_smoothing_s"),
        accel_period_s=1.0 / log_u("accel_rate_hz"),
        speed_period_s=1.0 / log_u("speed_rate_hz"),
        accel_quantum_mps2=float(rng.choice(ACCEL_QUANTA_MPS2)),
        speed_quantum_mps=float(rng.choice(SPEED_QUANTA_MPS)),
        vib_low_share=u("vib_low_share"),
        vib_low_corr_s=u("vib_low_corr_s"),
        bump_kick_freq_hz=u("bump_kick_freq_hz"),
        bump_kick_tau_s=u("bump_kick_tau_s"),
    )
    style = BumpStyle(shape=str(rng.choice(BUMP_SHAPES)), length_scale=u("bump_length_scale"),
                      height_scale=u("bump_height_scale"))
    return Vehicle(fleet_seed, index, car, sensors, style)
