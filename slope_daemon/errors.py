"""The error hierarchy and the exit codes that go with it.

Every error a user can cause is raised as one of the :class:`SlopeError` subclasses below, each with its own
exit code and a one-line message that names the file and key (or option) involved; the CLI prints
``slope-daemon: <message>`` and exits with :attr:`SlopeError.exit_code`. :class:`SlopeError` itself has no
code and cannot be raised. Anything else escaping the CLI is a bug and exits with :data:`EXIT_BUG`. The
README's table of exit codes lists exactly these codes (a test checks it).
"""

from __future__ import annotations

from typing import ClassVar

EXIT_OK = 0
EXIT_BUG = 1
EXIT_USAGE = 2  # argparse's own code for a bad command line


class SlopeError(Exception):
    """Base of all errors a user can cause: catch it, but raise the subclass of the error's kind."""

    exit_code: ClassVar[int]

    def __init_subclass__(cls) -> None:
        super().__init_subclass__()
        if "exit_code" not in cls.__dict__:
            raise TypeError(f"{cls.__name__} must set its own exit_code")

    def __init__(self, message: str) -> None:
        if type(self) is SlopeError:
            raise TypeError(f"SlopeError has no exit code: raise one of its subclasses ({message})")
        super().__init__(message)


class UsageError(SlopeError):
    """A command-line value that argparse cannot check (an unknown profile or scenario name, an option this
    installation cannot serve): the same code as argparse's own usage errors."""

    exit_code = EXIT_USAGE


class ConfigError(SlopeError):
    """Bad configuration: missing file, TOML syntax, wrong type or value of a key."""

    exit_code = 3


class DbcError(SlopeError):
    """A DBC file that is missing, unreadable or broken beyond the block-level fallback."""

    exit_code = 4


class SignalError(SlopeError):
    """A configured message or signal that the loaded DBC files do not define."""

    exit_code = 5


class UnitError(SlopeError):
    """A unit string that is neither known nor overridden by the config."""

    exit_code = 6


class IdCollisionError(SlopeError):
    """The output frame ID collides with a vehicle message or an input ID."""

    exit_code = 7


class BusError(SlopeError):
    """The CAN interface cannot be used (unknown interface type, bad channel, send/recv failure)."""

    exit_code = 8


class LogError(SlopeError):
    """A CAN log or CSV file that cannot be read at all."""

    exit_code = 9


class CalibrationError(SlopeError):
    """The data cannot support the requested calibration (too little excitation, not flat)."""

    exit_code = 10


class OutputError(SlopeError):
    """An output file (estimates CSV, simulated log or truth, calibrated config, plot) that cannot be
    written: a missing directory, no permission, a full disk."""

    exit_code = 11


class BatchError(SlopeError):
    """``slope-daemon batch``: some logs failed (each one's error is its line in the summary); the others
    are done and written."""

    exit_code = 12


EXIT_CODES: dict[str, int] = {
    cls.__name__: cls.exit_code
    for cls in (UsageError, ConfigError, DbcError, SignalError, UnitError, IdCollisionError, BusError,
                LogError, CalibrationError, OutputError, BatchError)
}
