"""schema.py: TOML tables -> frozen dataclasses, every key type- and range-checked with a one-line error."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import pytest

from slope_daemon.errors import ConfigError
from slope_daemon.schema import Range, between, build, magnitude, merge, numeric_fields


@dataclass(frozen=True)
class Inner:
    name: str = field(default="", metadata={"nonempty": True})
    code: int = 0


@dataclass(frozen=True)
class Sample:
    ratio: float = field(default=0.5, metadata=between(0.0, 1.0))
    count: int = field(default=3, metadata=between(1, 10))
    scale: float = field(default=1.0, metadata=magnitude(1e-6, 1e6))
    flag: bool = False
    mode: str = field(default="a", metadata={"choices": ("a", "b")})
    sign: float = field(default=1.0, metadata={"choices": (1.0, -1.0)})
    level: int = field(default=1, metadata={"choices": (1, 2, 4)})
    modes: tuple[str, ...] = field(default=(), metadata={"choices": ("x", "y")})
    ref: str | int = field(default="", metadata=between(0, 0x7FF))
    limit: float | None = field(default=None, metadata=between(-100.0, 100.0))
    names: tuple[str, ...] = ()
    codes: tuple[int, ...] = field(default=(), metadata=between(0, 255))
    inner: Inner | None = None


@dataclass(frozen=True)
class Required:
    must: int


def _err(table: dict[str, object], cls: type = Sample) -> str:
    with pytest.raises(ConfigError) as info:
        build(cls, table, "f.toml: [t]")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("f.toml: [t]")
    return msg


def test_defaults_and_values() -> None:
    assert build(Sample, {}, "w") == Sample()
    s = build(Sample, {"ratio": 1, "count": 10, "flag": True, "mode": "b", "ref": 0x7FF, "limit": -3,
                       "names": ["x", "y"], "codes": [1, 2], "inner": {"name": "n", "code": 5}}, "w")
    assert s.ratio == 1.0 and isinstance(s.ratio, float)
    assert s.limit == -3.0 and isinstance(s.limit, float)
    assert s.ref == 0x7FF and s.names == ("x", "y") and s.codes == (1, 2)
    assert s.inner == Inner("n", 5)
    assert build(Sample, {"ref": "SomeMessage"}, "w").ref == "SomeMessage"
    assert build(Sample, {"names": "single"}, "w").names == ("single",)  # one string where a list is allowed


@pytest.mark.parametrize(("table", "needle"), [
    ({"ratio": "x"}, "[t] ratio: expected a number, got 'x'"),
    ({"ratio": True}, "[t] ratio: expected a number, got True"),
    ({"ratio": float("nan")}, "[t] ratio: must be a finite number"),
    ({"ratio": float("inf")}, "[t] ratio: must be a finite number"),
    ({"ratio": 1.5}, "[t] ratio: 1.5 is above the maximum 1.0"),
    ({"ratio": -1e308}, "[t] ratio: -1e+308 is below the minimum 0.0"),
    ({"count": 2.0}, "[t] count: expected an integer, got 2.0"),
    ({"count": False}, "[t] count: expected an integer, got False"),
    ({"count": 2**63 - 1}, "[t] count: 9223372036854775807 is above the maximum 10"),
    ({"count": 0}, "[t] count: 0 is below the minimum 1"),
    ({"scale": 0}, "[t] scale: must not be 0"),
    ({"scale": -0.0}, "[t] scale: must not be 0"),
    ({"scale": 1e-7}, "[t] scale: 1e-07 is below the minimum magnitude 1e-06"),
    ({"scale": -1e-7}, "[t] scale: -1e-07 is below the minimum magnitude 1e-06"),
    ({"scale": 1e308}, "[t] scale: 1e+308 is above the maximum magnitude 1000000.0"),
    ({"scale": -2e6}, "[t] scale: -2000000.0 is above the maximum magnitude 1000000.0"),
    ({"scale": float("-inf")}, "[t] scale: must be a finite number"),
    ({"limit": 101}, "[t] limit: 101.0 is above the maximum 100.0"),
    ({"codes": [1, 256]}, "[t] codes[1]: 256 is above the maximum 255"),
    ({"codes": [-1]}, "[t] codes[0]: -1 is below the minimum 0"),
    ({"flag": 1}, "[t] flag: expected true/false, got 1"),
    ({"flag": "true"}, "[t] flag: expected true/false, got 'true'"),
    ({"mode": "c"}, "[t] mode: 'c' is not one of a, b"),
    ({"mode": 1}, "[t] mode: 1 is not one of a, b"),
    ({"sign": 0}, "[t] sign: 0.0 is not one of 1, -1"),
    ({"sign": True}, "[t] sign: True is not one of 1, -1"),
    ({"level": 3}, "[t] level: 3 is not one of 1, 2, 4"),
    ({"modes": ["x", "z"]}, "[t] modes[1]: 'z' is not one of x, y"),
    ({"ref": -1}, "[t] ref: -1 is below the minimum 0"),  # the int member's own error, not a generic one
    ({"ref": 0x800}, "[t] ref: 2048 is above the maximum 2047"),
    ({"ref": 1.5}, "[t] ref: expected a string or an integer, got 1.5"),
    ({"ref": [1]}, "[t] ref: expected a string or an integer, got [1]"),
    ({"limit": "high"}, "[t] limit: expected a number, got 'high'"),
    ({"names": 5}, "[t] names: expected a list, got 5"),
    ({"names": ["a", 2]}, "[t] names[1]: expected a string, got 2"),
    ({"codes": [1, "x"]}, "[t] codes[1]: expected an integer, got 'x'"),
    ({"codes": 3}, "[t] codes: expected a list, got 3"),
    ({"inner": 3}, "[t] inner: expected a table, got 3"),
    ({"inner": {"nme": "x"}}, "[t] inner: unknown key 'nme' (known: code, name)"),
    ({"inner": {"name": "  "}}, "[t] inner name: must not be empty"),
    ({"inner": {"code": "7"}}, "[t] inner code: expected an integer, got '7'"),
    ({"bogus": 1}, "[t]: unknown key 'bogus' (known: codes, count, flag, inner, level, limit, mode, modes, "),
])
def test_every_error_is_one_line_naming_the_key(table: dict[str, object], needle: str) -> None:
    assert needle in _err(table)


# values of every TOML scalar type: the choices of each typed field are in here, and much that is not
_VALUES: list[object] = [
    *range(-5, 6), 2**63 - 1, -(2**63), 1e-9, -1e-9, 0.5, -0.5, 1.0, -1.0, 2.0, 4.0, 1.0 + 2**-52, -0.0,
    1e308, float("nan"), float("inf"), True, False, "", " ", "1", "-1", "a", "b", "x", "y", "A", "a ", "1.0",
]


@pytest.mark.parametrize("key", ["mode", "sign", "level", "modes"])
@pytest.mark.parametrize("value", _VALUES, ids=repr)
def test_choices_hold_for_every_type(key: str, value: object) -> None:
    """A value is accepted exactly when it equals one of the choices and has the field's type (a number for
    a float field, an integer for an int field; true/false is never a number)."""
    field_ = next(f for f in fields(Sample) if f.name == key)
    choices = field_.metadata["choices"]
    item_type = {"mode": str, "sign": float, "level": int, "modes": str}[key]
    typed = (isinstance(value, str) if item_type is str else
             not isinstance(value, (bool, str)) and (isinstance(value, int) or item_type is float))
    accepted = typed and any(value == c for c in choices)
    table = {key: [value] if key == "modes" else value}
    if accepted:
        got = getattr(build(Sample, table, "w"), key)
        assert got == ((value,) if key == "modes" else value)
    else:
        shown = ", ".join(format(c, "g") if isinstance(c, float) else str(c) for c in choices)
        msg = _err(table)
        assert f"[t] {key}" in msg and msg.endswith(f"is not one of {shown}")


def test_a_magnitude_takes_either_sign() -> None:
    for value in (1e-6, -1e-6, 1e6, -1e6, -1, 3):
        assert build(Sample, {"scale": value}, "w").scale == value
    assert Range(1e-6, 1e6, magnitude=True).error(-1.0) is None


def test_numeric_fields_are_found_with_their_range() -> None:
    found = {path: meta.get("range") for path, _tp, meta in numeric_fields(Sample)}
    assert set(found) == {("ratio",), ("count",), ("scale",), ("sign",), ("level",), ("ref",), ("limit",),
                          ("codes",), ("inner", "code")}
    assert found[("ref",)] == Range(0, 0x7FF) and found[("scale",)] == Range(1e-6, 1e6, magnitude=True)
    assert found[("inner", "code")] is None  # this test's dataclass has one without: config's must not


def test_a_bound_outside_a_range_is_a_bug_not_ignored() -> None:
    @dataclass(frozen=True)
    class Old:
        x: float = field(default=0.0, metadata={"min": 0.0})

    with pytest.raises(TypeError, match=r"Old.x: unknown metadata \['min'\]"):
        build(Old, {"x": -1.0}, "w")


def test_not_a_table_and_missing_required() -> None:
    assert "[t]: expected a table, got 5" in _err(5)  # type: ignore[arg-type]
    assert "[t]: expected a table, got [1, 2]" in _err([1, 2])  # type: ignore[arg-type]
    assert "[t] must: missing required key" in _err({}, Required)


def test_multi_line_value_is_shown_on_one_line() -> None:
    assert "'a\\nb'" in _err({"mode": "a\nb"})


def test_merge_top_wins_key_by_key_and_recursively() -> None:
    base = {"a": 1, "t": {"x": 1, "y": 2, "deep": {"p": 1}}, "l": [1, 2]}
    top = {"t": {"y": 3, "deep": {"q": 2}}, "l": [3], "b": 2}
    out = merge(base, top)
    assert out == {"a": 1, "b": 2, "t": {"x": 1, "y": 3, "deep": {"p": 1, "q": 2}}, "l": [3]}
    assert base == {"a": 1, "t": {"x": 1, "y": 2, "deep": {"p": 1}}, "l": [1, 2]}  # inputs untouched
    assert merge({"t": {"x": 1}}, {"t": 5}) == {"t": 5}
    assert merge({"t": 5}, {"t": {"x": 1}}) == {"t": {"x": 1}}
