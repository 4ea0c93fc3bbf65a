"""The calibrated config as TOML: the whole effective configuration with the fitted [calibration] table,
in a form :func:`slope_daemon.config.load_config` reads back (no TOML writer in the standard library)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from slope_daemon import resources
from slope_daemon.config import CalibrationConfig, Config, ValidRule


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(int(value))
    if isinstance(value, float):
        return repr(float(value))
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {value!r}")


def _table(obj: Any) -> dict[str, Any]:
    """A config dataclass as a TOML table: None left out, ``signal``/``signals`` whichever is in use."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if value is None or (f.name == "signals" and not value):
            continue
        if f.name == "signal" and obj.signals:
            continue
        out[f.name] = dataclasses.asdict(value) if isinstance(value, ValidRule) else value
    return out


def uses_shipped_dbc(cfg: Config) -> bool:
    """Whether ``cfg`` decodes with the built-in default, the shipped example vehicle DBC alone (what
    :func:`load_config` gives when no file or command line names DBC files)."""
    if len(cfg.dbc_files) != 1 or cfg.dbc_files[0].name != resources.EXAMPLE_DBC:
        return False
    try:
        shipped = resources.dbc_path(resources.EXAMPLE_DBC)
    except FileNotFoundError:  # not installed: a file of that name is the user's own
        return False
    return cfg.dbc_files[0].resolve() == shipped.resolve()


def config_toml(cfg: Config, calibration: CalibrationConfig, header: str = "") -> str:
    """The whole effective configuration ``cfg`` (every key explicit, DBC paths absolute) with
    ``calibration`` as its [calibration] table, as TOML text that :func:`load_config` reads back.

    No [dbc] table when ``cfg`` uses the shipped default DBC: its installed path is no part of the car's
    configuration (it changes with the installation), and the written config loads the same DBC without it."""
    tables: dict[str, dict[str, Any]] = {
        "bus": _table(cfg.bus), "speed": _table(cfg.speed), "accel": _table(cfg.accel),
        "output": _table(cfg.output), "filter": _table(cfg.filter), "calibration": _table(calibration)}
    if not uses_shipped_dbc(cfg):
        tables["dbc"] = {"files": [str(p.resolve()) for p in cfg.dbc_files]}
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    for name, table in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"
