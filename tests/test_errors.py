"""The error classes and their exit codes: every documented code once through the real CLI entry point."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from slope_daemon.cli import main
from slope_daemon.errors import EXIT_BUG, EXIT_CODES, EXIT_OK, SlopeError
from slope_daemon.sim import simulate, write_candump

README = Path(__file__).resolve().parents[1] / "README.md"


def _readme_codes() -> set[int]:
    """The codes of the README's exit-code table (its rows are ``| N | meaning |``)."""
    section = README.read_text(encoding="utf-8").split("### Exit codes", 1)[1].split("\n## ", 1)[0]
    return {int(m) for m in re.findall(r"^\| (\d+) \|", section, flags=re.MULTILINE)}


def test_the_readme_table_lists_exactly_the_codes_of_errors_py() -> None:
    assert _readme_codes() == {EXIT_OK, EXIT_BUG, *EXIT_CODES.values()}
    assert len(set(EXIT_CODES.values())) == len(EXIT_CODES)
    assert EXIT_BUG not in EXIT_CODES.values()


def test_the_base_class_cannot_be_raised_or_subclassed_without_a_code() -> None:
    with pytest.raises(TypeError, match="raise one of its subclasses"):
        SlopeError("x")
    with pytest.raises(TypeError, match="must set its own exit_code"):
        type("NoCode", (SlopeError,), {})


# One command line per documented code; "{log}", "{tmp}" are filled in below.
CASES = {
    0: ["replay", "{log}", "--out", "{tmp}/est.csv"],
    2: ["benchmark", "--profiles", "bogus"],
    3: ["replay", "{log}", "--config", "{tmp}/none.toml", "--out", "{tmp}/est.csv"],
    4: ["replay", "{log}", "--dbc", "{tmp}/none.dbc", "--out", "{tmp}/est.csv"],
    5: ["replay", "{log}", "--config", "{tmp}/no-message.toml", "--out", "{tmp}/est.csv"],
    6: ["replay", "{log}", "--config", "{tmp}/furlong.toml", "--out", "{tmp}/est.csv"],
    7: ["run", "--bustype", "virtual", "--iface", "errors-test", "--config", "{tmp}/collide.toml"],
    8: ["run", "--bustype", "socketcand", "--iface", "can0"],
    9: ["replay", "{tmp}/none.log", "--out", "{tmp}/est.csv"],
    10: ["calibrate", "{log}", "--out", "{tmp}/cal.toml"],
    11: ["replay", "{log}", "--out", "{tmp}/a-file/est.csv"],
    12: ["batch", "{tmp}/logs", "--out", "{tmp}/batch-out", "--jobs", "1"],  # one of its two logs is broken
}
CONFIGS = {
    "no-message.toml": "[speed]\nmessage = 'NoSuchMessage'\nsignal = 'X'\n",
    "furlong.toml": "[speed]\nunit = 'furlong/fortnight'\n",
    "collide.toml": "[output]\nframe_id = 304\n",  # the example vehicle's Accelerometer
}


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("errors")
    write_candump(simulate("grade-step", 2).frames[:3000], tmp / "drive.log", "can0")
    for name, text in CONFIGS.items():
        (tmp / name).write_text(text, encoding="utf-8")
    (tmp / "a-file").write_text("not a directory", encoding="utf-8")
    (tmp / "logs").mkdir()
    shutil.copy(tmp / "drive.log", tmp / "logs" / "good.log")
    (tmp / "logs" / "broken.log").write_text("not a candump line\n", encoding="utf-8")
    return tmp


def test_every_documented_code_once(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert set(CASES) == _readme_codes() - {EXIT_BUG}  # exit 1 is a bug, no user can cause it
    for code, template in CASES.items():
        argv = [a.format(log=workdir / "drive.log", tmp=workdir) for a in template]
        got = main(argv)
        err = capsys.readouterr().err
        assert "Traceback" not in err, argv
        lines = [ln for ln in err.splitlines() if ln.startswith("slope-daemon:")]
        assert got == code, (argv, err)
        if code == EXIT_OK:
            assert not lines, err
        else:
            assert len(lines) == 1 and len(lines[0]) > len("slope-daemon: "), (argv, err)
