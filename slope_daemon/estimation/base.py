"""What every estimator profile shares: the :class:`Estimator` interface (the one API the pipeline and the
service use), the inputs' plausibility limits, the output clamps and :func:`finite_or`. Pure: no I/O, no
clock, no logging.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from slope_daemon.records import Estimate, Kind

SPEED_LIMIT_MPS = 150.0  # inputs beyond these are impossible: treated as missing samples
ACCEL_LIMIT_MPS2 = 60.0
SLOPE_LIMIT_SIN = 0.7  # the output slope is clamped to |sin(slope)| <= this: +-44.4 deg (meaningless beyond)
SLOPE_LIMIT_RAD = math.asin(SLOPE_LIMIT_SIN)  # the same clamp in radians (0.775 rad = 44.4 deg)
SIGMA_LIMIT_RAD = 1.0  # the output sigma is clamped to this (57.3 deg: "unknown")


class Estimator(Protocol):
    """The estimator API the pipeline uses; the profiles ``paper``, ``paper-fixed``, ``default`` implement it.

    A :class:`typing.Protocol`, not an ABC: the pipeline and the service need only these methods, so test
    doubles and wrappers conform structurally without inheriting, while our profiles subclass it
    explicitly so that mypy checks each of them against it. ``estimate`` is a pure read: asking it
    (however often) changes no state; everything the estimate depends on is set by the sample methods.
    """

    profile: str
    # what the (calibrated) accelerometer reads per m/s^2 of specific force a + g sin(slope) in this
    # estimator's model: 1, or default's 1 + g K (the body's pitch under the load transfer)
    accel_gain: float

    def on_speed(self, t_s: float, speed_mps: float) -> None:
        """A vehicle-speed sample (m/s) taken at ``t_s``."""
        ...

    def on_accel(self, t_s: float, accel_mps2: float) -> bool:
        """A longitudinal accelerometer sample (m/s^2, gravity included). True when the state advanced."""
        ...

    def on_missing(self, t_s: float, kind: Kind) -> None:
        """A frame of ``kind`` arrived at ``t_s`` but its sample was invalid/flagged/not available."""
        ...

    def estimate(self, t_s: float) -> Estimate:
        """The current estimate (side-effect free). Slope and sigma are always finite."""
        ...

    def reset(self) -> None:
        """Forget everything learnt (configuration and calibration stay)."""
        ...


def finite_or(value: float, fallback: float, limit: float) -> float:
    """``value`` clamped to ``[-limit, limit]``; ``fallback`` when it is NaN."""
    if value != value:
        return fallback
    return -limit if value < -limit else (limit if value > limit else value)
