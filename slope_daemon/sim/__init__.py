"""Vehicle simulator with ground truth: realistic drives written as candump logs of the example vehicle.

Model (SI units; pitch and slope positive nose-up/uphill)
---------------------------------------------------------
* **Speed** (``vehicle``): piecewise-linear (t, v) knots or a real 1 Hz drive cycle, smoothed with a
  triangular kernel (continuous acceleration, stops stay exactly 0), plus a slow driver/cruise wobble.
  ``a = dv/dt`` and distance ``s = integral v dt`` on a 100 Hz grid (the truth's sample period).
* **Road** (``road``): slope as a function of distance: piecewise linear knots (ramps with transition
  curves, sharp steps), sinusoidal rolling hills or a measured grade table; speed bumps as half-sine humps.
  The truth ``slope_deg`` is the chassis angle: the chord of the elevation between the two axles.
* **Body pitch** (``suspension``): ``phi'' + 2 zeta w phi' + w^2 phi = w^2 (K a + (z_f - z_r) / L)``,
  a 1.2-1.8 Hz mode, damping 0.25-0.45, K = 0.2-0.4 deg per m/s^2 (squat when accelerating, dive when
  braking), bumps lifting each axle in turn. Integrated exactly (ZOH) on the 100 Hz grid.
* **Accelerometer** (``sensors``, 10 ms): specific force
  ``f_x = a cos(phi) + g sin(theta + phi) + offset + white noise + vibration(v) + bump kicks``; vibration
  sigma ``0.015 + 0.004 v`` m/s^2, band-limited; each axle crossing a bump adds a decaying 12 Hz ring of
  ``10 * v * h`` m/s^2. Invalid (``LongAccelValid = 0``, junk value) for 0.3 s at start-up and at random.
* **Wheel speeds** (``sensors``, 20 ms): ``v(t - 20 ms) * tyre_scale * (1 + scatter)`` plus noise, exactly 0
  below 2 km/h while the car still moves (sensor dropout); VehicleSpeed is the wheels' mean.
* **Bus** (``sensors``, ``writer``): per-ECU clock drift (<= 40 ppm) and phase, 0.3 ms jitter, 0.1-0.6 ms
  latency, 0.2 % lost frames, 0.1 % signal-not-available raw values, quantisation to the DBC resolution
  (0.01 m/s^2, 0.01 km/h), encoded with ``dbc/example_vehicle.dbc``.
* **The car** (``params``): offset, pitch gain/frequency/damping, tyre scale, wheelbase are drawn from the
  seed alone, so one seed is one car in every scenario (calibrate on ``flat-calibration``, apply elsewhere).
  Noise streams are per (seed, scenario). ``clean=True`` removes every imperfection except quantisation.

Time base: log timestamps and the truth's ``t`` share one epoch-like clock starting at
``core.START_TIME_S``; the truth is the physical state at ``t``, a frame's timestamp is its receive time
(sample time + latency).

Public API: :func:`simulate` -> :class:`SimResult`, :data:`SCENARIOS`, :func:`write_candump`,
:func:`write_truth`, :func:`run_simulate` (the CLI), :func:`messages` / :func:`play` (python-can Messages,
the latter paced in real time for ``slope-daemon demo``).
"""

from slope_daemon.sim.core import START_TIME_S, SimResult, Step, run_simulate, simulate
from slope_daemon.sim.params import CLEAN_SENSORS, CarParams, SensorParams, draw_car
from slope_daemon.sim.player import messages, play
from slope_daemon.sim.scenarios import SCENARIOS, Scenario, available
from slope_daemon.sim.writer import TRUTH_COLUMNS, Frame, example_db, write_candump, write_truth

__all__ = [
    "CLEAN_SENSORS",
    "SCENARIOS",
    "START_TIME_S",
    "TRUTH_COLUMNS",
    "CarParams",
    "Frame",
    "Scenario",
    "SensorParams",
    "SimResult",
    "Step",
    "available",
    "draw_car",
    "example_db",
    "messages",
    "play",
    "run_simulate",
    "simulate",
    "write_candump",
    "write_truth",
]
