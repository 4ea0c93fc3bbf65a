"""The command line's argparse value types, its top-level help (:class:`TopParser`), and the checks a command
makes before it runs: an output path that can never be written, a standard output that is closed or cannot
take the result. Every refusal is a usage error (argparse: exit 2) or an
:class:`~slope_daemon.errors.OutputError` (exit 11)."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from slope_daemon.errors import OutputError


def integer(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high] (argparse makes a refusal exit 2)."""

    def parse(text: str) -> int:
        wanted = f"expected an integer from {low} to {high}, got {text!r}"
        try:
            if not text.isascii():  # int() also reads other scripts' digits
                raise ValueError(text)
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(wanted) from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(wanted)
        return value

    return parse


SEED = integer(0, 2**32 - 1)  # numpy's generators refuse negative seeds
SEEDS_MAX = 1000  # benchmark --seeds: 1..N
FLEET_MAX = 1000  # benchmark --fleet: 1..N vehicles
JOBS_MAX = 256  # worker processes


def name(text: str) -> str:
    """An argparse type: a non-empty name (an empty one would silently mean "not given")."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def path(text: str) -> Path:
    """An argparse type: a file path (an empty one would mean the current directory)."""
    if not text:
        raise argparse.ArgumentTypeError("an empty path is not a file")
    if "\0" in text:
        raise argparse.ArgumentTypeError(f"a path cannot contain a NUL character: {text!r}")
    return Path(text)


def channel(text: str) -> str:
    """An argparse type: a CAN channel name, a token a candump log can hold (so that a simulated log can be
    replayed, and a filter can match)."""
    from slope_daemon.sim.writer import channel_problem

    problem = channel_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(f"{text!r}: {problem}")
    return text


class TopParser(argparse.ArgumentParser):
    """The top-level parser of a command line with a default subcommand (``prog [options]`` means
    ``prog DEFAULT [options]``). Its usage and help show the default command's usage and options first, read
    from that subcommand's own parser (their one definition), then every command on one line (its ``help``;
    ``prog COMMAND --help`` shows its options), then the top level's own options."""

    def __init__(self, *args: Any, default_command: str, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.default_command = default_command

    def _commands(self) -> argparse._SubParsersAction[argparse.ArgumentParser]:
        (sub,) = (a for a in self._actions if isinstance(a, argparse._SubParsersAction))
        return sub

    def _split(self) -> tuple[list[argparse.Action], list[argparse.Action]]:
        """(the top level's own options, the default command's options without its -h)."""
        sub = self._commands()
        own = [a for a in self._actions if a is not sub]
        default = sub.choices[self.default_command]
        return own, [a for a in default._actions if not isinstance(a, argparse._HelpAction)]

    def format_usage(self) -> str:
        own, default = self._split()
        first = self._get_formatter()
        first.add_usage(None, own + default, [])
        other = self._get_formatter()
        other.add_usage(None, [*own, self._commands()], [], prefix="       ")
        return first.format_help() + other.format_help()

    def format_help(self) -> str:
        own, default = self._split()
        intro = self._get_formatter()
        intro.add_text(self.description)
        helps = [(a.dest, a.help or "") for a in self._commands()._get_subactions()]
        width = max(len(name) for name, _ in helps)
        commands = (f"commands ({self.prog} COMMAND --help for its options):\n"  # one line each, unwrapped
                    + "".join(f"  {name:<{width}}  {text}\n" for name, text in helps))
        parts = [self.format_usage(), intro.format_help(),
                 self._section(f"{self.default_command} (the default command) options", default), commands,
                 self._section("options", own)]
        return "\n".join(part for part in parts if part.strip())

    def _section(self, title: str, actions: list[argparse.Action]) -> str:
        fmt = self._get_formatter()
        fmt.start_section(title)
        fmt.add_arguments(actions)
        fmt.end_section()
        return fmt.format_help()


def stdout() -> TextIO:
    """The standard output, or OutputError when it is closed (Python then sets ``sys.stdout`` to None)."""
    if sys.stdout is None:
        raise OutputError("stdout: closed; this command writes its result there")
    return sys.stdout


def print_result(text: str) -> None:
    """Print a command's result; a standard output that cannot take it (closed, a full disk, /dev/full) is
    an OutputError, not a bug. A reader that went away (BrokenPipeError) is a normal end (see main)."""
    out = stdout()
    try:
        print(text, file=out, flush=True)
    except BrokenPipeError:
        raise
    except OSError as exc:
        with contextlib.suppress(OSError, ValueError):  # what is still buffered must not fail again at exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), out.fileno())
        raise OutputError(f"stdout: cannot write the result ({exc.strerror})") from exc


def check_output(out: Path, *, create_folder: bool = False) -> None:
    """OutputError, before the command runs (so that nothing is written), for an output path that can never
    be written as a file: a directory, a symlink loop, a folder that does not exist (unless the command
    creates it) or is a file."""
    try:
        os.stat(out)  # follows symlinks: a loop raises here (pathlib's is_dir would only say False)
    except FileNotFoundError:
        pass  # a new file (or a symlink to one still to be created)
    except OSError as exc:
        raise OutputError(f"{out}: cannot write: {exc.strerror}") from exc
    if out.name in ("", ".", "..") or out.is_dir():
        raise OutputError(f"{out}: is a directory, not a file to write")
    if not create_folder and not out.parent.is_dir():
        raise OutputError(f"{out}: cannot write: {out.parent} is not a directory")
