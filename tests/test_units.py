"""units.py: every unit string real DBC files use, normalised to SI factors; unknown units are errors."""

from __future__ import annotations

import math

import pytest

from slope_daemon.errors import UnitError
from slope_daemon.units import G_MPS2, accel_factor, is_known, speed_factor

KMH = 1.0 / 3.6

SPEED_UNITS = [
    ("km/h", KMH), ("kph", KMH), ("kmh", KMH), ("KPH", KMH), ("Km/h", KMH), (" km/h ", KMH), ("KM_H", KMH),
    ("kmph", KMH), ("Unit_KiloMeterPerHour", KMH),
    ("mph", 0.44704), ("MPH", 0.44704), ("mi/h", 0.44704),
    ("m/s", 1.0), ("mps", 1.0), ("M/S", 1.0), ("Unit_MeterPerSecond", 1.0),
    ("kn", 1852.0 / 3600.0), ("kt", 1852.0 / 3600.0),
]

ACCEL_UNITS = [
    ("m/s^2", 1.0), ("m/s2", 1.0), ("m/s²", 1.0), ("M/S^2", 1.0), ("m/s/s", 1.0), ("m/s**2", 1.0),
    ("mps2", 1.0), ("m s^-2", 1.0), ("ms-2", 1.0), ("Unit_MeterPerSeconSquar", 1.0),
    ("Unit_MeterPerSecondSquared", 1.0),
    ("g", G_MPS2), ("G", G_MPS2), (" g ", G_MPS2), ("Unit_ForceOfGravi", G_MPS2),
    ("mg", G_MPS2 / 1000.0),
    ("% of g", G_MPS2 / 100.0), ("%g", G_MPS2 / 100.0), ("% g", G_MPS2 / 100.0), ("%ofg", G_MPS2 / 100.0),
    ("percent g", G_MPS2 / 100.0), ("Unit_PerCentOfForceOfGravi", G_MPS2 / 100.0),
    ("ft/s^2", 0.3048), ("ft/s2", 0.3048),
]


@pytest.mark.parametrize(("unit", "factor"), SPEED_UNITS)
def test_speed_units(unit: str, factor: float) -> None:
    assert speed_factor(unit, where="t.toml: [speed] unit") == pytest.approx(factor, rel=1e-12)
    assert is_known(unit)


@pytest.mark.parametrize(("unit", "factor"), ACCEL_UNITS)
def test_accel_units(unit: str, factor: float) -> None:
    assert accel_factor(unit, where="t.toml: [accel] unit") == pytest.approx(factor, rel=1e-12)
    assert is_known(unit)


def test_physical_examples() -> None:
    assert 100.0 * speed_factor("km/h", where="w") == pytest.approx(27.7777778)
    assert 60.0 * speed_factor("mph", where="w") == pytest.approx(26.8224)
    assert 1.0 * accel_factor("g", where="w") == pytest.approx(9.80665)
    assert 50.0 * accel_factor("% of g", where="w") == pytest.approx(4.903325)
    assert math.isfinite(accel_factor("mg", where="w"))


@pytest.mark.parametrize("unit", ["", "rpm", "deg/s", "km^h", "furlong/fortnight", "m", "s", "%", "bar"])
def test_unknown_unit_is_one_line_error_naming_the_key(unit: str) -> None:
    for fn, kind in ((speed_factor, "speed"), (accel_factor, "accel")):
        with pytest.raises(UnitError) as info:
            fn(unit, where=f"car.toml: [{kind}] unit")
        msg = str(info.value)
        assert msg.startswith(f"car.toml: [{kind}] unit: unknown")
        assert "\n" not in msg
        assert repr(unit) in msg
    assert not is_known(unit)


def test_speed_and_accel_units_are_not_mixed() -> None:
    with pytest.raises(UnitError):
        speed_factor("m/s^2", where="w")
    with pytest.raises(UnitError):
        accel_factor("km/h", where="w")
    with pytest.raises(UnitError):
        accel_factor("m/s", where="w")


def test_unit_error_exit_code() -> None:
    assert UnitError.exit_code == 6
