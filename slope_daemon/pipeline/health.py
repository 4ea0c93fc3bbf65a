"""Input health: expected periods, timeouts and stuck signals. Pure: time comes in as arguments.

A period is taken from the config or the DBC cycle time, else learned from the traffic. An input is
*timed out* when the frame that reports it can leave at most ``timeout_periods`` periods after the last
good sample: ``age + min(output_period, period) > timeout_periods * period`` (so at 10 ms and 10 periods
the ``input_timeout`` status is on the bus within 100 ms of the inputs stopping).
"""

from __future__ import annotations

import math

from slope_daemon.records import Kind

INITIAL_PERIOD_S = 0.1  # assumed period of an input without a configured one, until learned from traffic
GAP_PERIODS = 3.0  # an interval longer than this many periods is a gap (lost frames): not a period sample
FAST_LEARN_SAMPLES = 8  # the first samples learn the period quickly (gain 0.5), then slowly (0.02)
MAX_PERIOD_S = 1.0  # one interval counts at most this much when learning a period

# A value that repeats exactly for this long while the other input says the car's speed changes is stuck.
# They are durations (50 accelerometer samples at 100 Hz, 10 speed samples at 50 Hz, as tuned) and are
# converted to a count of repeats with the input's period, so an input at another rate is judged over the
# same time.
ACCEL_STUCK_S = 0.5
SPEED_STUCK_S = 0.2
NOMINAL_SPEED_PERIOD_S = 0.02  # the speed's period until the first speed sample says (50 Hz)
MAX_INTEGRATION_GAP_S = 0.5  # a longer gap between accelerometer samples is not integrated into dv


def repeats_for(duration_s: float, period_s: float) -> int:
    """The number of repeats of a sample every ``period_s`` that spans ``duration_s`` (at least 1)."""
    return max(1, round(duration_s / period_s))


class InputMonitor:
    """Freshness and period of one input."""

    def __init__(self, kind: Kind, period_s: float | None, timeout_periods: float) -> None:
        self.kind = kind
        self.fixed_period = period_s is not None
        self.period_s = period_s if period_s is not None else INITIAL_PERIOD_S
        self.timeout_periods = timeout_periods
        self.last_t = -math.inf  # last good sample, frame time base
        self.last_value = math.nan
        self.samples = 0

    def on_sample(self, t: float, value: float) -> None:
        if not self.fixed_period and self.samples > 0:
            dt = t - self.last_t
            if 0.0 < dt < GAP_PERIODS * self.period_s or self.samples == 1:  # ignore gaps from lost frames
                gain = 0.5 if self.samples < FAST_LEARN_SAMPLES else 0.02
                self.period_s += gain * (min(dt, MAX_PERIOD_S) - self.period_s)
        self.last_t = t
        self.last_value = value
        self.samples += 1

    def timed_out(self, t: float, output_period_s: float) -> bool:
        # the output period counts at most one input period: an output slower than the inputs (say 200 ms
        # against 10 ms frames) must not make every frame a timeout
        return (t - self.last_t) + min(output_period_s, self.period_s) > self.timeout_periods * self.period_s

    def rebase(self, delta_s: float) -> None:
        """Shift the time references after the frame clock jumped by ``delta_s``."""
        self.last_t += delta_s


class StuckDetector:
    """Flags an input that stays exactly constant while the other input says the car is accelerating.

    Acceleration is stuck when it repeats the same value for :data:`ACCEL_STUCK_S` while the speed changes
    by more than ``dv_mps``; speed is stuck when it repeats the same non-zero value for
    :data:`SPEED_STUCK_S` while the integrated motion acceleration (accelerometer minus the gravity of the
    estimated slope) exceeds ``dv_mps``. Each call takes the input's current period (configured, from the
    DBC, or learned: :class:`InputMonitor`) to turn those durations into repeats.
    """

    def __init__(self, dv_mps: float = 1.5) -> None:
        self.dv_mps = dv_mps
        self._accel_value = math.nan
        self._accel_repeats = 0
        self._speed_at_accel_start = math.nan
        self._speed_value = math.nan
        self._speed_repeats = 0
        self._speed_stuck_repeats = repeats_for(SPEED_STUCK_S, NOMINAL_SPEED_PERIOD_S)
        self._dv_integral = 0.0
        self._last_accel_t = math.nan
        self._last_speed = math.nan
        self.accel_stuck = False
        self.speed_stuck = False

    def on_accel(self, t: float, accel_mps2: float, gravity_mps2: float, period_s: float) -> None:
        if accel_mps2 == self._accel_value:
            self._accel_repeats += 1
        else:
            self._accel_value = accel_mps2
            self._accel_repeats = 0
            self._speed_at_accel_start = self._last_speed
        repeats = self._accel_repeats  # 0 for a new value (the usual case): no repeats_for per sample then
        self.accel_stuck = (repeats > 0 and repeats >= repeats_for(ACCEL_STUCK_S, period_s)
                            and abs(self._last_speed - self._speed_at_accel_start) > self.dv_mps)
        dt = t - self._last_accel_t
        if 0.0 < dt < MAX_INTEGRATION_GAP_S:
            self._dv_integral += (accel_mps2 - gravity_mps2) * dt
        self._last_accel_t = t
        self.speed_stuck = (self._speed_repeats >= self._speed_stuck_repeats
                            and abs(self._dv_integral) > self.dv_mps)

    def on_speed(self, speed_mps: float, period_s: float) -> None:
        self._speed_stuck_repeats = repeats_for(SPEED_STUCK_S, period_s)
        self._last_speed = speed_mps
        if speed_mps == self._speed_value and speed_mps != 0.0:
            self._speed_repeats += 1
        else:
            self._speed_value = speed_mps
            self._speed_repeats = 0
            self._dv_integral = 0.0
            self.speed_stuck = False
