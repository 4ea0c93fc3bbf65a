"""The error hierarchy and the exit codes that go with it.

Every error a user can cause is a :class:`SlopeError` subclass carrying a one-line message that names the
file and key involved; the CLI prints ``slope-daemon: <message>`` and exits with :attr:`SlopeError.exit_code`.
Anything else escaping the CLI is a bug and exits with :data:`EXIT_BUG`.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_BUG = 1
EXIT_USAGE = 2  # argparse's own code for a bad command line


class SlopeError(Exception):
    """Base of all errors a user can cause."""

    exit_code = 1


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


EXIT_CODES: dict[str, int] = {
    cls.__name__: cls.exit_code
    for cls in (ConfigError, DbcError, SignalError, UnitError, IdCollisionError, BusError, LogError,
                CalibrationError)
}
