"""sim.suspension: the discretised pitch mode is the continuous second-order system."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.calibration.signal import pitch_mode
from slope_daemon.sim.suspension import discretise, pitch

DT = 0.01


def test_step_response_matches_the_analytic_second_order_system() -> None:
    f, zeta, gain = 1.5, 0.3, 0.005
    u = np.concatenate((np.zeros(10), np.full(600, gain * 2.0)))  # 2 m/s^2 from t = 0.1 s
    phi = pitch(u, f, zeta, DT)
    w = 2 * math.pi * f
    wd = w * math.sqrt(1 - zeta**2)
    t = np.arange(600) * DT
    exact = 2 * gain * (1 - np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2)
                                                      * np.sin(wd * t)))
    assert phi[10:] == pytest.approx(exact, abs=1e-9)  # ZOH is exact for a held input
    assert phi[-1] == pytest.approx(2 * gain, rel=1e-3)  # steady state: gain * accel
    peak = float(np.max(phi)) / (2 * gain) - 1
    assert peak == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-3)


def test_starts_in_equilibrium_and_zero_frequency_is_a_pass_through() -> None:
    u = np.full(100, 0.01)
    assert pitch(u, 1.5, 0.35, DT) == pytest.approx(u)
    assert pitch(np.arange(5.0), 0.0, 0.35, DT) == pytest.approx(np.arange(5.0))


def test_discretisation_against_fine_euler_integration() -> None:
    ad, bd = discretise(1.2, 0.4, DT)
    w = 2 * math.pi * 1.2
    x = np.array([0.01, -0.02])
    fine = x.copy()
    h = DT / 10000
    for _ in range(10000):
        fine = fine + h * np.array([fine[1], w * w * (0.003 - fine[0]) - 2 * 0.4 * w * fine[1]])
    assert ad @ x + bd * 0.003 == pytest.approx(fine, rel=1e-3)


def test_the_estimators_discretisation_describes_the_same_mode_at_100_hz() -> None:
    """The truth keeps its own exact discretisation; the estimator's semi-implicit Euler step
    (prefilter.PitchModel.step) must still follow it closely at 100 Hz, or the calibrated mode is biased."""
    f, zeta = 1.5, 0.3
    u = np.concatenate((np.zeros(10), np.ones(600)))
    truth = pitch(u, f, zeta, DT)
    ours = pitch_mode(u, f, zeta, DT)
    assert np.max(np.abs(ours - truth)) < 0.05  # of a unit step with a 37 % overshoot
    assert ours[-1] == pytest.approx(truth[-1], abs=1e-3)
