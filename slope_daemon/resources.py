"""Files shipped inside the package: our DBC files and the vehicle presets.

An installed wheel carries the top-level ``dbc/`` folder as ``slope_daemon/dbc`` (hatchling force-include);
a source checkout (editable install, tests from the tree) finds it beside the package instead.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def dbc_path(name: str) -> Path:
    """Path of a DBC file we ship (``slope_daemon.dbc``, ``example_vehicle.dbc``)."""
    for folder in (Path(str(resources.files("slope_daemon"))) / "dbc", _PACKAGE_DIR.parent / "dbc"):
        candidate = folder / name
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"shipped DBC {name!r} is missing from the installation")


OUTPUT_DBC = "slope_daemon.dbc"
EXAMPLE_DBC = "example_vehicle.dbc"


def preset_dir() -> Path:
    """Folder of the vehicle presets (``<name>.toml``)."""
    return _PACKAGE_DIR / "presets"


def preset_names() -> list[str]:
    return sorted(p.stem for p in preset_dir().glob("*.toml"))
