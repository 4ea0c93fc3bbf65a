"""config.py: validated TOML layers (CLI > file > preset > default), one-line errors naming file and key."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slope_daemon import resources
from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.decode import build_decoder
from slope_daemon.config import PROFILES, Config, InputConfig, ValidRule, load_config, load_preset
from slope_daemon.errors import ConfigError, SlopeError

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
    table = {"speed": {"signal": "WHL_SPD_RL"}, **CAR_DBC}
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
    ("[speed]\nperiod_ms = -10\n", "[speed] period_ms: must be greater than 0, got -10.0"),
    ("[speed]\nperiod_ms = 0\n", "[speed] period_ms: must be greater than 0"),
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


# --- fuzzing: random TOML documents never raise anything but a SlopeError with a one-line message --------

_KEYS = {
    "bus": ["interface", "channel", "fd", "bitrate"],
    "speed": ["message", "signal", "signals", "unit", "scale", "valid", "invalid_values", "sna", "min", "max",
              "period_ms", "timeout_periods"],
    "accel": ["message", "signal", "signals", "unit", "scale", "valid", "invalid_values", "sna", "min", "max",
              "period_ms", "timeout_periods"],
    "output": ["message", "frame_id", "period_ms"],
    "filter": ["profile", "period_s", "alpha", "window", "gain"],
    "calibration": ["accel_offset_mps2", "pitch_gain_rad_per_mps2", "pitch_freq_hz", "pitch_damping"],
    "dbc": ["files"],
}
_NAMES = ["WheelSpeeds", "Accelerometer", "VehicleSpeed", "LongAccel", "LongAccelValid", "WheelSpeedFL",
          "YawRate", "AccelCounter", "ROAD_SLOPE", "paper", "default", "km/h", "g", "% of g", "rpm", "", " ",
          "x\ny", "Ω", "hyundai"]
_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 0.01, -1.0, 1e4, 1e13]))
_ints = st.one_of(st.integers(min_value=-(2**63), max_value=2**63 - 1),
                  st.sampled_from([0, -1, 1, 0x130, 0x1A4, 0x7FF, 0x1FFFFFFF, 2**31]))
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
    try:  # a config that loads must also resolve, or fail with a one-line user error (unit, signal, DBC)
        vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
        build_decoder(cfg, vehicle)
    except Exception as exc:
        _must_be_one_line_slope_error(exc)


@settings(derandomize=True, max_examples=200, deadline=None, database=None)
@given(overrides=st.dictionaries(st.sampled_from([*_KEYS, "bogus"]),
                                 st.dictionaries(st.sampled_from(["profile", "channel", "fd", "period_ms",
                                                                  "files", "message", "signal", "x"]),
                                                 _values, max_size=3), max_size=3))
def test_fuzz_cli_overrides(overrides: dict[str, dict[str, Any]]) -> None:
    try:
        load_config(None, overrides=overrides)
    except Exception as exc:
        _must_be_one_line_slope_error(exc)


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
