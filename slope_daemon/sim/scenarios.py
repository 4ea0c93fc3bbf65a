"""The named scenarios: a speed profile and a road, each road feature anchored to a moment of the drive.

Features are placed by time (``drive.distance_at(t)``), so "stop on the ramp" stays true whatever the
smoothing does to the profile. The names are a contract (CLI, tests, benchmark, README).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from slope_daemon.errors import ConfigError
from slope_daemon.sim import road as rd
from slope_daemon.sim import vehicle as vh

GARAGE_DEG = float(np.degrees(np.arctan(0.12)))  # a 12 % ramp, deg


@dataclass(frozen=True)
class Plan:
    """What a scenario builds: the true kinematics and the road under them."""

    drive: vh.Drive
    road: rd.Road


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    build: Callable[[np.random.Generator], Plan]
    cycle_file: str | None = None  # needs this drive cycle from ``vehicle.cycle_dir()``


def _drive(points: list[tuple[float, float]], rng: np.random.Generator, wobble_mps: float = 0.08) -> vh.Drive:
    return vh.from_speed(vh.fluctuate(vh.knots(points), rng, wobble_mps))


def _uphill(rng: np.random.Generator, sign: float = 1.0) -> Plan:
    deg = sign * float(rng.uniform(5.0, 8.0))
    d = _drive([(0, 0), (2, 0), (8, 25), (14, 25), (17, 22), (24, 24), (32, 24), (36, 28), (41, 28),
                (45, 0), (47, 0)], rng)
    s0, s1 = d.distance_at(13.0), d.distance_at(30.0)
    return Plan(d, rd.ramps([(s0, deg, 8.0), (s1, 0.0, 8.0)]))


def _downhill(rng: np.random.Generator) -> Plan:
    return _uphill(rng, -1.0)


def _garage_ramp(rng: np.random.Generator) -> Plan:
    d = _drive([(0, 0), (2, 0), (6, 12), (13, 12), (16, 0), (24, 0), (29, 10), (34, 10), (36, 14),
                (46, 14), (49, 10), (53, 10), (56, 0), (63, 0), (67, 10), (72, 10), (75, 0), (77, 0)],
               rng, 0.04)
    g = GARAGE_DEG
    up, top = d.distance_at(9.0), d.distance_at(33.5)
    down, bottom = d.distance_at(44.0), d.distance_at(70.0)
    return Plan(d, rd.ramps([(up, g / 2, 2.5), (up + 5.0, g, 2.5), (top, g / 2, 2.5), (top + 5.0, 0.0, 2.5),
                             (down, -g / 2, 2.5), (down + 5.0, -g, 2.5),
                             (bottom, -g / 2, 2.5), (bottom + 5.0, 0.0, 2.5)]))


def _highway_hills(rng: np.random.Generator) -> Plan:
    d = _drive([(0, 100), (80, 100), (88, 120), (110, 120), (118, 100), (165, 100), (172, 80), (190, 80),
                (200, 100), (240, 100)], rng, 0.15)
    hills = tuple(rd.Hill(float(np.radians(a)), w, float(rng.uniform(0, 2 * np.pi)))
                  for a, w in ((1.3, 900.0), (0.9, 1700.0), (0.6, 2900.0)))
    return Plan(d, rd.Road(hills=hills))


def _grade_step(rng: np.random.Generator) -> Plan:
    d = _drive([(0, 40), (50, 40)], rng, 0.03)
    return Plan(d, rd.ramps([(d.distance_at(15.0), 5.0, 0.5), (d.distance_at(35.0), 0.0, 0.5)]))


def _urban_bumps(rng: np.random.Generator) -> Plan:
    d = _drive([(0, 0), (3, 0), (10, 40), (16, 40), (19, 15), (21, 15), (26, 45), (34, 45), (40, 0),
                (48, 0), (54, 30), (58, 20), (62, 20), (64, 15), (72, 15), (77, 40), (88, 40),
                (93, 0), (101, 0), (107, 35), (113, 35), (116, 12), (119, 12), (124, 35), (131, 35),
                (136, 0), (140, 0)], rng)
    bumps = [rd.Bump(d.distance_at(20.0), 0.08, 0.45), rd.Bump(d.distance_at(60.0), 0.07, 0.4),
             rd.Bump(d.distance_at(67.0), 0.075, 3.7), rd.Bump(d.distance_at(117.5), 0.09, 0.5)]
    grades = [(d.distance_at(t), float(rng.uniform(-2.0, 2.0)), 25.0) for t in (30.0, 70.0, 110.0)]
    return Plan(d, rd.ramps(grades, bumps=bumps))


def _standstill_slope(rng: np.random.Generator) -> Plan:
    d = _drive([(0, 0), (20, 0), (25, 15), (31, 15), (35, 0), (57, 0)], rng)
    return Plan(d, rd.ramps([], start_deg=float(rng.uniform(4.0, 7.0))))


def _flat_calibration(rng: np.random.Generator) -> Plan:
    pts: list[tuple[float, float]] = [(0, 0), (5, 0)]
    # legs: (target km/h, |acceleration| m/s^2 to reach it, hold s)
    for v_kmh, rate_mps2, hold_s in ((50, 2.5, 5), (0, 3.0, 4), (30, 1.5, 3), (0, 4.5, 3), (60, 2.0, 6),
                                     (20, 2.0, 3), (50, 1.0, 4), (0, 1.5, 5), (40, 3.0, 2), (0, 5.0, 5)):
        t, v = pts[-1]
        t += abs(v_kmh - v) / 3.6 / rate_mps2
        pts += [(t, v_kmh), (t + hold_s, v_kmh)]
    return Plan(_drive(pts, rng), rd.Road())


def _demo(rng: np.random.Generator) -> Plan:
    d = _drive([(0, 0), (1, 0), (5, 15), (8, 15), (10.5, 0), (14, 0), (18, 15), (26, 15), (28.5, 0),
                (29.5, 0)], rng, 0.04)
    up, top, down = d.distance_at(5.5), d.distance_at(19.0), d.distance_at(21.0)
    return Plan(d, rd.ramps([(up, 10.0, 3.0), (top, 0.0, 3.0), (down, -8.0, 3.0), (down + 20.0, 0.0, 3.0)]))


def _tsdc_trip(rng: np.random.Generator) -> Plan:
    t, v, grade = vh.load_cycle("TSDC_tripno_42648_cycle.csv")
    d = vh.from_speed(vh.fluctuate(vh.cycle_speed(t, v), rng, 0.05))
    s = np.interp(t - t[0] + vh.CYCLE_LEAD_S, d.t_s, d.dist_m)
    first = np.concatenate(([True], np.diff(s) > 0.05))
    return Plan(d, rd.grade_table(s[first], grade[first]))


def _hilly_cycle(file_name: str) -> Callable[[np.random.Generator], Plan]:
    def build(rng: np.random.Generator) -> Plan:
        t, v, _ = vh.load_cycle(file_name)
        d = vh.from_speed(vh.fluctuate(vh.cycle_speed(t, v), rng, 0.05))
        return Plan(d, _rolling(rng))
    return build


def _rolling(rng: np.random.Generator) -> rd.Road:
    return rd.Road(hills=tuple(rd.Hill(float(np.radians(a)), w, float(rng.uniform(0, 2 * np.pi)))
                               for a, w in ((1.5, 400.0), (1.0, 1100.0))))


def _urban_cycle(rng: np.random.Generator) -> Plan:
    d = _drive(vh.synthetic_urban(rng, 300.0), rng)
    road = _rolling(rng)
    moving = d.t_s[d.speed_mps > 5.0]
    potholes = tuple(rd.Bump(d.distance_at(float(t)), -float(rng.uniform(0.03, 0.06)),
                             float(rng.uniform(0.3, 0.6)))
                     for t in np.sort(rng.choice(moving, 3, replace=False)))
    return Plan(d, rd.Road(road.knots_m, road.knots_rad, road.hills, potholes))


_ALL = (
    Scenario("uphill", "paper-like run: 25 km/h onto a 5-8 deg ramp, climb, level out, stop", _uphill),
    Scenario("downhill", "paper-like run: 25 km/h onto a 5-8 deg descent, level out, stop", _downhill),
    Scenario("garage-ramp", "12 % garage ramp up with a stop and a start on it, then one down likewise",
             _garage_ramp),
    Scenario("highway-hills", "4 min at ~100 km/h over rolling hills (up to ~5 %), overtaking, slowdown",
             _highway_hills),
    Scenario("grade-step", "40 km/h constant, sharp 5 deg grade step up at 15 s and down at 35 s",
             _grade_step),
    Scenario("urban-bumps", "urban drive, 3 stops, 4 speed bumps (one a long hump), gentle grades",
             _urban_bumps),
    Scenario("standstill-slope", "stopped 20 s on a 4-7 deg slope, short drive, stopped again",
             _standstill_slope),
    Scenario("flat-calibration", "flat road, accelerations and brakings of 1-5 m/s^2, stops (calibrate)",
             _flat_calibration),
    Scenario("demo", "29.5 s: up a 10 deg ramp, stop on it, on over the top, down an 8 deg descent", _demo),
    Scenario("urban-cycle", "built-in 5 min urban cycle (random stops), gentle rolling hills, 3 potholes",
             _urban_cycle),
    Scenario("tsdc-trip", "real GPS-logged 300 s trip with its measured grade (NREL TSDC)", _tsdc_trip,
             "TSDC_tripno_42648_cycle.csv"),
    Scenario("wltc-hills", "WLTC class 3b (30 min) over rolling hills", _hilly_cycle("wltc_3b.csv"),
             "wltc_3b.csv"),
    Scenario("us06-hills", "US06 (10 min, aggressive) over rolling hills", _hilly_cycle("us06.csv"),
             "us06.csv"),
)

SCENARIOS: dict[str, Scenario] = {s.name: s for s in _ALL}


def get(name: str) -> Scenario:
    """The scenario called ``name``; ConfigError listing the names otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None


def available(name: str) -> bool:
    """False when the scenario needs a drive cycle that is not installed (``vehicle.cycle_dir()``)."""
    sc = get(name)
    return sc.cycle_file is None or (vh.cycle_dir() / sc.cycle_file).is_file()


def plan_rng(name: str, seed: int, stream: int) -> np.random.Generator:
    """Independent, deterministic random stream ``stream`` of scenario ``name`` with ``seed``."""
    return np.random.default_rng([seed, zlib.crc32(name.encode()), stream])
