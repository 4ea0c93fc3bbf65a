"""The values that flow through the pipeline: input kinds, estimate status and the estimate itself, what
the bus says about itself (:class:`BusEvent`), the faults it causes (:class:`Fault`) and what one pipeline
call did (:class:`Step`).

SI units inside: seconds, m/s, m/s^2, radians. Degrees and percent appear only at the edges
(:attr:`Estimate.slope_deg`, :attr:`Estimate.grade_pct`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple


class Kind(enum.IntEnum):
    """Which physical input a decoded sample is."""

    SPEED = 0  # vehicle speed over ground, m/s
    ACCEL = 1  # longitudinal specific force (gravity included), m/s^2


class Status(enum.IntEnum):
    """Trust level of an estimate. The integer is the wire value of ROAD_SLOPE.SlopeStatus."""

    INIT = 0  # not converged yet (start-up, after a reset): do not use
    VALID = 1  # converged, inputs fresh and plausible
    DEGRADED = 2  # usable with care: an input is missing/stuck/rejected, sigma is inflated
    INPUT_TIMEOUT = 3  # an input stopped arriving: estimate is held, do not use
    FAULT = 4  # bus-off, controller restart or internal fault: do not use

    @property
    def word(self) -> str:
        """The lowercase word used in CSV and logs (``init``, ``valid``, ``input_timeout``, ...)."""
        return _WORDS[self]


_WORDS = {s: s.name.lower() for s in Status}  # Status.word, made once (per row in a CSV)


class Estimate(NamedTuple):
    """One published estimate.

    ``t`` is in the time base of the input frames (kernel timestamps live, the log's own timestamps in
    replay), seconds. ``speed_mps`` and ``accel_mps2`` are the latest decoded inputs (NaN when none yet).
    A named tuple, not a frozen dataclass: one or two are made per publish, and a frozen dataclass's
    ``__init__`` (an ``object.__setattr__`` per field) cost three times as much (3.7 against 1.1 us here).
    """

    t: float
    slope_rad: float
    sigma_rad: float
    status: Status
    speed_mps: float
    accel_mps2: float
    reason: str = ""  # why not VALID, one short lowercase phrase ("" when VALID)

    @property
    def slope_deg(self) -> float:
        return math.degrees(self.slope_rad)

    @property
    def sigma_deg(self) -> float:
        return math.degrees(self.sigma_rad)

    @property
    def grade_pct(self) -> float:
        """Grade in percent, ``100 * tan(slope)``."""
        return 100.0 * math.tan(self.slope_rad)


class Fault(enum.Enum):
    """Why the pipeline says FAULT whatever the estimator says. The value is the published reason."""

    BUS_OFF = "bus off"  # the controller is off the bus until it restarts (or the bus is reopened)


@dataclass(frozen=True, slots=True)
class BusEvent:
    """What the bus said about itself, decoded by the bus adapter (:func:`slope_daemon.canio.bus.bus_event`
    from an error frame, :class:`slope_daemon.canio.bus.StateWatch` from the controller's state) into what
    the pipeline needs; no interface's encoding."""

    bus_off: bool = False  # the controller went bus-off
    restarted: bool = False  # the controller restarted (ends a bus-off)
    error_frame: bool = True  # False: read from the controller's state, not from an error frame


class Step(NamedTuple):
    """What one :class:`~slope_daemon.pipeline.core.Pipeline` call did: the estimate due for publishing (None:
    nothing due) and whether the frame's time stepped back (a clock step the caller's clock must follow).
    A named tuple, not a frozen dataclass: one is made per publish, and this costs a quarter less."""

    estimate: Estimate | None = None
    clock_step: bool = False


CSV_COLUMNS = ("t", "slope_deg", "grade_pct", "sigma_deg", "status", "speed_mps", "accel_mps2")


_CSV_ROW = "%.6f,%.4f,%.4f,%.4f,%s,%.4f,%.4f"  # one format for the whole row: 0.6x an f-string's cost


def csv_row(e: Estimate) -> str:
    """One CSV line (no newline) with :data:`CSV_COLUMNS`, as replay and ``--listen-only`` write it: the
    slope and sigma in degrees and the grade in percent (as :attr:`Estimate.slope_deg`, ``sigma_deg``,
    ``grade_pct`` compute them), the status word."""
    slope = e.slope_rad
    return _CSV_ROW % (e.t, math.degrees(slope), 100.0 * math.tan(slope), math.degrees(e.sigma_rad),
                       _WORDS[e.status], e.speed_mps, e.accel_mps2)
