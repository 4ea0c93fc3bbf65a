"""What every estimator profile shares: the :class:`Estimator` base class (the API the pipeline uses),
the inputs' plausibility limits, the output clamps and :func:`finite_or`. Pure: no I/O, no clock, no logging.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .records import Estimate, Kind

SPEED_LIMIT_MPS = 150.0  # inputs beyond these are impossible: treated as missing samples
ACCEL_LIMIT_MPS2 = 60.0
SLOPE_LIMIT_RAD = 0.8  # the output is clamped to +-46 deg (the model is meaningless beyond)
SIGMA_LIMIT_RAD = 1.0


class Estimator:
    """Base class: the API the pipeline uses. Subclasses implement the profiles."""

    profile: str = ""

    def on_speed(self, t_s: float, speed_mps: float) -> None:
        """A vehicle-speed sample (m/s) taken at ``t_s``."""
        raise NotImplementedError

    def on_accel(self, t_s: float, accel_mps2: float) -> bool:
        """A longitudinal accelerometer sample (m/s^2, gravity included). True when the state advanced."""
        raise NotImplementedError

    def on_missing(self, t_s: float, kind: Kind) -> None:
        """A frame of ``kind`` arrived at ``t_s`` but its sample was invalid/flagged/not available."""
        raise NotImplementedError

    def estimate(self, t_s: float) -> Estimate:
        """The current estimate. Slope and sigma are always finite."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget everything learnt (configuration and calibration stay)."""
        raise NotImplementedError


def finite_or(value: float, fallback: float, limit: float) -> float:
    """``value`` clamped to ``[-limit, limit]``; ``fallback`` when it is NaN."""
    if value != value:
        return fallback
    return -limit if value < -limit else (limit if value > limit else value)
