"""cliargs: the command line's value types refuse every kind of bad value (exit 2 through argparse), and the
checks before a command runs refuse outputs that can never be written and a stdout that cannot take the
result (OutputError, exit 11)."""

from __future__ import annotations

import argparse
import io
import random
from pathlib import Path

import pytest

from slope_daemon import cliargs
from slope_daemon.errors import OutputError


@pytest.mark.parametrize(("low", "high"), [(0, 2**32 - 1), (1, cliargs.SEEDS_MAX), (1, cliargs.JOBS_MAX)])
def test_integers_outside_their_range_or_not_integers_are_refused(low: int, high: int) -> None:
    rng = random.Random(low + high)
    parse = cliargs.integer(low, high)
    for _ in range(50):
        value = rng.randint(low, high)
        assert parse(str(value)) == value
        outside = rng.choice([low - rng.randint(1, 10**9), high + rng.randint(1, 10**30)])
        for text in (str(outside), f"{value}.0", "nan", "inf", "", f"{value}x", "١", f"0x{value:x}"):
            if text != str(value):
                with pytest.raises(argparse.ArgumentTypeError, match=f"from {low} to {high}"):
                    parse(text)


def test_names_and_paths_must_not_be_empty() -> None:
    for blank in ("", " ", "\t\n"):
        with pytest.raises(argparse.ArgumentTypeError):
            cliargs.name(blank)
    assert cliargs.name("toyota") == "toyota"
    for bad in ("", "a\0b"):
        with pytest.raises(argparse.ArgumentTypeError):
            cliargs.path(bad)
    assert cliargs.path(" x ") == Path(" x ")


def test_outputs_that_can_never_be_written_are_refused_before_the_run(tmp_path: Path) -> None:
    (tmp_path / "dir").mkdir()
    (tmp_path / "file").write_text("x")
    (tmp_path / "loop1").symlink_to("loop2")
    (tmp_path / "loop2").symlink_to("loop1")
    (tmp_path / "dangling").symlink_to("new.csv")
    for bad in ("dir", ".", "/", "..", "dir/..", "loop1", "nosuch/x", "file/x"):
        with pytest.raises(OutputError):
            cliargs.check_output(tmp_path / bad if not bad.startswith("/") else Path(bad))
    for good in ("new.csv", "file", "dangling", "dir/new.csv"):
        cliargs.check_output(tmp_path / good)
    cliargs.check_output(tmp_path / "nosuch" / "plot.png", create_folder=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dangling", "dir", "file", "loop1", "loop2"]


class _Full(io.StringIO):
    def write(self, s: str) -> int:
        raise OSError(28, "No space left on device")


def test_a_stdout_that_cannot_take_the_result_is_an_output_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("sys.stdout", _Full())
    with pytest.raises(OutputError, match="stdout: cannot write the result"):
        cliargs.print_result("report")
    monkeypatch.setattr("sys.stdout", None)
    with pytest.raises(OutputError, match="stdout: closed"):
        cliargs.print_result("report")
    out = io.StringIO()
    monkeypatch.setattr("sys.stdout", out)
    cliargs.print_result("report")
    assert out.getvalue() == "report\n"


def _toy() -> cliargs.TopParser:
    parser = cliargs.TopParser(prog="toy", default_command="serve", description="A toy.")
    parser.add_argument("--verbose", action="store_true", help="say more")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=argparse.ArgumentParser)
    serve = sub.add_parser("serve", help="serve for ever")
    serve.add_argument("--port", type=int, help="the port to listen on")
    other = sub.add_parser("export", help="write a file and stop")
    other.add_argument("--out", required=True, help="where")
    return parser


def test_the_top_parser_shows_the_default_commands_options_then_one_line_per_command(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "80")  # argparse wraps at the terminal's width
    parser = _toy()
    text = parser.format_help()
    assert text.startswith("usage: toy [-h] [--verbose] [--port PORT]\n"
                           "       toy [-h] [--verbose] COMMAND ...\n")
    assert "\nA toy.\n" in text and "--out" not in text  # another command's options: in its own help
    default = text[text.index("serve (the default command) options:"):text.index("commands (")]
    assert "--port PORT" in default and "the port to listen on" in default and "--verbose" not in default
    assert ("commands (toy COMMAND --help for its options):\n  serve   serve for ever\n"
            "  export  write a file and stop\n") in text
    assert text.index("commands (") < text.index("\noptions:") and "say more" in text.split("\noptions:")[1]
    assert parser.format_usage() == text[:text.index("\n\n") + 1]
    assert parser.parse_args(["serve", "--port", "8"]).port == 8  # parsing is argparse's own
    assert parser.parse_args(["export", "--out", "f"]).out == "f"


def test_the_top_parsers_errors_show_its_usage(capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "80")
    with pytest.raises(SystemExit) as exc:
        _toy().parse_args([])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: toy [-h] [--verbose] [--port PORT]\n") and "required: COMMAND" in err
    with pytest.raises(SystemExit):
        _toy().parse_args(["export", "--help"])
    assert capsys.readouterr().out.startswith("usage: toy export [-h] --out OUT\n")  # a plain subparser
