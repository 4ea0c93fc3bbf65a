"""The command line: user errors end in one line naming file/key and a distinct exit code."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from slope_daemon import resources
from slope_daemon.cli import COMMANDS, build_parser, main
from slope_daemon.sim import simulate, write_candump


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "drive.log"
    write_candump(simulate("grade-step", 2).frames[:3000], path, "can0")
    return path


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    lines = [ln for ln in err.splitlines() if ln.startswith("slope-daemon:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def _cfg(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "car.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(("text", "code", "needle"), [
    ("[speed\nmessage=1", 3, "invalid TOML"),
    ("[speed]\nscale = 'fast'", 3, "[speed] scale"),
    ("[output]\nperiod_ms = -5", 3, "[output] period_ms"),
    ("[filter]\nprofile = 'best'", 3, "[filter] profile"),
    ("[spede]\nmessage = 'x'", 3, "'spede'"),
    ("[dbc]\nfiles = ['nope.dbc']", 4, "nope.dbc"),
    ("[speed]\nmessage = 'NoSuchMessage'\nsignal = 'X'", 5, "[speed] message"),
    ("[accel]\nmessage = 'Accelerometer'\nsignal = 'Vertical'", 5, "[accel] signal"),
    ("[speed]\nunit = 'furlong/fortnight'", 6, "[speed] unit"),
])
def test_replay_config_errors(tmp_path: Path, log: Path, capsys: pytest.CaptureFixture[str], text: str,
                              code: int, needle: str) -> None:
    cfg = _cfg(tmp_path, text)
    assert main(["replay", str(log), "--config", str(cfg), "--out", str(tmp_path / "o.csv")]) == code
    line = _err(capsys)
    assert needle in line
    if code in (3, 5, 6):
        assert "car.toml" in line


def test_missing_config_and_log(tmp_path: Path, log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(log), "--config", str(tmp_path / "none.toml"), "--out", "x.csv"]) == 3
    assert "none.toml" in _err(capsys)
    assert main(["replay", str(tmp_path / "none.log"), "--out", str(tmp_path / "o.csv")]) == 9
    assert "none.log" in _err(capsys)
    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"\x00garbage" * 10)
    assert main(["replay", str(junk), "--out", str(tmp_path / "o.csv")]) == 9
    _err(capsys)


def test_replay_writes_csv_and_reports_a_summary(tmp_path: Path, log: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "est.csv"
    assert main(["replay", str(log), "--profile", "paper", "--out", str(out)]) == 0
    assert out.read_text().startswith("t,slope_deg,grade_pct,sigma_deg,status,speed_mps,accel_mps2\n")
    assert "replay: 3000 frames" in capsys.readouterr().err


def test_unknown_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--scenario", "moon", "--log", str(tmp_path / "a"),
                 "--truth", str(tmp_path / "b")]) == 2
    assert "--scenario: unknown scenario 'moon'" in _err(capsys)


@pytest.mark.parametrize("argv", [["replay", "{log}", "--smooth", "--out", "{tmp}/f/est.csv"],
                                  ["simulate", "--scenario", "uphill", "--log", "{tmp}/f/a.log",
                                   "--truth", "{tmp}/b.csv"],
                                  ["simulate", "--scenario", "uphill", "--log", "{tmp}/a.log",
                                   "--truth", "{tmp}/f/b.csv"]])
def test_an_output_that_cannot_be_written_is_an_output_error(
        tmp_path: Path, log: Path, capsys: pytest.CaptureFixture[str], argv: list[str]) -> None:
    (tmp_path / "f").write_text("a file, not a directory")
    assert main([a.format(log=log, tmp=tmp_path) for a in argv]) == 11
    assert f"{tmp_path}/f/" in _err(capsys)


def test_replay_refuses_to_write_over_its_own_log(tmp_path: Path, log: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    before = log.read_bytes()
    assert main(["replay", str(log), "--out", str(log)]) == 11
    assert "is the same file as the input" in _err(capsys)
    assert log.read_bytes() == before


def test_a_negative_seed_is_a_usage_error(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--scenario", "uphill", "--seed", "-1", "--log", str(tmp_path / "a"),
              "--truth", str(tmp_path / "b")])
    assert exc.value.code == 2


def test_console_script_runs_from_any_directory(tmp_path: Path) -> None:
    """The installed ``slope-daemon`` entry point (next to this interpreter), from a foreign directory."""
    script = Path(sys.executable).parent / "slope-daemon"
    proc = subprocess.run([str(script), "--version"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0 and proc.stdout.startswith("slope-daemon ")


def test_a_bus_type_that_needs_other_settings_is_a_bus_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--bustype", "socketcand", "--iface", "can0"]) == 8
    assert "socketcand" in _err(capsys)


@pytest.mark.parametrize(("argv", "expected"), [
    (["--iface", "can0"], ["run", "--iface", "can0"]),
    (["--log-level", "DEBUG", "--iface", "can0"], ["--log-level", "DEBUG", "run", "--iface", "can0"]),
    (["--log-level=DEBUG", "--iface", "can0"], ["--log-level=DEBUG", "run", "--iface", "can0"]),
    (["replay", "x.log"], ["replay", "x.log"]),
    (["--version"], ["--version"]),
])
def test_run_is_the_default_command(argv: list[str], expected: list[str]) -> None:
    from slope_daemon.cli import _default_command

    assert _default_command(argv) == expected


def test_a_calibrated_config_that_cannot_be_written_is_an_output_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "flat.log"
    write_candump(simulate("flat-calibration", 1).frames, log, "can0")
    (tmp_path / "f").write_text("a file, not a directory")
    assert main(["calibrate", str(log), "--out", str(tmp_path / "f" / "cal.toml")]) == 11
    assert "f/cal.toml: cannot write" in _err(capsys)


@pytest.mark.parametrize("preset", [p for p in resources.preset_names() if p != "example"])
def test_a_preset_input_missing_from_the_dbc_blames_the_preset(
        log: Path, capsys: pytest.CaptureFixture[str], preset: str) -> None:
    """`--preset P --dbc other.dbc`: the preset's [speed] message is not in other.dbc; the preset set it."""
    dbc = str(resources.dbc_path(resources.EXAMPLE_DBC))
    assert main(["check", str(log), "--preset", preset, "--dbc", dbc]) == 5
    assert _err(capsys).startswith(f"slope-daemon: preset {preset}: [speed] message:")


# --- help: the daemon's usage and options at the top level, then one line per command -----------------------


def _help(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    return capsys.readouterr().out


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_top_level_help_shows_how_to_run_the_daemon_then_the_commands(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Was: ``slope-daemon --help`` listed the subcommands only; the product's command line
    (``slope-daemon --iface can0``) and its options were nowhere."""
    monkeypatch.setenv("COLUMNS", "80")
    out = _help(capsys, ["--help"])
    assert out == _help(capsys, ["-h"]) == _help(capsys, ["--log-level", "DEBUG", "--help"])
    lines = out.splitlines()
    assert max(len(line) for line in lines) <= 80, out
    usage = out[:out.index("\n       slope-daemon ")]  # the first usage: the default command's
    assert usage.startswith("usage: slope-daemon ") and "COMMAND" not in usage
    run_options = [a for a in _subparsers()["run"]._actions if not isinstance(a, argparse._HelpAction)]
    daemon = out[out.index("run (the default command) options:\n"):out.index("\ncommands (")]
    for action in run_options:
        flag = action.option_strings[0]
        assert f"[{flag}" in usage, flag
        assert f"\n  {flag}" in daemon and (action.help or "")[:30] in " ".join(daemon.split()), flag
    assert "slope-daemon --iface can0" in out.split("run (the default command)")[0]
    commands = lines[lines.index("commands (slope-daemon COMMAND --help for its options):") + 1:]
    commands = commands[:commands.index("")]
    assert [line.split()[0] for line in commands] == list(COMMANDS) == list(_subparsers())  # one line each
    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    for line, action in zip(commands, sub._get_subactions(), strict=True):
        assert line == f"  {action.dest:<9}  {action.help}"
    assert out.index("run (the default command) options:") < out.index("commands (") < out.index("\noptions:")


def test_the_daemon_options_are_defined_once() -> None:
    """The top level shows the ``run`` parser's options; it has none of its own but -h, --version and
    --log-level (so that ``slope-daemon --iface can0`` goes to ``run``, never to a copy)."""
    parser = build_parser()
    own = {a.dest for a in parser._actions if not isinstance(a, argparse._SubParsersAction)}
    assert own == {"help", "version", "log_level"}


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_its_own_help(capsys: pytest.CaptureFixture[str], command: str) -> None:
    out = _help(capsys, [command, "--help"])
    assert out.startswith(f"usage: slope-daemon {command} [-h]")
    flags = [a.option_strings[-1] for a in _subparsers()[command]._actions if a.option_strings]
    assert flags and all(f"\n  {flag}" in out or f", {flag}" in out for flag in flags), out


def test_a_usage_error_shows_the_daemon_usage(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: slope-daemon ") and "[--iface IFACE]" in err and "COMMAND ..." in err
