"""Standstill: a speed that reads 0 and a quiet accelerometer (:class:`Standstill`).

A wheel-speed reading of 0 is "below the sensors' threshold" (about 2 km/h), not a measurement of 0: the car
may be creeping. It stands still when the speed has read 0 for at least ``min_s`` and the accelerometer's
variance over the last ``window_s`` is below ``quiet_var`` while the estimated acceleration is small (a car
pulling away is not standing). The caller then applies zero speed, acceleration and slope rate as
pseudo-measurements, and the slope becomes the averaged gravity component.
"""

from __future__ import annotations

import math

from slope_daemon.estimation.prefilter import RollingVariance, samples_in

A_STILL_MPS2 = 0.05  # standstill needs the estimated acceleration below this (a car pulling away: not)


class Standstill:
    """Whether the car stands still; see the module docstring. ``quiet_var = -inf`` switches it off."""

    __slots__ = ("min_s", "quiet", "quiet_var", "standing", "t_zero", "window_s")

    def __init__(self, window_s: float, quiet_var: float, min_s: float, period_s: float) -> None:
        self.window_s = window_s  # the accelerometer's quiet window, s
        self.quiet_var = quiet_var  # its variance must be below this, m^2/s^4 (-inf: never standstill)
        self.min_s = min_s  # the speed reads 0 for at least this long, s
        self.quiet = RollingVariance(samples_in(window_s, period_s))
        self.reset()

    def resize(self, period_s: float) -> None:
        """Count the quiet window in samples of the accelerometer period ``period_s``."""
        self.quiet.resize(samples_in(self.window_s, period_s))

    def reset(self) -> None:
        self.quiet.reset()
        self.t_zero = math.nan  # since when the speed reads 0 (NaN: it does not)
        self.standing = False

    def reads_zero(self, t_s: float) -> None:
        """The speed reads 0 at ``t_s``."""
        if self.t_zero != self.t_zero:
            self.t_zero = t_s

    def moving(self) -> None:
        """The speed reads more than 0: the next stop starts a new quiet window."""
        if self.t_zero == self.t_zero:
            self.quiet.reset()
            self.t_zero = math.nan

    def push(self, t_s: float, z_mps2: float, accel_mps2: float) -> bool:
        """An accelerometer sample ``z_mps2`` at ``t_s`` with the estimated acceleration ``accel_mps2``:
        whether the car stands still (the quiet window runs only while the speed reads 0)."""
        zero = self.t_zero
        if zero == zero:
            var = self.quiet.push(z_mps2)
            self.standing = (t_s - zero >= self.min_s and var < self.quiet_var
                             and abs(accel_mps2) < A_STILL_MPS2)
        else:
            self.standing = False
        return self.standing
