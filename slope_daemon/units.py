"""Unit strings found in real DBC files, normalised to SI factors.

Real files spell the same unit many ways (``km/h``, ``kph``, ``kmh``, ``KM_H``; ``m/s^2``, ``m/s2``, ``m/s²``;
``g``; ``% of g``). :func:`speed_factor` and :func:`accel_factor` return the multiplier that turns a decoded
physical value into m/s or m/s^2. An unknown string raises :class:`~slope_daemon.errors.UnitError`.
"""

from __future__ import annotations

from slope_daemon.errors import UnitError

G_MPS2 = 9.80665  # standard gravity, m/s^2

_SPEED: dict[str, float] = {
    "m/s": 1.0,
    "mps": 1.0,
    "ms": 1.0,
    "km/h": 1.0 / 3.6,
    "kph": 1.0 / 3.6,
    "kmh": 1.0 / 3.6,
    "kmph": 1.0 / 3.6,
    "km_h": 1.0 / 3.6,
    "mph": 0.44704,
    "mi/h": 0.44704,
    "kn": 1852.0 / 3600.0,
    "kt": 1852.0 / 3600.0,
    # Vector/VW-style unit names (MQB DBC files); VW truncates the words ("Secon" for "Second")
    "unit_kilometerperhour": 1.0 / 3.6,
    "unit_meterpersecon": 1.0,
    "unit_meterpersecond": 1.0,
    "unit_milesperhour": 0.44704,
}

_ACCEL: dict[str, float] = {
    "m/s^2": 1.0,
    "m/s2": 1.0,
    "m/s/s": 1.0,
    "mps2": 1.0,
    "mpss": 1.0,
    "ms^-2": 1.0,
    "ms-2": 1.0,
    "g": G_MPS2,
    "mg": G_MPS2 / 1000.0,
    "%g": G_MPS2 / 100.0,
    "%ofg": G_MPS2 / 100.0,
    "percentg": G_MPS2 / 100.0,
    "ft/s^2": 0.3048,
    "ft/s2": 0.3048,
    # Vector/VW-style unit names (MQB DBC files)
    "unit_meterperseconsquar": 1.0,
    "unit_meterpersecondsquared": 1.0,
    "unit_forceofgravi": G_MPS2,
    "unit_forceofgravity": G_MPS2,
    "unit_percentofforceofgravi": G_MPS2 / 100.0,
}


def _normalise(unit: str) -> str:
    u = unit.strip().lower().replace("²", "^2").replace(" ", "")
    return u.replace("**", "^")


def speed_factor(unit: str, *, where: str) -> float:
    """Multiplier from ``unit`` to m/s. ``where`` names the file/key for the error message."""
    factor = _SPEED.get(_normalise(unit))
    if factor is None:
        raise UnitError(f"{where}: unknown speed unit {unit!r} (known: km/h, kph, kmh, mph, m/s, kn); "
                        "set 'unit' in the config to override")
    return factor


def accel_factor(unit: str, *, where: str) -> float:
    """Multiplier from ``unit`` to m/s^2. ``where`` names the file/key for the error message."""
    factor = _ACCEL.get(_normalise(unit))
    if factor is None:
        raise UnitError(f"{where}: unknown acceleration unit {unit!r} (known: m/s^2, m/s2, g, mg, % of g); "
                        "set 'unit' in the config to override")
    return factor


def is_known(unit: str) -> bool:
    """True when ``unit`` is a speed or acceleration unit this module knows."""
    u = _normalise(unit)
    return u in _SPEED or u in _ACCEL
