"""The road: slope as a function of distance, speed bumps, and the slope the car body actually rests at.

The point slope is piecewise linear in distance between knots (a linear change of slope over a transition
is a parabolic vertical curve, how roads and ramps are built), plus optional sinusoidal rolling hills. The
car rests on two axles a wheelbase apart, so the angle of its chassis is the chord of the elevation profile
between the axles: a sharp grade step reaches the chassis over one wheelbase. That chassis angle is the
ground truth ``slope_deg`` (the suspension's pitch comes on top of it, see ``suspension``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_GRID_M = 0.05  # elevation integration step, m


@dataclass(frozen=True)
class Hill:
    """One sinusoidal component of rolling hills: slope = amplitude * sin(2 pi s / wavelength + phase)."""

    amplitude_rad: float
    wavelength_m: float
    phase_rad: float = 0.0


BUMP_SHAPES = ("sine", "table", "triangle")
TABLE_RAMP = 0.25  # a speed table's ramps each take this share of its length (flat top between them)


@dataclass(frozen=True)
class Bump:
    """A speed bump starting at ``s_m`` along the road; a negative height is a pothole. ``shape``: ``sine``
    (half-sine hump), ``table`` (speed table: straight ramps of :data:`TABLE_RAMP` of the length, a flat
    top) or ``triangle`` (a sharp ridge)."""

    s_m: float
    height_m: float = 0.07
    length_m: float = 0.5
    shape: str = "sine"

    def profile(self, u: FloatArray) -> FloatArray:
        """Height as a share of ``height_m`` at the fractions ``u`` in [0, 1] of the length."""
        if self.shape == "sine":
            return np.asarray(np.sin(math.pi * u), dtype=np.float64)
        if self.shape == "table":
            return np.asarray(np.minimum(np.minimum(u, 1.0 - u) / TABLE_RAMP, 1.0), dtype=np.float64)
        if self.shape == "triangle":
            return np.asarray(1.0 - np.abs(2.0 * u - 1.0), dtype=np.float64)
        raise ValueError(f"bump shape {self.shape!r}: expected one of {', '.join(BUMP_SHAPES)}")


@dataclass(frozen=True)
class BumpStyle:
    """How one fleet's roads build their bumps: every bump of a scenario takes ``shape`` (None: its own)
    and has its length and height scaled (the scenario's place of each bump is kept)."""

    shape: str | None = None
    length_scale: float = 1.0
    height_scale: float = 1.0

    def apply(self, bumps: Sequence[Bump]) -> tuple[Bump, ...]:
        return tuple(replace(b, shape=b.shape if self.shape is None else self.shape,
                             length_m=b.length_m * self.length_scale, height_m=b.height_m * self.height_scale)
                     for b in bumps)


@dataclass(frozen=True)
class Road:
    """Slope knots (distance m, slope rad; constant beyond the ends), hills and bumps."""

    knots_m: tuple[float, ...] = (0.0,)
    knots_rad: tuple[float, ...] = (0.0,)
    hills: tuple[Hill, ...] = ()
    bumps: tuple[Bump, ...] = ()

    def slope_rad(self, s_m: FloatArray) -> FloatArray:
        """Point slope of the road surface at distance ``s_m``."""
        out = np.interp(s_m, self.knots_m, self.knots_rad)
        for h in self.hills:
            out = out + h.amplitude_rad * np.sin(2.0 * math.pi * s_m / h.wavelength_m + h.phase_rad)
        return np.asarray(out, dtype=np.float64)

    def chassis_slope_rad(self, s_m: FloatArray, wheelbase_m: float) -> FloatArray:
        """Angle of the line through both axles, the car's midpoint at ``s_m`` (the ground truth)."""
        lo = float(np.min(s_m)) - wheelbase_m
        hi = float(np.max(s_m)) + wheelbase_m
        grid = np.arange(lo, hi + 2 * _GRID_M, _GRID_M)
        dz = np.sin(self.slope_rad(grid[:-1] + 0.5 * _GRID_M)) * _GRID_M  # midpoint rule
        z = np.concatenate(([0.0], np.cumsum(dz)))
        half = 0.5 * wheelbase_m
        rise = np.interp(s_m + half, grid, z) - np.interp(s_m - half, grid, z)
        return np.asarray(np.arcsin(np.clip(rise / wheelbase_m, -1.0, 1.0)), dtype=np.float64)

    def transitions(self, min_change_rad: float = math.radians(1.0), merge_gap_m: float = 5.0
                    ) -> list[tuple[float, float, float, float]]:
        """Grade changes of at least ``min_change_rad`` as (s_start_m, s_end_m, from_rad, to_rad); changes in
        the same direction less than ``merge_gap_m`` apart (a ramp's two-stage transition) count as one."""
        out: list[tuple[float, float, float, float]] = []
        for i in range(1, len(self.knots_m)):
            s0, s1, a, b = self.knots_m[i - 1], self.knots_m[i], self.knots_rad[i - 1], self.knots_rad[i]
            if a == b:
                continue
            if out and s0 - out[-1][1] < merge_gap_m and (b - a) * (out[-1][3] - out[-1][2]) > 0:
                out[-1] = (out[-1][0], s1, out[-1][2], b)
            else:
                out.append((s0, s1, a, b))
        return [t for t in out if abs(t[3] - t[2]) >= min_change_rad]


def ramps(changes: Sequence[tuple[float, float, float]], start_deg: float = 0.0,
          bumps: Sequence[Bump] = (), hills: Sequence[Hill] = ()) -> Road:
    """A road from grade changes ``(s_m, to_deg, transition_m)``: from ``s_m`` the slope goes linearly to
    ``to_deg`` over ``transition_m`` metres and then stays there."""
    knots_m, knots_rad = [-1.0e9], [math.radians(start_deg)]
    for s_m, to_deg, length_m in sorted(changes):
        if s_m < knots_m[-1]:
            raise ValueError(f"grade change at {s_m} m overlaps the previous transition")
        knots_m += [s_m, s_m + max(length_m, 1e-3)]
        knots_rad += [knots_rad[-1], math.radians(to_deg)]
    return Road(tuple(knots_m), tuple(knots_rad), tuple(hills), tuple(bumps))


def grade_table(s_m: FloatArray, grade: FloatArray, bumps: Sequence[Bump] = ()) -> Road:
    """A road from a measured grade profile (rise/run per distance sample), e.g. a GPS-logged trip."""
    return Road(tuple(float(x) for x in s_m), tuple(float(x) for x in np.arctan(grade)), (), tuple(bumps))


def bump_heights(bumps: Sequence[Bump], s_m: FloatArray) -> FloatArray:
    """Height of the bump profile under a wheel at distance ``s_m`` (0 off the bumps), m."""
    z = np.zeros_like(s_m)
    for b in bumps:
        u = (s_m - b.s_m) / b.length_m
        on = (u >= 0.0) & (u <= 1.0)
        z[on] += b.height_m * b.profile(u[on])
    return z
