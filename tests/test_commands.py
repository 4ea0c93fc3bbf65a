"""commands: the config a command runs with (CLI > file > preset > default) and the files it reads."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import pytest

from slope_daemon import cli, commands, resources
from slope_daemon.errors import UsageError

WriteConfig = Callable[..., Path]


def parse(*argv: str) -> argparse.Namespace:
    return cli.build_parser().parse_args(list(argv))


def test_the_command_line_wins_over_the_file_and_the_file_over_the_defaults(write_config: WriteConfig,
                                                                             small_dbc: Path) -> None:
    cfg_path = write_config("""
        [filter]
        profile = "paper"
        [bus]
        channel = "can7"
        """)
    from_file = commands.load(parse("replay", "x.log", "--config", str(cfg_path), "--out", "o.csv"))
    assert from_file.filter.profile == "paper" and from_file.bus.channel == "can7"
    assert from_file.dbc_files == (resources.dbc_path(resources.EXAMPLE_DBC),)  # the default
    overridden = commands.load(parse("replay", "x.log", "--config", str(cfg_path), "--profile", "default",
                                     "--dbc", str(small_dbc), "--out", "o.csv"),
                               bus={"channel": "can3"})
    assert overridden.filter.profile == "default" and overridden.bus.channel == "can3"
    assert overridden.dbc_files == (small_dbc.resolve(),)  # --dbc replaces the config's list


def test_a_command_reads_its_log_config_dbc_references_and_preset(write_config: WriteConfig,
                                                                  small_dbc: Path) -> None:
    cfg_path = write_config('preset = "toyota"\n')
    args = parse("calibrate", "drive.log", "--config", str(cfg_path), "--dbc", str(small_dbc),
                 "--reference", "ref.csv", "--out", "cal.toml")
    cfg = commands.load(args)
    assert commands.inputs_of(args) == [Path("drive.log"), cfg_path, Path("ref.csv")]
    assert commands.inputs_of(args, cfg) == [Path("drive.log"), cfg_path, Path("ref.csv"),
                                             *cfg.dbc_files, resources.preset_dir() / "toyota.toml"]


def test_the_preset_of_the_command_line_is_an_input() -> None:
    args = parse("replay", "x.log", "--preset", "example", "--out", "o.csv")
    assert resources.preset_dir() / "example.toml" in commands.inputs_of(args, commands.load(args))


def test_an_unknown_name_is_a_usage_error_naming_the_option_and_the_known_ones() -> None:
    with pytest.raises(UsageError, match=r"--profiles: unknown profile 'nope' \(known: a, b\)"):
        commands._known("--profiles", "profile", ["a", "nope"], ["a", "b"])
