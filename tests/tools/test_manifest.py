"""manifest: a good manifest resolves its paths; every mistake is one line naming the file, drive and key,
with its exit code, also through ``slope-daemon benchmark --real``."""

from __future__ import annotations

import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest

from slope_daemon.cli import main
from slope_daemon.errors import ConfigError, DbcError, LogError, SlopeError
from slope_daemon.tools.manifest import load_manifest

WriteOxts = Callable[..., Path]  # the write_oxts fixture of conftest.py

GOOD = """\
data_dir = "data"

[[drive]]
name = "a-log"
group = "cars"
log = "drive.log"
config = "car.toml"
dbc = ["car.dbc"]
channel = "can1"
reference = "ref.csv"
masks = [[1.0, 2.5], [7, 8]]

[[drive]]
name = "a-table"
table = "d_oxts.csv"
format = "kitti-oxts"
config = "car.toml"
pooled = false
plot = true
note = "a note"
"""


@pytest.fixture
def folder(tmp_path: Path, write_oxts: WriteOxts) -> Path:
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "drive.log").write_text("(0.000000) can1 130#0000000000010000\n")
    (tmp_path / "data" / "ref.csv").write_text("t_s,slope_deg\n0.0,1.0\n")
    write_oxts(tmp_path / "data" / "d_oxts.csv")
    (tmp_path / "car.toml").write_text("[bus]\nchannel = \"can0\"\n")
    (tmp_path / "car.dbc").write_text((Path(__file__).parents[2] / "dbc" / "example_vehicle.dbc").read_text())
    return tmp_path


def _write(folder: Path, text: str) -> Path:
    path = folder / "m.toml"
    path.write_text(textwrap.dedent(text))
    return path


def test_a_good_manifest(folder: Path) -> None:
    m = load_manifest(_write(folder, GOOD))
    a, b = m.drives
    assert a.log == folder / "data" / "drive.log" and a.reference == folder / "data" / "ref.csv"
    assert a.config == folder / "car.toml" and a.dbc == (folder / "car.dbc",)
    assert a.masks == ((1.0, 2.5), (7.0, 8.0)) and a.group == "cars" and a.pooled and not a.plot
    assert a.channel_of(a.load_config("default")) == "can1"
    assert b.table == folder / "data" / "d_oxts.csv" and b.format == "kitti-oxts" and b.reference is None
    assert (b.group, b.pooled, b.plot, b.note) == ("all", False, True, "a note")
    assert b.channel_of(b.load_config("plain-kf")) == "can0"
    assert b.load_config("plain-kf").filter.profile == "plain-kf"
    assert [d.name for d in m.select(("a-table",)).drives] == ["a-table"]
    with pytest.raises(ConfigError, match="no drive named 'nope'"):
        m.select(("nope",))


def _edit(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new, 1)


CASES: list[tuple[str, type[SlopeError], str]] = [
    (_edit('config = "car.toml"\ndbc', "dbc"), ConfigError, "drive 'a-log': config: missing required key"),
    (_edit('name = "a-log"', ""), ConfigError, "drive[1]: name: missing required key"),
    (_edit('name = "a-log"', 'name = "a log"'), ConfigError, "drive[1]: name: 'a log'"),
    (_edit('name = "a-table"', 'name = "a-log"'), ConfigError, "drive 'a-log': name: used by more than one"),
    (_edit('log = "drive.log"', 'log = "gone.log"'), LogError, "drive 'a-log': log: "),
    (_edit('reference = "ref.csv"', 'reference = "gone.csv"'), LogError, "drive 'a-log': reference: "),
    (_edit('table = "d_oxts.csv"', 'table = "gone.csv"'), LogError, "drive 'a-table': table: "),
    (_edit('config = "car.toml"\ndbc', 'config = "gone.toml"\ndbc'), ConfigError, "drive 'a-log': config: "),
    (_edit('dbc = ["car.dbc"]', 'dbc = ["gone.dbc"]'), DbcError, "drive 'a-log': dbc: "),
    (_edit("masks = [[1.0, 2.5], [7, 8]]", "masks = [[1.0, 2.5], [8, 7]]"), ConfigError,
     "drive 'a-log': masks: entry 2: expected [t0, t1]"),
    (_edit("masks = [[1.0, 2.5], [7, 8]]", "masks = [[1.0]]"), ConfigError, "masks: entry 1"),
    (_edit("masks = [[1.0, 2.5], [7, 8]]", 'masks = [["a", "b"]]'), ConfigError, "masks: entry 1"),
    (_edit("masks = [[1.0, 2.5], [7, 8]]", "masks = [[nan, 1.0]]"), ConfigError, "masks: entry 1"),
    (_edit("masks = [[1.0, 2.5], [7, 8]]", "masks = 3"), ConfigError, "masks: expected a list"),
    (_edit("pooled = false", "pooled = 0"), ConfigError, "drive 'a-table': pooled: expected true or false"),
    (_edit("pooled = false", "colour = 1"), ConfigError, "drive 'a-table': unknown key 'colour'"),
    (_edit('format = "kitti-oxts"', 'format = "csv"'), ConfigError, "format: unknown format 'csv'"),
    (_edit('format = "kitti-oxts"', ""), ConfigError, "drive 'a-table': format: missing required key"),
    (_edit('reference = "ref.csv"', ""), ConfigError, "drive 'a-log': reference: missing required key"),
    (_edit('log = "drive.log"', 'table = "d_oxts.csv"\nlog = "drive.log"'), ConfigError,
     "give either 'log'"),
    (_edit('data_dir = "data"', 'data_dir = "nowhere"'), LogError, "data_dir: "),
    (_edit('data_dir = "data"', 'data_dir = "data"\nextra = 1'), ConfigError, "unknown key 'extra'"),
    ('data_dir = "data"\n', ConfigError, "drive: no drives"),
    ("[[drive]\n", ConfigError, "invalid TOML"),
]


@pytest.mark.parametrize(("text", "error", "message"), CASES)
def test_mistakes_are_one_line_naming_the_key(folder: Path, text: str, error: type[SlopeError],
                                              message: str) -> None:
    path = _write(folder, text)
    with pytest.raises(error) as info:
        load_manifest(path)
    text_ = str(info.value)
    assert message in text_ and str(path) in text_ and "\n" not in text_


def test_through_the_command_line(folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(folder, _edit('log = "drive.log"', 'log = "gone.log"'))
    assert main(["benchmark", "--real", str(path)]) == 9
    err = capsys.readouterr().err.strip()
    assert err.startswith("slope-daemon: ") and "gone.log" in err and "\n" not in err
    assert main(["benchmark", "--real", str(folder / "missing.toml")]) == 3
    assert "missing.toml" in capsys.readouterr().err
    good = _write(folder, GOOD)
    assert main(["benchmark", "--real", str(good), "--drives", "nope"]) == 3
    assert main(["benchmark", "--real", str(good), "--profiles", "bogus"]) == 2
    assert main(["benchmark", "--real", str(good), "--ablation", "--profiles", "default"]) == 2
    assert main(["benchmark", "--drives", "a-log"]) == 2
    assert "--drives" in capsys.readouterr().err
