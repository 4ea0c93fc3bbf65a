"""What each command of the command line does, from its parsed arguments (:mod:`.cli` parses them).

One function per command, named after it; each loads the config with the command line's overrides
(:func:`load`: CLI > file > preset > default), checks its outputs before it reads anything, calls its
tool and prints the result. Errors are raised as :class:`~slope_daemon.errors.SlopeError` and become
the exit code in :func:`.cli.main`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from slope_daemon import cliargs
from slope_daemon.config import PROFILES, Config, load_config
from slope_daemon.errors import UsageError
from slope_daemon.outputs import atomic_output, check_outputs, writes_through


def load(args: argparse.Namespace, **extra: dict[str, Any]) -> Config:
    """The config with this command line's overrides (CLI > file > preset > default)."""
    overrides: dict[str, dict[str, Any]] = {k: dict(v) for k, v in extra.items()}
    if args.profile:
        overrides.setdefault("filter", {})["profile"] = args.profile
    if args.dbc:
        overrides["dbc"] = {"files": [str(p) for p in args.dbc]}
    return load_config(args.config, preset=args.preset, overrides=overrides)


def run(args: argparse.Namespace) -> int:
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


def replay(args: argparse.Namespace) -> int:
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


def simulate(args: argparse.Namespace) -> int:
    from slope_daemon.sim import SCENARIOS, run_simulate

    _known("--scenario", "scenario", [args.scenario], tuple(SCENARIOS))
    cliargs.check_output(args.log)
    cliargs.check_output(args.truth)
    run_simulate(args.scenario, args.seed, args.log, args.truth, args.channel)
    return 0


def evaluate(args: argparse.Namespace) -> int:
    from slope_daemon.tools.evaluate import run_evaluate

    cliargs.print_result(run_evaluate(args.estimates, args.truth))
    return 0


def demo(args: argparse.Namespace) -> int:
    from slope_daemon.tools.demo import run_demo

    code: int = run_demo(iface=args.iface, seed=args.seed, profile=args.profile or "default")
    return code


def check(args: argparse.Namespace) -> int:
    from slope_daemon.tools.check import run_check

    cliargs.print_result(run_check(load(args), args.log, channel=args.channel))
    return 0


def calibrate(args: argparse.Namespace) -> int:
    from slope_daemon.tools.calibrate import run_calibrate

    cliargs.stdout()  # where the report goes: known before the config is written
    cfg = load(args)
    report = run_calibrate(cfg, args.log, args.out, channel=args.channel, inputs=inputs_of(args, cfg),
                           reference=args.reference, write_delay=not args.keep_speed_delay)
    cliargs.print_result(report)
    return 0


def tune(args: argparse.Namespace) -> int:
    from slope_daemon.tools.tune import run_tune

    cliargs.print_result(run_tune(load(args), args.log, args.truth, channel=args.channel))
    return 0


def bench(args: argparse.Namespace) -> int:
    from slope_daemon.bench.run import run_bench

    cliargs.print_result(run_bench(quick=args.quick))
    return 0


def _real_benchmark(args: argparse.Namespace) -> int:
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


def benchmark(args: argparse.Namespace) -> int:
    if args.real is not None:
        return _real_benchmark(args)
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


def batch(args: argparse.Namespace) -> int:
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
