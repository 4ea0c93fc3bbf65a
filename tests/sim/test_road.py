"""sim.road: knots, hills, the chassis chord over a wheelbase, transitions and bumps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.sim.road import Bump, BumpStyle, Hill, Road, bump_heights, grade_table, ramps


def test_sharp_step_reaches_the_chassis_over_one_wheelbase() -> None:
    road = ramps([(100.0, 5.0, 0.001)])
    s = np.array([90.0, 100.0 - 1.36, 100.0, 100.0 + 1.36, 110.0])
    chassis = np.degrees(road.chassis_slope_rad(s, 2.7))
    assert chassis[0] == pytest.approx(0.0, abs=1e-9) and chassis[-1] == pytest.approx(5.0, abs=1e-6)
    assert chassis[1] == pytest.approx(0.0, abs=0.01) and chassis[3] == pytest.approx(5.0, abs=0.01)
    assert chassis[2] == pytest.approx(2.5, abs=0.02)


def test_point_slope_knots_and_hills() -> None:
    road = ramps([(10.0, 6.0, 4.0), (50.0, -2.0, 2.0)], start_deg=1.0)
    s = np.array([0.0, 12.0, 30.0, 51.0, 1e6])
    assert np.degrees(road.slope_rad(s)) == pytest.approx([1.0, 3.5, 6.0, 2.0, -2.0])
    hills = Road(hills=(Hill(math.radians(2.0), 1000.0),))
    assert np.degrees(hills.slope_rad(np.array([250.0, 750.0]))) == pytest.approx([2.0, -2.0])
    with pytest.raises(ValueError, match="overlaps"):
        ramps([(10.0, 5.0, 20.0), (20.0, 0.0, 1.0)])


def test_two_stage_ramp_is_one_transition() -> None:
    road = ramps([(0.0, 3.0, 2.0), (4.0, 6.0, 2.0), (40.0, 0.0, 5.0)])
    tr = [(a, b, round(math.degrees(c), 6), round(math.degrees(d), 6)) for a, b, c, d in road.transitions()]
    assert tr == [(0.0, 6.0, 0.0, 6.0), (40.0, 45.0, 6.0, 0.0)]


def test_grade_table_and_bumps() -> None:
    road = grade_table(np.array([0.0, 100.0]), np.array([0.05, 0.05]))
    assert float(road.slope_rad(np.array([50.0]))[0]) == pytest.approx(math.atan(0.05))
    z = bump_heights((Bump(10.0, 0.08, 0.5),), np.array([9.9, 10.25, 10.6]))
    assert z == pytest.approx([0.0, 0.08, 0.0])


@pytest.mark.parametrize(("shape", "quarter"), [("sine", math.sin(math.pi / 4)), ("table", 1.0),
                                                 ("triangle", 0.5)])
def test_bump_shapes(shape: str, quarter: float) -> None:
    b = Bump(10.0, 0.1, 2.0, shape)
    z = bump_heights((b,), np.array([9.9, 10.25, 10.5, 11.0, 12.1]))
    assert z == pytest.approx([0.0, 0.1 * b.profile(np.array([0.125]))[0], 0.1 * quarter, 0.1, 0.0])
    with pytest.raises(ValueError, match="bump shape 'wave'"):
        Bump(0.0, shape="wave").profile(np.array([0.5]))


def test_bump_style_reshapes_every_bump_in_place() -> None:
    bumps = (Bump(10.0, 0.08, 0.5), Bump(50.0, -0.04, 0.4, "table"))
    out = BumpStyle("triangle", 2.0, 0.5).apply(bumps)
    assert [(b.s_m, b.height_m, b.length_m, b.shape) for b in out] == [
        (10.0, 0.04, 1.0, "triangle"), (50.0, -0.02, 0.8, "triangle")]
    assert BumpStyle().apply(bumps) == bumps
