"""Configuration: TOML -> frozen dataclasses, validated once at load.

Layers, lowest first: built-in defaults (the example vehicle of ``dbc/example_vehicle.dbc``), a vehicle
preset (``--preset`` or ``preset = "..."`` in the file), the config file, the command line. A higher layer
wins key by key (CLI > file > preset > default), tables merging recursively, with three exceptions, all in
the input tables ``[speed]`` and ``[accel]``, whose keys name signals of one message and only make sense
together:

- a preset's ``[speed]`` or ``[accel]`` replaces the defaults' table whole (the example vehicle's
  ``valid`` flag, limits and signals are not carried over to the preset's car);
- a file or command-line table that sets ``message`` keeps only ``min`` and ``max`` of that input from
  the layers below (their signals, validity flag, scale, offset and unit belong to another message);
- a file or command-line table that sets ``signal`` or ``signals`` (and no ``message``) drops both from the
  layers below, since an input has one or the other.

Relative DBC paths resolve against the directory of the file that names them (the working directory for
the command line's). Every layer is validated on its own, so an error names the file (or
``command line``) and the key it came from.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from slope_daemon import resources
from slope_daemon.errors import ConfigError
from slope_daemon.files import read_regular
from slope_daemon.schema import between, build, magnitude, merge

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

PROFILES = ("paper", "paper-fixed", "default", "plain-kf")  # plain-kf: a comparison baseline only
MAX_TOML_DEPTH = 64  # tables and arrays nested deeper are refused (ours nest 3 deep)
_BOM = b"\xef\xbb\xbf"
# the physical range of an input message's period: a configured period_ms, and the DBC cycle times that
# canio.dbc accepts (outside it a cycle time is ignored and the period learned from the traffic)
MIN_INPUT_PERIOD_MS = 1.0
MAX_INPUT_PERIOD_MS = 10_000.0
# Every numeric key has a physical range (schema.between / schema.magnitude in its field's metadata; a test
# checks that none lacks one); the ranges shared by several keys:
MAX_FRAME_ID = 0x1FFFFFFF  # a 29-bit extended CAN identifier
RAW_RANGE = (-(2**63), 2**64 - 1)  # a signal's raw value: at most 64 bits, signed or unsigned
MAX_INPUT_LIMIT_SI = 1000.0  # plausibility limits: 3600 km/h, 100 g; beyond any road vehicle's sensor
PAPER_SCALE = (1e-6, 1e9)  # the paper's dimensionless p and R/Q multipliers (tune's grid: 0.01 .. 1e6)
# [filter] speed_delay_s: from an accelerometer 0.1 s later than the speed to a speed 0.5 s late, s
SPEED_DELAY_MIN_S, SPEED_DELAY_MAX_S = -0.1, 0.5


@dataclass(frozen=True)
class BusConfig:
    interface: str = field(default="socketcan", metadata={"nonempty": True})  # python-can interface type
    channel: str = field(default="can0", metadata={"nonempty": True})  # --iface overrides
    fd: bool = False  # CAN FD frames expected on the inputs
    bitrate: int | None = field(default=None, metadata=between(10_000, 8_000_000))  # bit/s


@dataclass(frozen=True)
class ValidRule:
    """A sample is valid only when ``signal`` (same message) decodes to ``equals`` (raw value)."""

    signal: str = field(default="", metadata={"nonempty": True})
    equals: int = field(default=0, metadata=between(*RAW_RANGE))


@dataclass(frozen=True)
class InputConfig:
    message: str | int = field(default="", metadata=between(0, MAX_FRAME_ID))  # DBC name, or frame id
    signal: str | None = None  # one signal ...
    signals: tuple[str, ...] = ()  # ... or several, averaged (e.g. four wheel speeds)
    unit: str | None = None  # overrides the DBC unit string
    scale: float = field(default=1.0, metadata=magnitude(1e-6, 1e6))  # after unit conversion (-1: sign)
    valid: ValidRule | None = None
    invalid_values: tuple[int, ...] = field(default=(), metadata=between(*RAW_RANGE))  # "not available"
    sna: bool = True  # raw all-bits-set (unsigned) / extreme raw values (signed) mean "not available"
    # physical plausibility limits in SI units (m/s or m/s^2)
    min: float | None = field(default=None, metadata=between(-MAX_INPUT_LIMIT_SI, MAX_INPUT_LIMIT_SI))
    max: float | None = field(default=None, metadata=between(-MAX_INPUT_LIMIT_SI, MAX_INPUT_LIMIT_SI))
    period_ms: float | None = field(default=None, metadata=between(MIN_INPUT_PERIOD_MS,
                                                                   MAX_INPUT_PERIOD_MS))  # expected
    timeout_periods: float = field(default=10.0, metadata=between(2, 1000))

    @property
    def signal_names(self) -> tuple[str, ...]:
        return self.signals if self.signals else ((self.signal,) if self.signal else ())


@dataclass(frozen=True)
class OutputConfig:
    message: str = field(default="ROAD_SLOPE", metadata={"nonempty": True})  # in dbc/slope_daemon.dbc
    frame_id: int | None = field(default=None, metadata=between(0, MAX_FRAME_ID))  # overrides the DBC
    period_ms: float = field(default=10.0, metadata=between(1, 1000))
    # the output counts as failing after this long without one successful send, s (service/txhealth.py)
    tx_fail_s: float = field(default=1.0, metadata=between(0.05, 3600.0))
    # above this sigma a converged estimate is DEGRADED "uncertain" (pipeline.core); from one step of
    # SlopeSigma (0.02 deg) to 90 deg (the sigma is clamped at 57.3 deg, so 60 or more never applies)
    valid_sigma_deg: float = field(default=1.0, metadata=between(0.02, 90.0))


@dataclass(frozen=True)
class FilterConfig:
    profile: str = field(default="default", metadata={"choices": PROFILES})  # plain-kf: baseline only
    period_s: float = field(default=0.01, metadata=between(1e-4, 1.0))  # the paper's fixed T
    alpha: float = field(default=0.2, metadata=between(1e-6, 1.0))  # paper eq. 5 low-pass
    window: int = field(default=100, metadata=between(2, 100_000))  # paper eq. 8 N, samples
    gain: float = field(default=1e4, metadata=between(*PAPER_SCALE))  # paper eq. 9 p
    # default profile: how much the speed signal lags the accelerometer, s (negative: the accelerometer is
    # the later one, e.g. filtered in its ECU)
    speed_delay_s: float = field(default=0.0, metadata=between(SPEED_DELAY_MIN_S, SPEED_DELAY_MAX_S))
    # paper-fixed profile: R = fixed_r_scale * R1 (the paper's R1 of eq. 7), Q = fixed_q_scale * I
    fixed_r_scale: float = field(default=1e4, metadata=between(*PAPER_SCALE))  # 1e4: R3
    fixed_q_scale: float = field(default=1.0, metadata=between(*PAPER_SCALE))  # 1: Q2 = I
    # default profile feature switches (True = on; the ablation benchmark turns them off one at a time)
    pitch_compensation: bool = True  # subtract the calibrated body pitch (suspension model) from the accel
    dropout_handling: bool = True  # a speed reading of 0 bounds the speed to [0, dropout], not v = 0
    bump_rejection: bool = True  # chi-square gate on the accel innovation + de-weighting while the body rings
    standstill_mode: bool = True  # zero speed/acceleration pseudo-measurements while stopped and quiet
    # off by default: measured on the real drives (see README "Real drives"), both hurt there
    grade_change_detector: bool = False  # CUSUM on the speed innovations inflates P on a grade change
    slope_rate_state: bool = False  # slope-rate state c = ds/dt (off: the slope is a random walk)
    vibration_noise: bool = True  # accelerometer R measured on line from the vibration (off: fixed R)


@dataclass(frozen=True)
class CalibrationConfig:
    accel_offset_mps2: float = field(default=0.0, metadata=between(-5.0, 5.0))  # mounting offset
    # body pitch per m/s^2 of acceleration (nose up when accelerating). Uncalibrated: a typical car's, 0.26
    # deg per m/s^2 (a passenger car squats/dives 1.5-4 deg per g; the real KITTI car measured 0.21-0.43 on
    # nine drives, the RAV4 is better with it too): closer to any car than 0, which is the extreme
    pitch_gain_rad_per_mps2: float = field(default=0.0045, metadata=between(-0.1, 0.1))
    pitch_freq_hz: float = field(default=0.0, metadata=between(0.0, 20.0))  # 0 = static pitch
    pitch_damping: float = field(default=0.0, metadata=between(0.0, 5.0))
    accel_sign: float = field(default=1.0, metadata={"choices": (1.0, -1.0)})  # -1: sensor mounted reversed
    speed_scale: float = field(default=1.0, metadata=between(0.8, 1.2))  # true/reported speed (tyres)
    # 1-sigma uncertainty of accel_offset_mps2, m/s^2: enters the reported sigma (0.1 = uncalibrated car:
    # mounting within +-1 deg, uniform, is 0.58 deg = 0.1 m/s^2; the real KITTI car's mean error was -0.4 to
    # -1.0 deg from drive to drive, load and fuel included; a calibration writes its own fit uncertainty)
    accel_offset_sigma_mps2: float = field(default=0.1, metadata=between(0.0, 5.0))


@dataclass(frozen=True)
class DbcConfig:
    files: tuple[str, ...] = ()  # vehicle DBC files; our output DBC is always loaded too


@dataclass(frozen=True)
class Config:
    bus: BusConfig
    speed: InputConfig
    accel: InputConfig
    output: OutputConfig
    filter: FilterConfig
    calibration: CalibrationConfig
    dbc_files: tuple[Path, ...]  # resolved; the shipped example DBC when none is configured
    source: str = "<defaults>"  # the config file, for messages
    preset: str | None = None
    input_sources: tuple[tuple[str, str], ...] = ()  # (input table, the highest layer that set a key of it)

    def source_of(self, table: str) -> str:
        """The highest layer (config file, ``preset NAME``, ``command line``, ``<defaults>``) that set a key
        of input ``table`` (``speed`` or ``accel``), for messages about the input."""
        return dict(self.input_sources).get(table, self.source)


_TABLES: dict[str, type] = {
    "bus": BusConfig, "speed": InputConfig, "accel": InputConfig, "output": OutputConfig,
    "filter": FilterConfig, "calibration": CalibrationConfig, "dbc": DbcConfig,
}
_TOP_KEYS = (*_TABLES, "preset")

DEFAULTS: dict[str, Any] = {
    "speed": {"message": "WheelSpeeds", "signal": "VehicleSpeed", "min": -30.0, "max": 120.0},
    "accel": {"message": "Accelerometer", "signal": "LongAccel", "min": -25.0, "max": 25.0,
              "valid": {"signal": "LongAccelValid", "equals": 1}},
}


def _read_toml(path: Path, name: str) -> dict[str, Any]:
    data = read_regular(path, "config file", ConfigError)
    if data.startswith(_BOM):  # the commonest editor artefact: accepted, not "Invalid statement"
        data = data[len(_BOM):]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{name}: invalid TOML: not UTF-8 text (byte {exc.start})") from exc
    try:
        doc: dict[str, Any] = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{name}: invalid TOML: {exc}") from exc
    except RecursionError as exc:  # tomllib parses nested arrays and inline tables recursively
        raise ConfigError(f"{name}: invalid TOML: nested deeper than {MAX_TOML_DEPTH} levels") from exc
    if _depth(doc) > MAX_TOML_DEPTH:
        raise ConfigError(f"{name}: invalid TOML: nested deeper than {MAX_TOML_DEPTH} levels")
    return doc


def _depth(doc: dict[str, Any]) -> int:
    """How deep tables and arrays nest in ``doc`` (1: a flat table), without recursion."""
    deepest = 0
    stack: list[tuple[object, int]] = [(doc, 1)]
    while stack:
        node, level = stack.pop()
        deepest = max(deepest, level)
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        stack.extend((child, level + 1) for child in children if isinstance(child, (dict, list)))
    return deepest


def _check_layer(doc: Mapping[str, Any], name: str) -> None:
    """Validate one layer on its own so that errors name the layer's file."""
    for key in doc:
        if key not in _TOP_KEYS:
            raise ConfigError(f"{name}: unknown table or key {key!r} (known: {', '.join(_TOP_KEYS)})")
    if "preset" in doc and not isinstance(doc["preset"], str):
        raise ConfigError(f"{name}: preset: expected a string, got {doc['preset']!r}")
    for table, cls in _TABLES.items():
        if table in doc:
            build(cls, doc[table], f"{name}: [{table}]")
            if table in ("speed", "accel"):
                _check_input(doc[table], f"{name}: [{table}]")


def _check_input(table: Mapping[str, Any], where: str) -> None:
    if "signal" in table and "signals" in table:
        raise ConfigError(f"{where}: give either 'signal' or 'signals', not both")
    if "valid" in table and "signal" not in table["valid"]:
        raise ConfigError(f"{where} valid signal: missing required key")


def _resolve_dbc_paths(doc: dict[str, Any], base: Path) -> None:
    files = doc.get("dbc", {}).get("files")
    if isinstance(files, str):
        files = [files]
    if isinstance(files, list):
        doc["dbc"] = dict(doc["dbc"], files=[str(_absolute(base / f)) if isinstance(f, str) else f
                                             for f in files])


def _absolute(path: Path) -> Path:
    """``path`` resolved; only made absolute when it cannot be (a symlink loop), so that reading the DBC
    reports the problem with the file's name."""
    try:
        return path.resolve()
    except (RuntimeError, OSError):  # Python 3.11 raises RuntimeError for a loop, 3.13 OSError (ELOOP)
        return path.absolute()


def load_preset(name: str) -> dict[str, Any]:
    path = resources.preset_dir() / f"{name}.toml"
    if name not in resources.preset_names() or not path.is_file():  # a name, never a path
        known = ", ".join(resources.preset_names()) or "none"
        raise ConfigError(f"--preset: unknown preset {name!r} (known: {known})")
    doc = _read_toml(path, f"preset {name}")
    _check_layer(doc, f"preset {name}")
    return doc


def load_config(path: Path | None = None, *, preset: str | None = None,
                overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Config:
    """Load and validate the configuration (CLI ``overrides`` > ``path`` > preset > defaults)."""
    file_doc: dict[str, Any] = {}
    source = "<defaults>"
    if path is not None:
        source = str(path)
        file_doc = _read_toml(path, source)
        _check_layer(file_doc, source)
        _resolve_dbc_paths(file_doc, _absolute(path).parent)
    cli_doc: dict[str, Any] = {k: dict(v) for k, v in (overrides or {}).items() if v}
    _check_layer(cli_doc, "command line")
    _resolve_dbc_paths(cli_doc, Path.cwd())

    preset_name = preset or file_doc.get("preset")
    doc: dict[str, Any] = merge({}, DEFAULTS)
    origin = {"speed": "<defaults>", "accel": "<defaults>"}  # the highest layer that set a key of the input
    if preset_name:
        preset_doc = load_preset(preset_name)
        if "speed" in preset_doc or "accel" in preset_doc:  # a preset replaces the example inputs whole
            doc = {k: v for k, v in doc.items() if k not in preset_doc}
        doc = merge(doc, preset_doc)
        origin.update({kind: f"preset {preset_name}" for kind in origin if kind in preset_doc})
    for layer, layer_name in ((file_doc, source), (cli_doc, "command line")):
        for kind in ("speed", "accel"):  # a new input message drops the lower layer's signal choice
            if layer.get(kind):
                origin[kind] = layer_name
            if kind in layer and "message" in layer[kind] and kind in doc:
                doc[kind] = {k: v for k, v in doc[kind].items() if k in ("min", "max")}
            elif kind in layer and kind in doc and ("signal" in layer[kind] or "signals" in layer[kind]):
                doc[kind] = {k: v for k, v in doc[kind].items() if k not in ("signal", "signals")}
        doc = merge(doc, layer)
    doc.pop("preset", None)
    return _finish(doc, source, preset_name, tuple(origin.items()))


def _finish(doc: Mapping[str, Any], source: str, preset: str | None,
            input_sources: tuple[tuple[str, str], ...]) -> Config:
    tables: dict[str, Any] = {name: build(cls, doc.get(name, {}), f"{source}: [{name}]")
                              for name, cls in _TABLES.items()}
    for kind in ("speed", "accel"):
        inp: InputConfig = tables[kind]
        where = dict(input_sources).get(kind, source)
        if inp.message == "":
            raise ConfigError(f"{where}: [{kind}] message: missing required key")
        if not inp.signal_names:
            raise ConfigError(f"{where}: [{kind}] signal: missing required key ('signal' or 'signals')")
        if inp.min is not None and inp.max is not None and inp.min >= inp.max:
            raise ConfigError(f"{source}: [{kind}] min: must be below max ({inp.min} >= {inp.max})")
    cal: CalibrationConfig = tables["calibration"]
    dbc: DbcConfig = tables["dbc"]
    if preset and preset != "example" and not dbc.files:  # else: "SPEED is not in example_vehicle.dbc"
        where = "command line" if source == "<defaults>" else source
        raise ConfigError(f"{where}: [dbc] files: preset {preset!r} needs the vehicle's DBC file "
                          "(--dbc FILE, or files = [...] under [dbc])")
    files = tuple(Path(f) for f in dbc.files) or (resources.dbc_path(resources.EXAMPLE_DBC),)
    return Config(bus=tables["bus"], speed=tables["speed"], accel=tables["accel"], output=tables["output"],
                  filter=tables["filter"], calibration=cal, dbc_files=files, source=source, preset=preset,
                  input_sources=input_sources)
