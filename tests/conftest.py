"""Shared fixtures: the real-data folder, a config-file writer, small hand-written DBC files and the simulated
drives' results cached per session."""

from __future__ import annotations

import functools
import math
import re
import textwrap
from collections.abc import Callable, Collection
from pathlib import Path

import numpy as np
import pytest

from slope_daemon.config import CalibrationConfig
from slope_daemon.tools.ablation import run_variant
from slope_daemon.tools.calibrate import sim_calibrator
from slope_daemon.tools.evaluate import Metrics

REPO_ROOT = Path(__file__).resolve().parents[1]
DATA_DIR = REPO_ROOT.parent / "shared" / "data"


def _need(path: Path) -> Path:
    if not DATA_DIR.is_dir():
        pytest.skip(f"real-world data folder {DATA_DIR} is absent (see ../shared/data/SOURCES.md)")
    if not path.exists():
        pytest.fail(f"{path} is missing although {DATA_DIR} exists")
    return path


@pytest.fixture
def data_dir() -> Path:
    """``../shared/data`` beside the repository; the test is skipped when the folder does not exist."""
    return _need(DATA_DIR)


@pytest.fixture
def dbc_dir() -> Path:
    return _need(DATA_DIR / "dbc")


@pytest.fixture
def logs_dir() -> Path:
    return _need(DATA_DIR / "logs")


WriteConfig = Callable[..., Path]


@pytest.fixture
def write_config(tmp_path: Path) -> WriteConfig:
    """``write_config(text, name="slope.toml")``: a dedented TOML file in tmp_path; returns its path."""

    def write(text: str, name: str = "slope.toml") -> Path:
        path = tmp_path / name
        path.write_text(textwrap.dedent(text), encoding="utf-8")
        return path

    return write


OXTS_HEADER = ("frame,timestamp,t_s,lat,lon,alt,roll,pitch,yaw,vn,ve,vf,vl,vu,ax,ay,az,af,al,au,wx,wy,wz,"
               "wf,wl,wu,pos_accuracy,vel_accuracy,navstat,numsats,posmode,velmode,orimode")
WriteOxts = Callable[..., Path]


def _write_oxts(path: Path, n: int = 120, grade: float = 0.05, seed: int = 7,
                filled: Collection[int] = ()) -> Path:
    """A KITTI OXTS CSV (the layout of ../shared/data/real/kitti): 10 Hz, a steady ``grade`` (rise over
    run) driven from 10 m/s accelerating at 0.3 m/s^2; ``ax = dv/dt + g sin(atan(grade))`` plus a seeded
    0.03 m/s^2 of vibration (which keeps the stuck-input detector quiet); ``posmode`` and ``velmode`` -1 (a
    packet the recording filled in) on the rows ``filled``, else 0 like the other fields."""
    vibration = np.random.default_rng(seed).normal(0.0, 0.03, n)
    names = OXTS_HEADER.split(",")[3:]
    rows = [OXTS_HEADER]
    for i in range(n):
        vh = 10.0 + 0.03 * i  # horizontal speed, m/s
        ax = 0.3 + 9.81 * math.sin(math.atan(grade)) + vibration[i]
        vals = {"vn": 0.8 * vh, "ve": 0.6 * vh, "vu": grade * vh, "ax": ax}
        if i in filled:
            vals.update(posmode=-1.0, velmode=-1.0)
        fields = [str(i), f"2011-09-30 13:12:{i / 10:.3f}", f"{i / 10:.6f}"]
        rows.append(",".join(fields + [repr(float(vals.get(k, 0.0))) for k in names]))
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


@pytest.fixture
def write_oxts() -> WriteOxts:
    """``write_oxts(path, n=120, grade=0.05, seed=7, filled=())``: a synthetic KITTI OXTS CSV; returns its
    path."""
    return _write_oxts


# A small DBC written for these tests: both byte orders, signed and unsigned fields, a negative factor, an
# offset, a validity bit, a value table, an extended (29-bit) id and a 32-byte CAN FD frame.
SMALL_DBC = """\
VERSION ""

NS_ :

BS_:

BU_: ECU GW

BO_ 256 Speedo: 8 ECU
 SG_ SpeedKph : 7|16@0+ (0.01,0) [0|655.35] "km/h" GW
 SG_ SpeedMph : 23|12@0+ (0.1,0) [0|409.5] "mph" GW
 SG_ WheelA : 32|12@1+ (0.05,0) [0|204.75] "kph" GW
 SG_ WheelB : 44|12@1+ (0.05,0) [0|204.75] "kph" GW
 SG_ Counter : 59|4@0+ (1,0) [0|15] "" GW

BO_ 257 Inertial: 8 ECU
 SG_ AccelLE : 0|12@1- (0.01,0) [-20.48|20.47] "m/s^2" GW
 SG_ AccelBE : 23|10@0- (-0.02,0) [-10.24|10.22] "m/s2" GW
 SG_ AccelG : 29|11@1+ (0.002,-2.046) [-2.046|2.048] "g" GW
 SG_ AccelStat : 40|2@1+ (1,0) [0|3] "" GW
 SG_ AccelPct : 47|8@0- (1,0) [-128|127] "% of g" GW

BO_ 2565906608 ExtInertial: 8 ECU
 SG_ ExtAccel : 0|16@1- (0.001,0) [-32.768|32.767] "m/s^2" GW
 SG_ ExtSpeed : 16|16@1+ (0.01,0) [0|655.35] "km/h" GW

BO_ 512 FdFrame: 32 ECU
 SG_ FdSpeed : 64|16@1+ (0.01,0) [0|655.35] "km/h" GW
 SG_ FdAccel : 200|16@1+ (0.0001,-3.2768) [-3.2768|3.2767] "g" GW

BO_ 513 Odd: 8 ECU
 SG_ Furlongs : 0|16@1+ (1,0) [0|65535] "furlong/fortnight" GW

CM_ SG_ 257 AccelStat "0 = valid, 1 = init, 2 = fault, 3 = SNA";
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 256 20;
BA_ "GenMsgCycleTime" BO_ 257 10;
VAL_ 257 AccelStat 0 "Valid" 1 "Init" 2 "Fault" 3 "SNA" ;
"""


@pytest.fixture
def small_dbc(tmp_path: Path) -> Path:
    """:data:`SMALL_DBC` as a file."""
    path = tmp_path / "small.dbc"
    path.write_text(SMALL_DBC, encoding="utf-8")
    return path


@pytest.fixture
def broken_dbc(tmp_path: Path) -> Path:
    """:data:`SMALL_DBC` plus a statement cantools rejects (a message comment without its ``BO_``)."""
    path = tmp_path / "broken.dbc"
    path.write_text(SMALL_DBC + 'CM_ 145 "a comment for a message this file does not define";\n'
                    'CM_ SG_ 304 "a signal comment without a signal name";\n', encoding="utf-8")
    return path


_SG = re.compile(r"^\s*SG_\s+(\w+)\s*(?:\w+\s*)?:\s*(\d+)\|(\d+)@([01])([+-])\s*\(([^,]+),([^)]+)\)")
_BO = re.compile(r"^BO_\s+(\d+)\s+(\w+)\s*:\s*(\d+)")


def _text_signals(path: Path, message: str) -> dict[str, tuple[int, int, bool, bool, float, float]]:
    """The SG_ lines of ``message`` read straight from the text: name -> (start, length, motorola, signed,
    scale, offset). Independent of cantools."""
    out: dict[str, tuple[int, int, bool, bool, float, float]] = {}
    inside = False
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        bo = _BO.match(line)
        if bo:
            inside = bo.group(2) == message
            continue
        sg = _SG.match(line)
        if inside and sg:
            name, start, length, order, sign, scale, offset = sg.groups()
            out[name] = (int(start), int(length), order == "0", sign == "-", float(scale), float(offset))
        elif not line.strip():
            inside = False if out else inside
    return out


@pytest.fixture
def text_signals() -> Callable[[Path, str], dict[str, tuple[int, int, bool, bool, float, float]]]:
    """``text_signals(dbc_path, message)``: the message's SG_ lines parsed by regex, without cantools."""
    return _text_signals


# -- simulated drives, once per session ---------------------------------------------------------------
# The fixed-seed drives are deterministic, so one result serves every test that asks for it. What costs is
# the calibration fit and the replay through the pipeline (the simulation itself takes tens of ms).

SimCalibration = Callable[[int], CalibrationConfig]
VariantMetrics = Callable[..., Metrics]


@functools.cache
def _variant_metrics(scenario: str, seed: int, switches: tuple[tuple[str, bool], ...] = (),
                     calibration: CalibrationConfig | None = None) -> Metrics:
    return run_variant(scenario, seed, dict(switches), calibration)


@pytest.fixture(scope="session")
def sim_calibration() -> SimCalibration:
    """:func:`slope_daemon.tools.calibrate.sim_calibrator` (cached there, once per seed and process, and
    importable by name, so ``run_suite``'s worker processes can take it)."""
    return sim_calibrator


@pytest.fixture(scope="session")
def variant_metrics() -> VariantMetrics:
    """``variant_metrics(scenario, seed, switches=(("name", False), ...), calibration=None)``:
    :func:`slope_daemon.tools.ablation.run_variant` once per distinct call."""
    return _variant_metrics
