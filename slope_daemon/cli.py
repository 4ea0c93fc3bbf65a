"""Command line: ``slope-daemon [run] --iface can0`` and the offline tools.

Every error a user can cause ends in one line ``slope-daemon: <what, naming file and key>`` and the exit
code of its :mod:`~slope_daemon.errors` class; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from slope_daemon import __version__, cliargs
from slope_daemon.config import PROFILES, Config, load_config
from slope_daemon.errors import EXIT_BUG, EXIT_OK, SlopeError, UsageError
from slope_daemon.logsetup import setup_logging
from slope_daemon.outputs import atomic_output, check_outputs, writes_through
from slope_daemon.service.signals import STARTUP

COMMANDS = ("run", "replay", "simulate", "evaluate", "demo", "check", "calibrate", "tune", "bench",
            "benchmark", "batch")


def _config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=cliargs.path, help="TOML config file")
    p.add_argument("--dbc", type=cliargs.path, action="append",
                   help="vehicle DBC file (repeatable; replaces the config's list)")
    p.add_argument("--preset", type=cliargs.name, help="vehicle preset (see README)")
    p.add_argument("--profile", choices=PROFILES, help="estimator profile (default: the config's)")


def load(args: argparse.Namespace, **extra: dict[str, Any]) -> Config:
    """The config with this command line's overrides (CLI > file > preset > default)."""
    overrides: dict[str, dict[str, Any]] = {k: dict(v) for k, v in extra.items()}
    if args.profile:
        overrides.setdefault("filter", {})["profile"] = args.profile
    if args.dbc:
        overrides["dbc"] = {"files": [str(p) for p in args.dbc]}
    return load_config(args.config, preset=args.preset, overrides=overrides)


def _cmd_run(args: argparse.Namespace) -> int:
    from slope_daemon.service.daemon import run_service

    bus: dict[str, Any] = {}
    if args.iface is not None:
        bus["channel"] = args.iface
    if args.bustype is not None:
        bus["interface"] = args.bustype
    if args.listen_only:
        cliargs.stdout()  # where the estimates go
    cfg = load(args, bus=bus)
    code: int = run_service(cfg, listen_only=args.listen_only, allow_id_collision=args.allow_id_collision,
                       config_loader=lambda: load(args, bus=bus))
    return code


def inputs_of(args: argparse.Namespace, cfg: Config | None = None) -> list[Path]:
    """Every file a command reads (log, --config, the DBC files, --truth, --reference, the preset): what its
    outputs must not be (:func:`~slope_daemon.outputs.check_outputs`)."""
    from slope_daemon import resources

    paths = [getattr(args, name, None) for name in ("log", "config", "truth", "reference")]
    if cfg is not None:
        paths += list(cfg.dbc_files)
        if cfg.preset:
            paths.append(resources.preset_dir() / f"{cfg.preset}.toml")
    return [p for p in paths if isinstance(p, Path)]


def _cmd_replay(args: argparse.Namespace) -> int:
    from slope_daemon.tools.reference import load_reference
    from slope_daemon.tools.replay import run_replay

    cliargs.check_output(args.out)
    if args.truth:
        cliargs.stdout()  # where the metrics go: known before the estimates are written
    cfg = load(args)
    reference = load_reference(args.truth) if args.truth else None  # refused before anything is written
    if reference is not None and writes_through(args.out):
        raise UsageError(f"--truth reads the estimates back from --out, which must be a file ({args.out} "
                         "is a FIFO or device)")
    metrics = None
    with atomic_output(args.out, inputs_of(args, cfg)) as out:
        if args.smooth:
            from slope_daemon.tools.smooth import run_smooth

            summary = run_smooth(cfg, args.log, out, channel=args.channel)
        else:
            summary = run_replay(cfg, args.log, out, channel=args.channel).summary()
        if reference is not None:
            from slope_daemon.tools.evaluate import run_evaluate

            out.flush()
            metrics = run_evaluate(out.name, reference)  # before the estimates replace anything
    print(summary, file=sys.stderr)
    if metrics is not None:
        cliargs.print_result(metrics)
    return 0


def _known(option: str, what: str, names: Sequence[str], known: Sequence[str]) -> None:
    """A UsageError for the first of ``names`` (values of ``option``) that is not in ``known``."""
    for name in names:
        if name not in known:
            raise UsageError(f"{option}: unknown {what} {name!r} (known: {', '.join(known)})")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from slope_daemon.sim import SCENARIOS, run_simulate

    _known("--scenario", "scenario", [args.scenario], tuple(SCENARIOS))
    cliargs.check_output(args.log)
    cliargs.check_output(args.truth)
    run_simulate(args.scenario, args.seed, args.log, args.truth, args.channel)
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from slope_daemon.tools.evaluate import run_evaluate

    cliargs.print_result(run_evaluate(args.estimates, args.truth))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from slope_daemon.tools.demo import run_demo

    code: int = run_demo(iface=args.iface, seed=args.seed, profile=args.profile or "default")
    return code


def _cmd_check(args: argparse.Namespace) -> int:
    from slope_daemon.tools.check import run_check

    cliargs.print_result(run_check(load(args), args.log, channel=args.channel))
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from slope_daemon.tools.calibrate import run_calibrate

    cliargs.stdout()  # where the report goes: known before the config is written
    cfg = load(args)
    report = run_calibrate(cfg, args.log, args.out, channel=args.channel, inputs=inputs_of(args, cfg),
                           reference=args.reference, write_delay=not args.keep_speed_delay)
    cliargs.print_result(report)
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from slope_daemon.tools.tune import run_tune

    cliargs.print_result(run_tune(load(args), args.log, args.truth, channel=args.channel))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from slope_daemon.bench.run import run_bench

    cliargs.print_result(run_bench(quick=args.quick))
    return 0


def _cmd_real_benchmark(args: argparse.Namespace) -> int:
    from slope_daemon.tools.manifest import load_manifest
    from slope_daemon.tools.realbench import PROFILES as REAL_PROFILES
    from slope_daemon.tools.realbench import run_real_benchmark

    manifest = load_manifest(args.real)  # its own errors first (exit 3, 4, 9), as for a config
    for given, option in ((args.scenarios, "--scenarios"), (args.no_calibration, "--no-calibration")):
        if given:
            raise UsageError(f"{option}: not with --real (the real drives are uncalibrated, per manifest)")
    if args.drives:
        manifest = manifest.select(tuple(args.drives.split(",")))
    if args.ablation:
        for given, option in ((args.profiles, "--profiles"), (args.plot, "--plot")):
            if given:
                raise UsageError(f"{option}: not with --real --ablation (it runs default's variants)")
        from slope_daemon.tools.realablation import run_real_ablation

        cliargs.print_result(run_real_ablation(manifest, jobs=args.jobs))
        return 0
    profiles = tuple(args.profiles.split(",")) if args.profiles else REAL_PROFILES
    _known("--profiles", "profile", profiles, PROFILES)
    if args.plot:
        from slope_daemon.tools.plot import require_matplotlib

        require_matplotlib()
        check_outputs([args.plot], [args.real])  # before the drives run, not after
    cliargs.print_result(run_real_benchmark(manifest, profiles, jobs=args.jobs))
    if args.plot:
        from slope_daemon.tools.plot import plot_real

        drive = next((d for d in manifest.drives if d.plot), manifest.drives[0])
        plot_real(drive, args.plot)
        cliargs.print_result(f"plot: {args.plot} ({drive.name})")
    return 0


def _cmd_benchmark(args: argparse.Namespace) -> int:
    if args.real is not None:
        return _cmd_real_benchmark(args)
    if args.drives:
        raise UsageError("--drives: only with --real MANIFEST")
    from slope_daemon.sim import SCENARIOS
    from slope_daemon.tools.benchmark import PROFILES as BENCH_PROFILES
    from slope_daemon.tools.benchmark import SUITE, run_benchmark

    suite: tuple[str, ...] = SUITE
    suite_profiles: tuple[str, ...] = BENCH_PROFILES
    if args.fleet is not None:
        from slope_daemon.tools.fleet import FLEET_PROFILES, FLEET_SCENARIOS

        suite, suite_profiles = FLEET_SCENARIOS, FLEET_PROFILES
        if args.ablation or args.plot:
            raise UsageError("--fleet: not with --ablation or --plot")
    scenarios = tuple(args.scenarios.split(",")) if args.scenarios else suite
    profiles = tuple(args.profiles.split(",")) if args.profiles else suite_profiles
    _known("--scenarios", "scenario", scenarios, tuple(SCENARIOS))
    _known("--profiles", "profile", profiles, PROFILES)
    if args.fleet is not None:
        from slope_daemon.tools.fleet import run_fleet

        cliargs.print_result(run_fleet(args.fleet, scenarios, profiles, jobs=args.jobs,
                                       calibrated=not args.no_calibration, fleet_seed=args.fleet_seed))
        return 0
    if args.plot:
        check_outputs([args.plot])  # before the suite runs, not after
    if args.ablation:
        from slope_daemon.tools.ablation import run_ablation

        cliargs.print_result(run_ablation(seeds=args.seeds, jobs=args.jobs, scenarios=scenarios))
        return 0
    calibrator = None
    if not args.no_calibration:
        from slope_daemon.tools.calibrate import sim_calibrator

        calibrator = sim_calibrator
    table = run_benchmark(scenarios, args.seeds, profiles, jobs=args.jobs, calibrator=calibrator)
    cliargs.print_result(table)
    if args.plot:
        from slope_daemon.tools.plot import plot_run

        plot_run("garage-ramp", 1, args.plot, calibrator)
        cliargs.print_result(f"plot: {args.plot}")
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from slope_daemon.errors import BatchError
    from slope_daemon.tools.batch import Settings, markdown, run_batch

    cliargs.stdout()  # where the summary goes: known before any log runs
    if args.config is not None or args.preset or args.dbc:
        from slope_daemon.pipeline.core import build_pipeline

        build_pipeline(load(args))  # the command line's config and DBC: one line before any log (exit 3-6)
    settings = Settings(args.config, args.preset, tuple(args.dbc or ()), args.profile)
    run = run_batch(args.source, args.out, settings, jobs=args.jobs, scheduler=args.scheduler,
                    compare_dir=args.compare)
    cliargs.print_result(markdown(run))
    if run.failed:
        raise BatchError(f"batch: {len(run.failed)} of {len(run.results)} logs failed (each one's error is "
                         f"its line in {args.out / 'summary.csv'}); the others are done: run again to resume")
    return 0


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
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("replay", help="run a CAN log through the daemon's pipeline, write estimates CSV")
    p.add_argument("log", type=cliargs.path)
    _config_args(p)
    p.add_argument("--channel", type=cliargs.channel, help="keep only frames of this channel (e.g. can0)")
    p.add_argument("--out", type=cliargs.path, required=True, help="estimates CSV to write")
    p.add_argument("--truth", type=cliargs.path, help="truth CSV: also print the metrics")
    p.add_argument("--smooth", action="store_true",
                   help="offline fixed-interval (RTS) smoother instead of the causal filter: no delay")
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("simulate", help="write a simulated drive (candump log + truth CSV)")
    p.add_argument("--scenario", type=cliargs.name, required=True)
    p.add_argument("--seed", type=cliargs.SEED, default=1)
    p.add_argument("--log", type=cliargs.path, required=True)
    p.add_argument("--truth", type=cliargs.path, required=True)
    p.add_argument("--channel", type=cliargs.channel, default="can0", help="the channel written in the log")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("evaluate", help="metrics of an estimates CSV against a truth CSV")
    p.add_argument("estimates", type=cliargs.path)
    p.add_argument("truth", type=cliargs.path)
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("demo", help="the live service on a virtual bus fed by the simulator")
    p.add_argument("--iface", type=cliargs.channel,
                   help="use this real interface (e.g. vcan0) instead of python-can's virtual bus")
    p.add_argument("--seed", type=cliargs.SEED, default=1)
    p.add_argument("--profile", choices=PROFILES)
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("check", help="inspect a log: rates, units, sign, gravity, stuck, validity",
                       description="Inspect a log with a configuration: rates, ranges, units, "
                                   "accelerometer sign, gravity, stuck values, validity flags, frame "
                                   "formats, and the estimate.")
    p.add_argument("log", type=cliargs.path)
    _config_args(p)
    p.add_argument("--channel", type=cliargs.channel, help="keep only frames of this channel (e.g. can0)")
    p.set_defaults(func=_cmd_check)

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
    p.set_defaults(func=_cmd_calibrate)

    p = sub.add_parser("tune", help="the paper's parameter study on a log (R1, R/Q, adaptive N and p)")
    p.add_argument("log", type=cliargs.path)
    _config_args(p)
    p.add_argument("--channel", type=cliargs.channel, help="keep only frames of this channel (e.g. can0)")
    p.add_argument("--truth", type=cliargs.path,
                   help="truth CSV (else only the noise/delay trade-off is shown)")
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser("bench", help="what the daemon costs here: per stage, per frame, CPU, RSS")
    p.add_argument("--quick", action="store_true", help="few iterations (a smoke run)")
    p.set_defaults(func=_cmd_bench)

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
    p.set_defaults(func=_cmd_benchmark)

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
    p.set_defaults(func=_cmd_batch)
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
    if args.func is not _cmd_run and STARTUP.restore():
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
