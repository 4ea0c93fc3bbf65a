"""The real-drive benchmark's manifest: a TOML list of recorded drives with their configs and references.

::

    data_dir = "../../../../shared/data/real"   # optional: the base of log, table and reference paths
                                              # (relative to the manifest; default: the manifest's folder)
    [[drive]]
    name = "rav4-seg40"                       # unique; letters, digits, . _ -
    group = "rav4"                            # drives pooled together (default "all")
    log = "comma2k19_rav4/DERIVED_...candump.log"   # a CAN log (any format replay reads), or
    # table = "kitti/DERIVED_..._oxts.csv"    # a recorded signal table, encoded as CAN frames in memory,
    # format = "kitti-oxts"                   # with its format (tools/signaltable.py)
    config = "rav4.toml"                      # the config to replay it with (relative to the manifest)
    dbc = ["vehicle.dbc"]                     # optional: replaces the config's [dbc] files (ditto)
    channel = "can0"                          # optional: the log's channel to read (default: the config's)
    reference = "comma2k19_rav4/..._reference_10hz.csv"  # t (log clock), slope_deg or *_grade_pct, NaN =
                                              # unknown; a table's own reference when left out
    masks = [[70.0, 135.0]]                   # optional: time ranges (s, log clock) left out of the reference
    pooled = false                            # optional: shown per drive, left out of the pooled rows
    plot = true                               # optional: the drive `benchmark --real --plot` draws
    note = "why it is not pooled"             # optional: printed under the table

``slope-daemon batch MANIFEST`` reads the same format with ``batch=True``: there ``reference`` is optional
for a log too, ``config`` may be left out (the command line's ``--config``/``--preset``/``--dbc`` then),
and a log, table, reference, config or DBC file that is missing is not refused here but is that drive's
own error in the batch summary (a batch of a thousand drives does not stop for one that moved).

Every problem is one line naming the manifest and the drive and key: a manifest that is missing or not
valid TOML, an unknown or missing key, a wrong type, a bad mask (exit 3, :class:`ConfigError`); a log,
table or reference that is not a file (exit 9, :class:`LogError`); a config that is not a file (exit 3),
a DBC that is not a file (exit 4, :class:`DbcError`).
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from slope_daemon.config import Config, load_config
from slope_daemon.errors import ConfigError, DbcError, LogError, SlopeError
from slope_daemon.files import read_regular
from slope_daemon.tools.signaltable import FORMATS, Mask

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

TOP_KEYS = ("data_dir", "drive")
DRIVE_KEYS = ("name", "group", "log", "table", "format", "config", "dbc", "channel", "reference", "masks",
              "pooled", "plot", "note")
_NAME = re.compile(r"(?!\.+$)[A-Za-z0-9._-]{1,64}")  # not only dots (".", "..": folders)


@dataclass(frozen=True)
class DriveSpec:
    """One drive of a manifest, its paths resolved and checked to be files."""

    name: str
    config: Path | None  # None: the built-in defaults (and ``preset``)
    log: Path | None = None
    table: Path | None = None
    format: str | None = None
    reference: Path | None = None  # None: the table's own reference
    dbc: tuple[Path, ...] = ()
    channel: str | None = None
    masks: tuple[Mask, ...] = ()
    group: str = "all"
    pooled: bool = True
    plot: bool = False
    note: str = ""
    preset: str | None = None  # batch: the command line's --preset, for a drive without a config

    def load_config(self, profile: str | None, filter_overrides: Mapping[str, Any] | None = None,
                    calibration_overrides: Mapping[str, Any] | None = None) -> Config:
        """The drive's config with the estimator ``profile`` (None: the config's own) and the manifest's
        DBC files, if any, and other ``[filter]``/``[calibration]`` keys on the command line's layer (the
        real-drive ablation)."""
        filters = {**({"profile": profile} if profile is not None else {}), **(filter_overrides or {})}
        overrides: dict[str, dict[str, Any]] = {"filter": filters}
        if calibration_overrides:
            overrides["calibration"] = dict(calibration_overrides)
        if self.dbc:
            overrides["dbc"] = {"files": [str(p) for p in self.dbc]}
        return load_config(self.config, preset=self.preset, overrides=overrides)

    def channel_of(self, cfg: Config) -> str:
        return self.channel if self.channel is not None else cfg.bus.channel


@dataclass(frozen=True)
class Manifest:
    path: Path
    drives: tuple[DriveSpec, ...]

    def select(self, names: tuple[str, ...]) -> Manifest:
        """Only the drives named (in the manifest's order); an unknown name is a ConfigError."""
        known = {d.name for d in self.drives}
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ConfigError(f"{self.path}: no drive named {', '.join(map(repr, unknown))} (has: "
                              f"{', '.join(sorted(known))})")
        return Manifest(self.path, tuple(d for d in self.drives if d.name in names))


def _read(path: Path) -> dict[str, Any]:
    data = read_regular(path, "manifest", ConfigError)
    try:
        doc: dict[str, Any] = tomllib.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError) as exc:
        raise ConfigError(f"{path}: invalid TOML: {str(exc).splitlines()[0] if str(exc) else exc!r}") from exc
    return doc


def _typed(value: object, kind: type | tuple[type, ...], where: str, what: str) -> Any:
    if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        raise ConfigError(f"{where}: expected {what}, got {value!r}")
    return value


def _file(base: Path, value: object, where: str, error: type[SlopeError], check: bool = True) -> Path:
    text: str = _typed(value, str, where, "a path (a string)")
    path = base / text
    if not text or (check and not path.is_file()):
        raise error(f"{where}: {path}: no such file")
    return path


def _masks(value: object, where: str) -> tuple[Mask, ...]:
    out = []
    for i, item in enumerate(_typed(value, list, where, "a list of [t0, t1] pairs"), start=1):
        ok = (isinstance(item, list) and len(item) == 2
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in item))
        if not ok or not (math.isfinite(item[0]) and math.isfinite(item[1]) and item[0] <= item[1]):
            raise ConfigError(f"{where}: entry {i}: expected [t0, t1] in s with t0 <= t1, got {item!r}")
        out.append((float(item[0]), float(item[1])))
    return tuple(out)


def _drive(doc: object, i: int, path: Path, data: Path, batch: bool = False) -> DriveSpec:
    where = f"{path}: drive[{i}]"
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: expected a table ([[drive]]), got {doc!r}")
    if "name" not in doc:
        raise ConfigError(f"{where}: name: missing required key")
    name = _typed(doc["name"], str, f"{where}: name", "a name (a string)")
    if not _NAME.fullmatch(name):
        raise ConfigError(f"{where}: name: {name!r}: 1-64 letters, digits, '.', '_' or '-', not only dots")
    where = f"{path}: drive {name!r}"
    for key in doc:
        if key not in DRIVE_KEYS:
            raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(DRIVE_KEYS)})")
    if "config" not in doc and not batch:
        raise ConfigError(f"{where}: config: missing required key")
    if ("log" in doc) == ("table" in doc):
        raise ConfigError(f"{where}: log: give either 'log' (a CAN log) or 'table' (a recorded table)")
    if "table" in doc and "format" not in doc:
        raise ConfigError(f"{where}: format: missing required key with 'table' (known: {', '.join(FORMATS)})")
    if "log" in doc and "format" in doc:
        raise ConfigError(f"{where}: format: only with 'table' (a log's format is read from the file)")
    if "log" in doc and "reference" not in doc and not batch:
        raise ConfigError(f"{where}: reference: missing required key (a log has no reference of its own)")
    fmt = doc.get("format")
    if fmt is not None and _typed(fmt, str, f"{where}: format", "a string") not in FORMATS:
        raise ConfigError(f"{where}: format: unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    dbc = doc.get("dbc", [])
    dbc_list = [dbc] if isinstance(dbc, str) else _typed(dbc, list, f"{where}: dbc", "a list of paths")
    channel = doc.get("channel")
    check = not batch
    return DriveSpec(
        name=name,
        config=(_file(path.parent, doc["config"], f"{where}: config", ConfigError, check) if "config" in doc
                else None),
        log=_file(data, doc["log"], f"{where}: log", LogError, check) if "log" in doc else None,
        table=_file(data, doc["table"], f"{where}: table", LogError, check) if "table" in doc else None,
        format=fmt,
        reference=(_file(data, doc["reference"], f"{where}: reference", LogError, check) if "reference" in doc
                   else None),
        dbc=tuple(_file(path.parent, f, f"{where}: dbc", DbcError, check) for f in dbc_list),
        channel=None if channel is None else _typed(channel, str, f"{where}: channel", "a channel name"),
        masks=_masks(doc.get("masks", []), f"{where}: masks"),
        group=_typed(doc.get("group", "all"), str, f"{where}: group", "a string"),
        pooled=_typed(doc.get("pooled", True), bool, f"{where}: pooled", "true or false"),
        plot=_typed(doc.get("plot", False), bool, f"{where}: plot", "true or false"),
        note=_typed(doc.get("note", ""), str, f"{where}: note", "a string"),
    )


def load_manifest(path: Path, batch: bool = False) -> Manifest:
    """Read and check a manifest (see the module docstring); every file it names must exist (unless
    ``batch``, which also makes ``config`` and a log's ``reference`` optional)."""
    doc = _read(path)
    for key in doc:
        if key not in TOP_KEYS:
            raise ConfigError(f"{path}: unknown key {key!r} (known: {', '.join(TOP_KEYS)})")
    data = path.parent / _typed(doc.get("data_dir", "."), str, f"{path}: data_dir", "a folder (a string)")
    if not data.is_dir():
        raise LogError(f"{path}: data_dir: {data}: no such folder")
    drives = _typed(doc.get("drive", []), list, f"{path}: drive", "an array of tables ([[drive]])")
    if not drives:
        raise ConfigError(f"{path}: drive: no drives ([[drive]] tables)")
    specs = tuple(_drive(d, i, path, data, batch) for i, d in enumerate(drives, start=1))
    names = [d.name for d in specs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"{path}: drive {twice[0]!r}: name: used by more than one drive")
    return Manifest(path, specs)
