"""config.py: validated TOML layers (CLI > file > preset > default), one-line errors naming file and key."""

from __future__ import annotations

import dataclasses
import math
import sys
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slope_daemon import config as config_module
from slope_daemon import resources
from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.decode import build_decoder
from slope_daemon.config import PROFILES, Config, InputConfig, ValidRule, load_config, load_preset
from slope_daemon.errors import EXIT_CODES, ConfigError, SlopeError
from slope_daemon.schema import Range, numeric_fields
from slope_daemon.sim import simulate, write_candump

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

WriteConfig = Callable[..., Path]  # the write_config fixture of conftest.py


CAR_DBC = {"dbc": {"files": ["car.dbc"]}}  # vehicle presets need a DBC; it is not opened by load_config


def _error(path: Path | None, **kw: Any) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(path, **kw)
    msg = str(info.value)
    assert "\n" not in msg, msg
    return msg


# --- defaults -------------------------------------------------------------------------------------------


def test_defaults_are_the_example_vehicle() -> None:
    cfg = load_config()
    assert isinstance(cfg, Config)
    assert cfg.source == "<defaults>" and cfg.preset is None
    assert (cfg.speed.message, cfg.speed.signal_names) == ("WheelSpeeds", ("VehicleSpeed",))
    assert (cfg.accel.message, cfg.accel.signal_names) == ("Accelerometer", ("LongAccel",))
    assert cfg.accel.valid == ValidRule("LongAccelValid", 1)
    assert cfg.dbc_files == (resources.dbc_path(resources.EXAMPLE_DBC),)
    assert cfg.bus.channel == "can0" and cfg.bus.fd is False
    assert cfg.filter.profile in PROFILES
    assert cfg.output.message == "ROAD_SLOPE" and cfg.output.period_ms == 10.0


def test_full_file_is_read(write_config: WriteConfig, tmp_path: Path) -> None:
    path = write_config("""
        [bus]
        interface = "virtual"
        channel = "vcan1"
        fd = true
        bitrate = 500000
        [speed]
        message = 0x386
        signals = ["WHL_SPD_FL", "WHL_SPD_FR"]
        unit = "kph"
        scale = 1.02
        invalid_values = [16383]
        sna = false
        min = -1.0
        max = 80
        period_ms = 20
        timeout_periods = 5
        [accel]
        message = "ESP12"
        signal = "LONG_ACCEL"
        scale = -1
        valid = { signal = "LONG_ACCEL_STAT", equals = 0 }
        [output]
        frame_id = 0x3F1
        period_ms = 20
        [filter]
        profile = "paper"
        period_s = 0.02
        [calibration]
        accel_offset_mps2 = 0.1
        [dbc]
        files = ["cars/kona.dbc", "/abs/other.dbc"]
    """)
    cfg = load_config(path)
    assert cfg.source == str(path)
    assert cfg.bus.interface == "virtual" and cfg.bus.fd and cfg.bus.bitrate == 500000
    sp = cfg.speed
    assert sp.message == 0x386 and sp.signal_names == ("WHL_SPD_FL", "WHL_SPD_FR") and sp.unit == "kph"
    assert sp.invalid_values == (16383,) and sp.sna is False and sp.max == 80.0 and sp.period_ms == 20.0
    assert cfg.accel.scale == -1.0 and cfg.accel.valid == ValidRule("LONG_ACCEL_STAT", 0)
    assert cfg.output.frame_id == 0x3F1 and cfg.filter.profile == "paper"
    assert cfg.calibration.accel_offset_mps2 == 0.1
    # relative DBC paths are relative to the config file, not to the working directory
    assert cfg.dbc_files == ((tmp_path / "cars" / "kona.dbc").resolve(), Path("/abs/other.dbc"))


def test_single_dbc_string_is_a_list(write_config: WriteConfig, tmp_path: Path) -> None:
    cfg = load_config(write_config('[dbc]\nfiles = "car.dbc"\n'))
    assert cfg.dbc_files == ((tmp_path / "car.dbc").resolve(),)


# --- precedence: CLI > file > preset > default ----------------------------------------------------------


def test_precedence_cli_over_file_over_preset_over_default(write_config: WriteConfig) -> None:
    assert load_config().output.period_ms == 10.0  # default
    hy = load_config(preset="hyundai", overrides=CAR_DBC)
    assert hy.speed.message == "WHL_SPD11" and hy.accel.message == "ESP12"  # preset over default
    assert hy.preset == "hyundai" and hy.accel.max == 10.0
    path = write_config("""
        preset = "hyundai"
        [dbc]
        files = ["car.dbc"]
        [accel]
        max = 9.5
        [output]
        period_ms = 20
        [filter]
        profile = "paper"
    """)
    f = load_config(path)
    assert f.preset == "hyundai" and f.accel.max == 9.5 and f.accel.min == -10.0  # file over preset, per key
    assert f.accel.valid == ValidRule("LONG_ACCEL_STAT", 0)  # untouched preset keys stay
    assert f.output.period_ms == 20.0 and f.filter.profile == "paper"
    c = load_config(path, overrides={"output": {"period_ms": 50}, "filter": {"profile": "paper-fixed"},
                                     "bus": {"channel": "vcan3"}})
    assert c.output.period_ms == 50.0 and c.filter.profile == "paper-fixed" and c.bus.channel == "vcan3"
    assert c.accel.max == 9.5  # the file still wins where the CLI says nothing


def test_cli_preset_beats_the_file_preset(write_config: WriteConfig) -> None:
    cfg = load_config(write_config('preset = "hyundai"\n[dbc]\nfiles = "car.dbc"\n'), preset="toyota")
    assert cfg.preset == "toyota" and cfg.speed.message == "SPEED"


def test_a_new_message_drops_the_lower_signal_choice(write_config: WriteConfig) -> None:
    cfg = load_config(write_config('[accel]\nmessage = "Inertial"\nsignal = "AccelLE"\n'), preset="hyundai",
                      overrides=CAR_DBC)
    assert cfg.accel.message == "Inertial" and cfg.accel.signal_names == ("AccelLE",)
    assert cfg.accel.valid is None  # the preset's validity signal belongs to ESP12, not to this message
    assert cfg.accel.max == 10.0  # plausibility limits stay


@pytest.mark.parametrize("layer", ["file", "cli"])
def test_signal_in_a_higher_layer_replaces_signals_below(write_config: WriteConfig, layer: str) -> None:
    # the preset averages four wheels; a user picking one wheel must get one wheel, not the preset's four
    table: Mapping[str, Mapping[str, object]] = {"speed": {"signal": "WHL_SPD_RL"}, **CAR_DBC}
    if layer == "file":
        path = write_config('[speed]\nsignal = "WHL_SPD_RL"\n')
        cfg = load_config(path, preset="hyundai", overrides=CAR_DBC)
    else:
        cfg = load_config(None, preset="hyundai", overrides=table)
    assert cfg.speed.signal_names == ("WHL_SPD_RL",)
    back = load_config(write_config('[speed]\nsignals = ["VehicleSpeed", "WheelSpeedFL"]\n'))
    assert back.speed.signal_names == ("VehicleSpeed", "WheelSpeedFL")


def test_empty_cli_tables_are_ignored() -> None:
    assert load_config(None, overrides={"filter": {}, "bus": {}}) == load_config()


# --- errors: one line, naming file and key --------------------------------------------------------------


@pytest.mark.parametrize(("text", "needle"), [
    ("[filter\nalpha = 1\n", "invalid TOML"),
    ("x = = 1\n", "invalid TOML"),
    ("[foo]\nx = 1\n", "unknown table or key 'foo'"),
    ("colour = 'red'\n", "unknown table or key 'colour'"),
    ("[speed]\nfoo = 1\n", "[speed]: unknown key 'foo'"),
    ("[bus]\nchanel = 'can1'\n", "[bus]: unknown key 'chanel'"),
    ("speed = 5\n", "[speed]: expected a table, got 5"),
    ("[filter]\nalpha = nan\n", "[filter] alpha: must be a finite number, got nan"),
    ("[filter]\ngain = inf\n", "[filter] gain: must be a finite number"),
    ("[filter]\ngain = 1e300\n", "[filter] gain: 1e+300 is above the maximum"),
    ("[bus]\nbitrate = 9223372036854775807\n", "[bus] bitrate: 9223372036854775807 is above the maximum"),
    ("[bus]\nbitrate = 500000.0\n", "[bus] bitrate: expected an integer, got 500000.0"),
    ("[bus]\nfd = 'yes'\n", "[bus] fd: expected true/false, got 'yes'"),
    ("[bus]\nchannel = ''\n", "[bus] channel: must not be empty"),
    ("[output]\nperiod_ms = -10\n", "[output] period_ms: -10.0 is below the minimum 1"),
    ("[output]\nperiod_ms = 0\n", "[output] period_ms: 0.0 is below the minimum 1"),
    ("[output]\nperiod_ms = 1979-05-27\n", "[output] period_ms: expected a number, got datetime.date"),
    ("[output]\nframe_id = -1\n", "[output] frame_id: -1 is below the minimum 0"),
    ("[output]\nframe_id = 0x20000000\n", "[output] frame_id: 536870912 is above the maximum"),
    ("[speed]\nperiod_ms = -10\n", "[speed] period_ms: -10.0 is below the minimum 1.0"),
    ("[speed]\nperiod_ms = 0\n", "[speed] period_ms: 0.0 is below the minimum 1.0"),
    ("[accel]\ntimeout_periods = 1\n", "[accel] timeout_periods: 1.0 is below the minimum 2"),
    ("[speed]\nmessage = -1\nsignal = 'x'\n", "[speed] message: -1 is below the minimum 0"),
    ("[speed]\nmessage = 1.5\nsignal = 'x'\n", "[speed] message: expected a string or an integer, got 1.5"),
    ("[speed]\nmessage = ''\n", "[speed] message: missing required key"),
    ("[speed]\nmessage = 'M'\n", "[speed] signal: missing required key"),
    ("[speed]\nmessage = 'M'\nsignals = []\n", "[speed] signal: missing required key"),
    ("[speed]\nsignal = 'a'\nsignals = ['b']\n", "[speed]: give either 'signal' or 'signals', not both"),
    ("[speed]\nsignals = ['a', 3]\n", "[speed] signals[1]: expected a string, got 3"),
    ("[speed]\nsignal = 3\n", "[speed] signal: expected a string, got 3"),
    ("[speed]\nmin = 10\nmax = 5\n", "[speed] min: must be below max (10.0 >= 5.0)"),
    ("[speed]\nmin = 'low'\n", "[speed] min: expected a number, got 'low'"),
    ("[accel]\nscale = 0\n", "[accel] scale: must not be 0"),
    ("[accel]\nscale = nan\n", "[accel] scale: must be a finite number"),
    ("[accel]\nscale = 1e308\n", "[accel] scale: 1e+308 is above the maximum magnitude 1000000.0"),
    ("[speed]\nscale = -1e-7\n", "[speed] scale: -1e-07 is below the minimum magnitude 1e-06"),
    ("[speed]\nmax = 1e300\n", "[speed] max: 1e+300 is above the maximum 1000.0"),
    ("[accel]\nvalid = { signal = 'S', equals = 18446744073709551616 }\n", "[accel] valid equals: 1844674"),
    ("[output]\nvalid_sigma_deg = 0\n", "[output] valid_sigma_deg: 0.0 is below the minimum 0.02"),
    ("[filter]\ngain = 5e-324\n", "[filter] gain: 5e-324 is below the minimum 1e-06"),
    ("[accel]\nunit = 5\n", "[accel] unit: expected a string, got 5"),
    ("[accel]\nvalid = 3\n", "[accel] valid: expected a table, got 3"),
    ("[accel]\nvalid = { signal = 'S', eq = 1 }\n", "[accel] valid: unknown key 'eq'"),
    ("[accel]\nvalid = { equals = 1 }\n", "[accel] valid signal: missing required key"),
    ("[accel]\nvalid = { signal = 'S', equals = 'zero' }\n", "[accel] valid equals: expected an integer"),
    ("[accel]\ninvalid_values = 4095\n", "[accel] invalid_values: expected a list, got 4095"),
    ("[accel]\ninvalid_values = [1.5]\n", "[accel] invalid_values[0]: expected an integer, got 1.5"),
    ("[accel]\nsna = 1\n", "[accel] sna: expected true/false, got 1"),
    ("[filter]\nprofile = 'fast'\n", "[filter] profile: 'fast' is not one of paper, paper-fixed, default"),
    ("[filter]\nwindow = 10.5\n", "[filter] window: expected an integer, got 10.5"),
    ("[filter]\nperiod_s = -0.01\n", "[filter] period_s: -0.01 is below the minimum"),
    ("[calibration]\naccel_offset_mps2 = 100\n", "[calibration] accel_offset_mps2: 100.0 is above the max"),
    ("[calibration]\npitch_freq_hz = -1\n", "[calibration] pitch_freq_hz: -1.0 is below the minimum"),
    ("[dbc]\nfiles = 5\n", "[dbc] files: expected a list, got 5"),
    ("[dbc]\nfiles = [5]\n", "[dbc] files[0]: expected a string, got 5"),
    ("preset = 3\n", "preset: expected a string, got 3"),
    ("filter = [1, 2]\n", "[filter]: expected a table, got [1, 2]"),
])
def test_bad_values_give_one_line_error_naming_file_and_key(write_config: WriteConfig, text: str,
                                                            needle: str) -> None:
    path = write_config(text)
    msg = _error(path)
    assert msg.startswith(f"{path}: ")
    assert needle in msg


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    assert _error(tmp_path / "nope.toml") == f"{tmp_path / 'nope.toml'}: no such config file"
    assert "cannot read config file" in _error(tmp_path)  # a directory
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\x00\xff\xfe garbage")
    assert "invalid TOML" in _error(binary)


def test_cli_errors_name_the_command_line() -> None:
    msg = _error(None, overrides={"filter": {"profile": "turbo"}})
    assert msg.startswith("command line: [filter] profile:")
    msg = _error(None, overrides={"bogus": {"x": 1}})
    assert msg.startswith("command line: unknown table or key 'bogus'")


def test_preset_names_are_names_not_paths(write_config: WriteConfig) -> None:
    assert "unknown preset 'tesla'" in _error(None, preset="tesla")
    assert "known: " in _error(None, preset="tesla") and "hyundai" in _error(None, preset="tesla")
    assert "unknown preset '../presets/toyota'" in _error(None, preset="../presets/toyota")
    assert "unknown preset" in _error(write_config('preset = "/etc/passwd"\n'))
    with pytest.raises(ConfigError):
        load_preset("hyundai/../toyota")


def test_error_layer_is_named_even_when_merged_later(write_config: WriteConfig) -> None:
    # the file is valid on its own; the merge with the preset is not (min >= max): still names the file
    path = write_config("[accel]\nmin = 11.0\n")
    msg = _error(path, preset="hyundai", overrides=CAR_DBC)
    assert msg.startswith(f"{path}: [accel] min: must be below max")


def test_a_vehicle_preset_needs_the_vehicle_dbc(write_config: WriteConfig) -> None:
    msg = _error(None, preset="toyota")
    assert msg == ("command line: [dbc] files: preset 'toyota' needs the vehicle's DBC file (--dbc FILE, or "
                   "files = [...] under [dbc])")
    path = write_config('preset = "honda"\n')
    assert _error(path).startswith(f"{path}: [dbc] files: preset 'honda' needs the vehicle's DBC file")
    assert load_config(None, preset="example").dbc_files == load_config().dbc_files  # ours is shipped


# --- the numeric keys, their ranges and the values at the ranges' edges ------------------------------------

def _numeric_keys() -> list[tuple[tuple[str, ...], Any, dict[str, Any]]]:
    return [((table, *path), tp, dict(meta)) for table, cls in config_module._TABLES.items()
            for path, tp, meta in numeric_fields(cls)]


NUMERIC_KEYS = _numeric_keys()
RANGED = [(path, tp, meta["range"]) for path, tp, meta in NUMERIC_KEYS if "range" in meta]


def _is_int(tp: Any) -> bool:
    """An integer key (also the int member of ``str | int`` and the items of a list of integers)."""
    args = [a for a in typing.get_args(tp) if a is not type(None) and a is not ...]
    return tp is int or (int in args and float not in args) or any(_is_int(a) for a in args if a is not str)


def _inside(value: float, r: Range) -> bool:
    """The range, written out again here (not Range.error) to judge the values independently."""
    if r.magnitude:
        return value != 0 and r.lo <= abs(value) <= r.hi
    return r.lo <= value <= r.hi


def _edges(r: Range, integer: bool) -> list[float]:
    """Values just inside and just outside each bound (for a magnitude: of either sign, and 0); NaN and
    the infinities for a number."""
    if integer:
        lo, hi = int(r.lo), int(r.hi)
        return [lo - 1, lo, lo + 1, hi - 1, hi, hi + 1]

    def up(x: float) -> float:
        return math.nextafter(x, math.inf)

    def down(x: float) -> float:
        return math.nextafter(x, -math.inf)

    if r.magnitude:
        near = [r.lo, down(r.lo), up(r.lo), r.hi, down(r.hi), up(r.hi)]
        return [*near, *(-x for x in near), 0.0, -0.0, math.nan, math.inf, -math.inf]
    return [down(r.lo), r.lo, up(r.lo), down(r.hi), r.hi, up(r.hi), math.nan, math.inf, -math.inf]


_EDGE_CASES = [(path, tp, r, v) for path, tp, r in RANGED for v in _edges(r, _is_int(tp))]
_EDGE_FLOATS = sorted({float(v) for path, tp, _r, v in _EDGE_CASES if not _is_int(tp) and v == v})
_EDGE_INTS = sorted({int(v) for path, tp, _r, v in _EDGE_CASES if _is_int(tp)})


# --- fuzzing: random TOML documents never raise anything but a SlopeError with a one-line message --------

_KEYS = {
    "bus": ["interface", "channel", "fd", "bitrate"],
    "speed": ["message", "signal", "signals", "unit", "scale", "valid", "invalid_values", "sna", "min", "max",
              "period_ms", "timeout_periods"],
    "accel": ["message", "signal", "signals", "unit", "scale", "valid", "invalid_values", "sna", "min", "max",
              "period_ms", "timeout_periods"],
    "output": ["message", "frame_id", "period_ms", "valid_sigma_deg"],
    "filter": ["profile", "period_s", "alpha", "window", "gain", "speed_delay_s", "fixed_r_scale",
               "fixed_q_scale"],
    "calibration": ["accel_offset_mps2", "pitch_gain_rad_per_mps2", "pitch_freq_hz", "pitch_damping",
                    "accel_sign", "speed_scale", "accel_offset_sigma_mps2"],
    "dbc": ["files"],
}
_NAMES = ["WheelSpeeds", "Accelerometer", "VehicleSpeed", "LongAccel", "LongAccelValid", "WheelSpeedFL",
          "YawRate", "AccelCounter", "ROAD_SLOPE", "paper", "default", "km/h", "g", "% of g", "rpm", "", " ",
          "x\ny", "Ω", "hyundai"]
_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 0.01, -1.0, 1e4, 1e13]),
                    st.sampled_from(_EDGE_FLOATS), st.sampled_from(_EDGE_FLOATS))  # the ranges' edges
_ints = st.one_of(st.integers(min_value=-(2**63), max_value=2**63 - 1),
                  st.sampled_from([0, -1, 1, 0x130, 0x1A4, 0x7FF, 0x1FFFFFFF, 2**31]),
                  st.sampled_from(_EDGE_INTS))
_scalars = st.one_of(st.booleans(), _ints, _floats, st.sampled_from(_NAMES),
                     st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=8))
_values = st.recursive(_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(["signal", "equals", "x", "message"]), inner,
                                                 max_size=3)), max_leaves=8)


@st.composite
def _documents(draw: st.DrawFn) -> dict[str, Any]:
    doc: dict[str, Any] = {}
    tables = st.sampled_from([*_KEYS, *_KEYS, "bogus"])  # an unknown table now and then
    for table in draw(st.lists(tables, max_size=4, unique=True)):
        if draw(st.integers(0, 19)) == 0:
            doc[table] = draw(_scalars)  # a table that is not a table
            continue
        keys = _KEYS.get(table, ["x"]) * 3 + ["unknown_key"]
        chosen = draw(st.lists(st.sampled_from(keys), max_size=4, unique=True))
        doc[table] = {k: draw(_values) for k in chosen}
    if draw(st.integers(0, 19)) == 0:
        doc["preset"] = draw(st.one_of(st.sampled_from(["hyundai", "nope", "../x", ""]), _scalars))
    return doc


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"


def _toml(doc: dict[str, Any]) -> str:
    lines = [f"{k} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for table, body in doc.items():
        if isinstance(body, dict):
            lines.append(f"[{table}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


def _all_inside(cfg: Config) -> None:
    """Every numeric value of a config that loaded is finite and inside its key's range."""
    for path, _tp, r in RANGED:
        if path[0] == "dbc":
            continue
        node: Any = cfg
        for name in path:
            node = getattr(node, name, None)
        for value in node if isinstance(node, tuple) else () if node is None else (node,):
            if isinstance(value, str):  # a message given by name
                continue
            assert not isinstance(value, float) or math.isfinite(value), (path, value)
            assert _inside(value, r), (path, value)


def _must_be_one_line_slope_error(exc: BaseException) -> None:
    assert isinstance(exc, SlopeError), f"{type(exc).__name__}: {exc}"
    msg = str(exc)
    assert msg and "\n" not in msg and len(msg) < 2000, msg


@settings(derandomize=True, max_examples=400, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(doc=_documents(), garble=st.integers(0, 7), cut=st.integers(0, 10_000))
def test_fuzz_random_toml_never_escapes_as_anything_but_a_one_line_slope_error(
        tmp_path: Path, doc: dict[str, Any], garble: int, cut: int) -> None:
    text = _toml(doc)
    if garble == 0:
        text = text[: cut % (len(text) + 1)]  # a file cut short anywhere
    elif garble == 1:
        text = text.replace("=", "", 1)  # broken syntax
    path = tmp_path / "fuzz.toml"
    path.write_text(text, encoding="utf-8")
    try:
        cfg = load_config(path)
    except Exception as exc:  # the property: what escapes is a SlopeError with a one-line message
        _must_be_one_line_slope_error(exc)
        return
    assert isinstance(cfg.speed, InputConfig) and isinstance(cfg.accel, InputConfig)
    _all_inside(cfg)
    try:  # a config that loads must also resolve, or fail with a one-line user error (unit, signal, DBC)
        vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
        build_decoder(cfg, vehicle)
    except Exception as exc:
        _must_be_one_line_slope_error(exc)


@settings(derandomize=True, max_examples=200, deadline=None, database=None)
@given(overrides=st.dictionaries(st.sampled_from([*_KEYS, "bogus"]),
                                 st.dictionaries(st.sampled_from(["profile", "channel", "fd", "period_ms",
                                                                  "files", "message", "signal", "x", "scale",
                                                                  "valid_sigma_deg", "gain", "min"]),
                                                 _values, max_size=3), max_size=3))
def test_fuzz_cli_overrides(overrides: dict[str, dict[str, Any]]) -> None:
    try:
        cfg = load_config(None, overrides=overrides)
    except Exception as exc:
        _must_be_one_line_slope_error(exc)
        return
    _all_inside(cfg)


# --- how the file is read: nesting, byte order mark, encodings ------------------------------------------

NESTINGS: dict[str, Callable[[int], str]] = {  # a value nested ``d`` levels deep, in each form TOML allows
    "arrays": lambda d: "[dbc]\nfiles = " + "[" * d + "]" * d + "\n",
    "inline tables": lambda d: "[dbc]\nfiles = " + "{a = " * d + "1" + "}" * d + "\n",
    "mixed": lambda d: "[dbc]\nfiles = " + "[{a = " * (d // 2) + "1" + "}]" * (d // 2) + "\n",
    "dotted keys": lambda d: "[filter]\n" + ".".join(["k"] * d) + " = 1\n",
    "table headers": lambda d: "[" + ".".join(["filter", *["k"] * d]) + "]\nx = 1\n",
}


@pytest.mark.parametrize("depth", [2, 10, 40, 60, 70, 500, 5000, 20_000])
@pytest.mark.parametrize("form", NESTINGS)
def test_nesting_is_bounded_with_a_one_line_error(write_config: WriteConfig, form: str, depth: int) -> None:
    path = write_config(NESTINGS[form](depth))
    msg = _error(path)  # every one of these is wrong (a files entry is a string, filter has no key k)
    assert msg.startswith(f"{path}: ")
    assert ("nested deeper than 64 levels" in msg) == (depth > 64)  # (the file's table adds 1 or 2)


VALID = '[filter]\nprofile = "paper"\n# a comment: déclivité\n'


@pytest.mark.parametrize("prefix", [b"", b"\xef\xbb\xbf"])
@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_a_utf8_byte_order_mark_is_accepted(tmp_path: Path, prefix: bytes, newline: str) -> None:
    path = tmp_path / "bom.toml"
    path.write_bytes(prefix + VALID.replace("\n", newline).encode())
    assert load_config(path).filter.profile == "paper"


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le", "utf-32", "latin-1", "cp1252", "cp437"])
@pytest.mark.parametrize("bom", [b"", b"\xef\xbb\xbf"])
def test_other_encodings_are_a_config_error_naming_the_file(tmp_path: Path, encoding: str,
                                                            bom: bytes) -> None:
    path = tmp_path / f"{encoding}.toml"
    path.write_bytes(bom + VALID.encode(encoding))
    msg = _error(path)
    assert msg.startswith(f"{path}: invalid TOML")


@pytest.mark.parametrize("cut", [1, 2])
def test_a_cut_multibyte_character_is_not_utf8(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "cut.toml"
    path.write_bytes(b'[bus]\nchannel = "' + "€".encode()[:cut] + b'"\n')
    assert _error(path) == f"{path}: invalid TOML: not UTF-8 text (byte 17)"


# --- choices: every key with choices refuses everything else, of every TOML type, with exit 3 -------------


def _keys_with_choices() -> list[tuple[tuple[str, ...], tuple[Any, ...]]]:
    """(table path, key) and choices of every config key with ``choices``, nested tables included."""
    found: list[tuple[tuple[str, ...], tuple[Any, ...]]] = []

    def walk(cls: type, path: tuple[str, ...]) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            for sub in (tp, *typing.get_args(tp)):
                if isinstance(sub, type) and dataclasses.is_dataclass(sub):
                    walk(sub, (*path, f.name))
            if "choices" in f.metadata:
                found.append(((*path, f.name), tuple(f.metadata["choices"])))

    for table, cls in config_module._TABLES.items():
        walk(cls, (table,))
    return found


KEYS_WITH_CHOICES = _keys_with_choices()


def test_the_keys_with_choices_are_found() -> None:
    assert {path for path, _ in KEYS_WITH_CHOICES} == {("filter", "profile"), ("calibration", "accel_sign")}


def _accepted(value: Any, choices: tuple[Any, ...]) -> bool:
    """TOML's 1 is the number 1.0; true is not 1, and "1" is not 1."""
    return any(value == c and isinstance(value, bool) is isinstance(c, bool)
               and isinstance(value, str) is isinstance(c, str) for c in choices)


def _outside(choices: tuple[Any, ...]) -> list[Any]:
    """Values of every TOML scalar type that are not among ``choices``: near misses of each choice, the
    choice spelled as another type, and the usual suspects (0, tiny, huge, non-finite, empty)."""
    values: list[Any] = [0, 1, -1, 2, -2, 2**63 - 1, -(2**63), 0.0, -0.0, 0.5, -0.5, 1e-9, -1e-300, 1e308,
                         math.nan, math.inf, -math.inf, True, False, "", " ", "0", "x", "default "]
    for c in choices:
        if isinstance(c, str):
            values += [c.upper(), f" {c}", f"{c} ", c[:-1], c + c, len(c)]
        else:
            values += [math.nextafter(c, math.inf), math.nextafter(c, -math.inf), 2 * c, c / 2, int(c) + 1,
                       -int(c) * 3, str(c), format(c, "g"), c > 0]
    unique = {(type(v), repr(v)): v for v in values}  # 1, 1.0 and true are three cases
    return [v for v in unique.values() if not _accepted(v, choices)]


_CHOICE_CASES = [(path, choices, v) for path, choices in KEYS_WITH_CHOICES for v in _outside(choices)]


@pytest.mark.parametrize(("path", "choices", "value"), _CHOICE_CASES,
                         ids=[f"{'.'.join(p)}={v!r}" for p, _c, v in _CHOICE_CASES])
def test_a_value_outside_the_choices_is_exit_3_naming_key_and_choices(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], path: tuple[str, ...], choices: tuple[Any, ...],
        value: Any) -> None:
    from slope_daemon.cli import main

    table, *inner, key = path
    line = f"{'.'.join([*inner, key])} = {_toml_value(value)}"
    text = f"[{table}]\n{line}\n"
    parsed: Any = tomllib.loads(text)[table]
    for name in [*inner, key]:
        parsed = parsed[name]
    assert parsed == value or (value != value and parsed != parsed)  # the TOML says what we mean
    cfg = tmp_path / "car.toml"
    cfg.write_text(text, encoding="utf-8")
    log = tmp_path / "one.log"
    log.write_text("(0.000000) can0 123#00\n")
    assert main(["check", str(log), "--config", str(cfg)]) == 3
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("slope-daemon:")]
    shown = ", ".join(format(c, "g") if isinstance(c, float) else str(c) for c in choices)
    assert len(err) == 1 and f"car.toml: [{table}] {' '.join([*inner, key])}: " in err[0], err
    assert err[0].endswith(f"is not one of {shown}"), err


def test_accel_sign_takes_either_sign_as_integer_or_float(write_config: WriteConfig) -> None:
    for text, sign in (("1", 1.0), ("-1", -1.0), ("1.0", 1.0), ("-1.0", -1.0), ("-1e0", -1.0)):
        cfg = load_config(write_config(f"[calibration]\naccel_sign = {text}\n"))
        assert cfg.calibration.accel_sign == sign and isinstance(cfg.calibration.accel_sign, float)


def _around(edge: float) -> list[float]:
    return [math.nextafter(edge, -math.inf), edge, math.nextafter(edge, math.inf), edge * 0.5, edge * 2]


_PERIODS = sorted({*_around(config_module.MIN_INPUT_PERIOD_MS), *_around(config_module.MAX_INPUT_PERIOD_MS),
                   1e-300, 5e-324, 0.0, -5.0, 1e9, 1e308, 20.0})


@pytest.mark.parametrize("kind", ["speed", "accel"])
@pytest.mark.parametrize("period_ms", _PERIODS)
def test_input_period_is_a_physical_range(write_config: WriteConfig, kind: str, period_ms: float) -> None:
    path = write_config(f"[{kind}]\nperiod_ms = {period_ms!r}\n")
    if config_module.MIN_INPUT_PERIOD_MS <= period_ms <= config_module.MAX_INPUT_PERIOD_MS:
        assert getattr(load_config(path), kind).period_ms == period_ms
    else:
        msg = _error(path)
        assert f"[{kind}] period_ms: {period_ms!r} is " in msg
        assert ("below the minimum 1.0" if period_ms < 1 else "above the maximum 10000.0") in msg


@pytest.mark.parametrize("preset", [p for p in resources.preset_names() if p != "example"])
def test_an_input_is_blamed_on_the_highest_layer_that_set_it(write_config: WriteConfig, preset: str) -> None:
    """Messages about [speed]/[accel] name the layer that set the input: the preset when only the DBC comes
    from the command line (not ``<defaults>``), a file or the command line when they set a key of it."""
    dbc = {"dbc": {"files": [str(resources.dbc_path(resources.EXAMPLE_DBC))]}}
    cfg = load_config(None, preset=preset, overrides=dbc)
    assert (cfg.source_of("speed"), cfg.source_of("accel")) == (f"preset {preset}",) * 2
    with pytest.raises(SlopeError, match=rf"^preset {preset}: \[speed\] message"):  # not in the example DBC
        build_decoder(cfg, load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message]))
    path = write_config("[speed]\nunit = 'km/h'\n")
    cfg = load_config(path, preset=preset, overrides={**dbc, "accel": {"min": -20.0}})
    assert (cfg.source_of("speed"), cfg.source_of("accel")) == (str(path), "command line")
    assert load_config().source_of("speed") == "<defaults>"


@pytest.mark.parametrize("where", ["file", "cli"])
def test_a_dbc_path_through_a_symlink_loop_is_kept_for_the_dbc_reader(
        write_config: WriteConfig, tmp_path: Path, where: str) -> None:
    (tmp_path / "a.dbc").symlink_to("b.dbc")
    (tmp_path / "b.dbc").symlink_to("a.dbc")
    if where == "file":
        cfg = load_config(write_config("[dbc]\nfiles = ['a.dbc']\n"))
    else:
        cfg = load_config(overrides={"dbc": {"files": [str(tmp_path / "a.dbc")]}})
    assert cfg.dbc_files == (tmp_path / "a.dbc",)


# --- ranges: every numeric key has a physical range; values at its edges are accepted or refused ---------


def test_every_numeric_key_has_a_physical_range() -> None:
    """No numeric key (nested tables and lists included) without a range (or a list of choices)."""
    assert [path for path, _tp, meta in NUMERIC_KEYS if "range" not in meta and "choices" not in meta] == []
    found = {path for path, _tp, _r in RANGED}
    assert {("accel", "scale"), ("speed", "min"), ("accel", "valid", "equals"), ("speed", "invalid_values"),
            ("output", "valid_sigma_deg"), ("filter", "gain"), ("bus", "bitrate")} <= found
    assert len(found) >= 30
    for _path, _tp, r in RANGED:  # a scale between 1e-6 and 1e6 in magnitude, never 0
        assert r.lo <= r.hi and (not r.magnitude or r.lo > 0)


def _document(path: tuple[str, ...], value: float, tp: Any) -> str:
    """A config file setting ``path`` to ``value`` (with what the key needs beside it to load)."""
    table, *rest = path
    shown = _toml_value(value)
    if rest == ["valid", "equals"]:
        return f"[{table}]\nvalid = {{ signal = 'LongAccelValid', equals = {shown} }}\n"
    (key,) = rest
    if typing.get_origin(tp) is tuple:
        shown = f"[{shown}]"
    extra = {"message": "signal = 'LongAccel'\n", "min": "max = 1000.0\n", "max": "min = -1000.0\n"}
    return f"[{table}]\n{key} = {shown}\n" + (extra.get(key, "") if table in ("speed", "accel") else "")


def _read_back(cfg: Config, path: tuple[str, ...]) -> Any:
    node: Any = cfg
    for name in path:
        node = getattr(node, name)
    return node[0] if isinstance(node, tuple) else node


# a key of a profile's own tuning is tried with that profile, so that its value is used by the replay
_PROFILE_OF = {"period_s": "paper", "alpha": "paper", "window": "paper", "gain": "paper",
               "fixed_r_scale": "paper-fixed", "fixed_q_scale": "paper-fixed"}


@pytest.fixture(scope="module")
def short_drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 s of the simulator's demo drive as a candump log: what ``check`` replays with the edge values."""
    path = tmp_path_factory.mktemp("drive") / "short.log"
    write_candump(simulate("demo", 1).frames[:300], path, "can0")
    return path


@pytest.mark.parametrize(("path", "tp", "rng", "value"), _EDGE_CASES,
                         ids=[f"{'.'.join(p)}={v!r}" for p, _t, _r, v in _EDGE_CASES])
def test_a_range_edge_is_accepted_inside_and_refused_outside_with_exit_3(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], short_drive: Path, path: tuple[str, ...], tp: Any,
        rng: Range, value: float) -> None:
    """Each bound of every numeric key, just inside and just outside: outside (or NaN, or infinite) is one
    line naming the file and the key, exit 3, before anything runs; inside loads with the value unchanged,
    and ``check`` replays a drive with it through the daemon's pipeline without a bug (no traceback)."""
    from slope_daemon.cli import main

    text = _document(path, value, tp)
    table = path[0]
    if path[-1] in _PROFILE_OF:
        text = text.replace(f"[{table}]\n", f"[{table}]\nprofile = '{_PROFILE_OF[path[-1]]}'\n", 1)
    cfg_path = tmp_path / "car.toml"
    cfg_path.write_text(text, encoding="utf-8")
    key = " ".join(path[1:])
    paired = {"min": value >= 1000.0, "max": value <= -1000.0}.get(path[-1], False) and table != "output"
    code = main(["check", str(short_drive), "--config", str(cfg_path)])
    err = capsys.readouterr().err
    assert "Traceback" not in err and code != 1, err
    if not _inside(value, rng) or value != value:
        lines = [ln for ln in err.splitlines() if ln.startswith("slope-daemon:")]
        assert code == 3 and len(lines) == 1, err
        assert lines[0].startswith(f"slope-daemon: {cfg_path}: [{table}] {key}"), lines
    elif paired:  # inside, but not below the max that makes the file load (or above the min)
        assert code == 3 and "min: must be below max" in err, err
    else:
        assert _read_back(load_config(cfg_path), path) == value
        assert code == 0 or code in EXIT_CODES.values(), err  # e.g. 5: frame id 0 is not in the DBC

