"""Command line: ``slope-daemon [run] --iface can0`` and the offline tools: the parser, and ``main``.

What each command does is in :mod:`.commands`.

Every error a user can cause ends in one line ``slope-daemon: <what, naming file and key>`` and the exit
code of its :mod:`~slope_daemon.errors` class; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from slope_daemon import __version__, cliargs, commands
from slope_daemon.config import PROFILES
from slope_daemon.errors import EXIT_BUG, EXIT_OK, SlopeError
from slope_daemon.logsetup import setup_logging
from slope_daemon.service.signals import STARTUP

COMMANDS = ("run", "replay", "simulate", "evaluate", "demo", "check", "calibrate", "tune", "bench",
            "benchmark", "batch")


def _config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=cliargs.path, help="TOML config file")
    p.add_argument("--dbc", type=cliargs.path, action="append",
                   help="vehicle DBC file (repeatable; replaces the config's list)")
    p.add_argument("--preset", type=cliargs.name, help="vehicle preset (see README)")
    p.add_argument("--profile", choices=PROFILES, help="estimator profile (default: the config's)")


def _daemon_args(p: argparse.ArgumentParser) -> None:
    """The live daemon's options: the one definition, for ``run`` and the top-level help alike."""
    p.add_argument("--iface", type=cliargs.channel, help="CAN channel, e.g. can0 (overrides [bus] channel)")
    p.add_argument("--bustype", type=cliargs.name,
                   help="python-can interface type (overrides [bus] interface)")
    _config_args(p)
    p.add_argument("--listen-only", action="store_true", help="never transmit; print estimates as CSV")
    p.add_argument("--allow-id-collision", action="store_true",
                   help="start even if the output ID collides with a vehicle or input message")


def build_parser() -> argparse.ArgumentParser:
    parser = cliargs.TopParser(
        prog="slope-daemon", default_command="run", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Road-slope estimator for CAN gateways. Without a command it runs the live daemon\n"
                    "(the command run), e.g.\n"
                    "  slope-daemon --iface can0 --config /etc/slope-daemon/can0.toml")
    parser.add_argument("--version", action="version", version=f"slope-daemon {__version__}")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="the journal's level (default INFO), before the command")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=argparse.ArgumentParser)

    p = sub.add_parser("run", help="the live daemon, the default command (its options above)",
                       description="The live daemon. It is the default command: slope-daemon --iface can0 "
                                   "is slope-daemon run --iface can0.")
    _daemon_args(p)
    p.set_defaults(func=commands.run)

    p = sub.add_parser("replay", help="run a CAN log through the daemon's pipeline, write estimates CSV")
    p.add_argument("log", type=cliargs.path)
    _config_args(p)
    p.add_argument("--channel", type=cliargs.channel, help="keep only frames of this channel (e.g. can0)")
    p.add_argument("--out", type=cliargs.path, required=True, help="estimates CSV to write")
    p.add_argument("--truth", type=cliargs.path, help="truth CSV: also print the metrics")
    p.add_argument("--smooth", action="store_true",
                   help="offline fixed-interval (RTS) smoother instead of the causal filter: no delay")
    p.set_defaults(func=commands.replay)

    p = sub.add_parser("simulate", help="write a simulated drive (candump log + truth CSV)")
    p.add_argument("--scenario", type=cliargs.name, required=True)
    p.add_argument("--seed", type=cliargs.SEED, default=1)
    p.add_argument("--log", type=cliargs.path, required=True)
    p.add_argument("--truth", type=cliargs.path, required=True)
    p.add_argument("--channel", type=cliargs.channel, default="can0", help="the channel written in the log")
    p.set_defaults(func=commands.simulate)

    p = sub.add_parser("evaluate", help="metrics of an estimates CSV against a truth CSV")
    p.add_argument("estimates", type=cliargs.path)
    p.add_argument("truth", type=cliargs.path)
    p.set_defaults(func=commands.evaluate)

    p = sub.add_parser("demo", help="the live service on a virtual bus fed by the simulator")
    p.add_argument("--iface", type=cliargs.channel,
                   help="use this real interface (e.g. vcan0) instead of python-can's virtual bus")
    p.add_argument("--seed", type=cliargs.SEED, default=1)
    p.add_argument("--profile", choices=PROFILES)
    p.set_defaults(func=commands.demo)

    p = sub.add_parser("check", help="inspect a log: rates, units, sign, gravity, stuck, validity",
                       description="Inspect a log with a configuration: rates, ranges, units, "
                                   "accelerometer sign, gravity, stuck values, validity flags, frame "
                                   "formats, and the estimate.")
    p.add_argument("log", type=cliargs.path)
    _config_args(p)
    p.add_argument("--channel", type=cliargs.channel, help="keep only frames of this channel (e.g. can0)")
    p.set_defaults(func=commands.check)

    p = sub.add_parser("calibrate", help="fit offset, sign, body pitch and speed lag; writes a config",
                       description="Fit the accelerometer's offset and sign, the body pitch and the "
                                   "speed lag on a drive (flat, there-and-back, or against a reference "
                                   "grade), and write a calibrated config.")
    p.add_argument("log", type=cliargs.path)
    _config_args(p)
    p.add_argument("--channel", type=cliargs.channel, help="keep only frames of this channel (e.g. can0)")
    p.add_argument("--reference", type=cliargs.path,
                   help="reference grade CSV (t on the log's clock, slope_deg, NaN where unknown): the road "
                        "need not be flat")
    p.add_argument("--keep-speed-delay", action="store_true",
                   help="keep the config's [filter] speed_delay_s (default: the fitted speed lag is written)")
    p.add_argument("--out", type=cliargs.path, required=True, help="calibrated config TOML to write")
    p.set_defaults(func=commands.calibrate)

    p = sub.add_parser("tune", help="the paper's parameter study on a log (R1, R/Q, adaptive N and p)")
    p.add_argument("log", type=cliargs.path)
    _config_args(p)
    p.add_argument("--channel", type=cliargs.channel, help="keep only frames of this channel (e.g. can0)")
    p.add_argument("--truth", type=cliargs.path,
                   help="truth CSV (else only the noise/delay trade-off is shown)")
    p.set_defaults(func=commands.tune)

    p = sub.add_parser("bench", help="what the daemon costs here: per stage, per frame, CPU, RSS")
    p.add_argument("--quick", action="store_true", help="few iterations (a smoke run)")
    p.set_defaults(func=commands.bench)

    p = sub.add_parser("benchmark", help="accuracy: the simulated suite, or real drives (--real MANIFEST)",
                       description="The simulated accuracy suite, or with --real MANIFEST the real drives a "
                       "manifest lists (README 'Real drives'): per drive and pooled, for the profiles "
                       "default, paper-fixed and plain-kf (a plain 3-state Kalman filter kept as a "
                       "comparison baseline only): n, VALID, bias, RMSE, RMSE-bias (mean error removed), "
                       "p95, max, max-bias, within 2 sigma, lag.")
    p.add_argument("--real", type=cliargs.path, metavar="MANIFEST",
                   help="benchmark the real drives of this manifest (TOML; e.g. tests/data/real/dev.toml)")
    p.add_argument("--drives", type=cliargs.name,
                   help="with --real: comma-separated drive names (default: every drive of the manifest)")
    p.add_argument("--seeds", type=cliargs.integer(1, cliargs.SEEDS_MAX), default=5,
                   help=f"seeds 1..N (default 5, at most {cliargs.SEEDS_MAX})")
    p.add_argument("--scenarios", type=cliargs.name,
                   help="comma-separated scenario names (default: the suite)")
    p.add_argument("--profiles", type=cliargs.name,
                   help="comma-separated profiles (default: paper-fixed,paper,default; with --real: "
                   "default,paper-fixed,plain-kf)")
    p.add_argument("--jobs", type=cliargs.integer(1, cliargs.JOBS_MAX), default=2,
                   help=f"worker processes (at most {cliargs.JOBS_MAX})")
    p.add_argument("--plot", type=cliargs.path, help="also draw the garage-ramp run (seed 1) to this PNG "
                   "(with --real: the manifest's drive marked plot = true, else its first)")
    p.add_argument("--ablation", action="store_true",
                   help="the default profile's features switched off one at a time (calibrated)")
    p.add_argument("--no-calibration", action="store_true",
                   help="skip the 'default +cal' rows (default calibrated on each simulated car's "
                   "flat-calibration drive); with --fleet: drive the fleet uncalibrated")
    p.add_argument("--fleet", type=cliargs.integer(1, cliargs.FLEET_MAX),
                   help="a randomised fleet of N vehicles instead of the seeds, each calibrated on its own "
                   "flat drive: median and worst decile per scenario (--seeds does not apply)")
    p.add_argument("--fleet-seed", type=cliargs.SEED, default=1, help="which fleet (default 1)")
    p.set_defaults(func=commands.benchmark)

    p = sub.add_parser("batch", help="replay a folder or manifest of logs on every core or a Dask cluster",
                       description="Replay every log of a folder or manifest (resumable, on every core or a "
                       "Dask cluster): estimates per log and one summary table (README 'Batch replay').")
    p.add_argument("source", type=cliargs.path, metavar="MANIFEST_OR_DIR",
                   help="a folder of logs, or a manifest TOML (README 'Batch replay')")
    _config_args(p)
    p.add_argument("--out", type=cliargs.path, required=True,
                   help="folder for the estimates (LOG.csv, LOG.json) and summary.csv")
    p.add_argument("--jobs", type=cliargs.integer(1, cliargs.JOBS_MAX),
                   default=min(os.cpu_count() or 1, cliargs.JOBS_MAX),
                   help=f"local worker processes (default: every core; at most {cliargs.JOBS_MAX})")
    p.add_argument("--scheduler", type=cliargs.name, metavar="ADDRESS",
                   help="run on this Dask scheduler's workers instead (e.g. tcp://10.0.0.5:8786; needs the "
                   "'cluster' extra)")
    p.add_argument("--compare", type=cliargs.path, metavar="DIR",
                   help="a previous run's --out: per log, how much the estimate changed")
    p.set_defaults(func=commands.batch)
    return parser


def _default_command(argv: list[str]) -> list[str]:
    """``slope-daemon [--log-level L] --iface can0`` means ``run``: insert it after the global options."""
    i = 0
    while i < len(argv) and argv[i].startswith("--log-level"):
        i += 1 if "=" in argv[i] else 2
    if i < len(argv) and argv[i] not in COMMANDS and argv[i] not in ("-h", "--help", "--version"):
        argv.insert(i, "run")
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    STARTUP.install()  # from the first instruction: a stop during start-up exits 0, a SIGHUP waits
    try:
        return _main(argv)
    finally:
        STARTUP.restore()


def _main(argv: Sequence[str] | None) -> int:
    argv = _default_command(list(sys.argv[1:] if argv is None else argv))
    args = build_parser().parse_args(argv)
    # the offline commands keep the usual signal behaviour; restore() says whether a stop came whose
    # SystemExit was swallowed (see service/signals.py): then the command does not start
    if args.func is not commands.run and STARTUP.restore():
        return EXIT_OK
    setup_logging(args.log_level)
    try:
        code: int = args.func(args)
        return code
    except SlopeError as exc:
        print(f"slope-daemon: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
    except Exception:
        import logging

        logging.getLogger("slope_daemon").exception("internal error (a bug, please report it)")
        return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
