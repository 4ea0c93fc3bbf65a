"""The live daemon's entry points: ``slope-daemon [run]``.

The loop itself is :class:`Service` (in :mod:`.loop`); this module builds what it runs from
the configuration, checks the output ID, installs the signal handlers and turns the outcome into an exit
code. (``slope-daemon demo`` is an offline tool, :mod:`slope_daemon.tools.demo`, built on this one.)
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType

from slope_daemon.canio.bus import BusFactory, BusOptions, open_bus
from slope_daemon.canio.dbc import VehicleDbc, load_vehicle
from slope_daemon.canio.encode import Encoder
from slope_daemon.config import Config
from slope_daemon.errors import EXIT_BUG, EXIT_OK, ConfigError, IdCollisionError, SlopeError
from slope_daemon.pipeline.core import Pipeline, build_pipeline
from slope_daemon.service.loop import Service
from slope_daemon.service.reload import Runtime
from slope_daemon.service.sdnotify import SdNotifier
from slope_daemon.service.signals import STARTUP

log = logging.getLogger(__name__)


def check_output_id(encoder: Encoder, vehicle: VehicleDbc, input_keys: list[tuple[int, bool]]) -> None:
    """:class:`IdCollisionError` when our output frame would impersonate a vehicle message or an input."""
    ours = (encoder.frame_id, encoder.is_extended_id)
    shown = f"0x{encoder.frame_id:X}"
    for path, db in vehicle.databases:
        for msg in db.messages:
            if (msg.frame_id, bool(msg.is_extended_frame)) == ours:
                raise IdCollisionError(f"[output] frame_id: output ID {shown} collides with {msg.name} in "
                                       f"{path} (use another frame_id, or --allow-id-collision)")
    if ours in input_keys:
        raise IdCollisionError(f"[output] frame_id: output ID {shown} is also an input ID (use another "
                               f"frame_id, or --allow-id-collision)")


def build_runtime(cfg: Config, *, listen_only: bool = False, allow_id_collision: bool = False) -> Runtime:
    """Resolve ``cfg`` into what :class:`Service` runs (DBC files, signals, encoder, bus options)."""
    vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    try:
        pipeline: Pipeline = build_pipeline(cfg, vehicle)
        encoder = Encoder(message=cfg.output.message, frame_id=cfg.output.frame_id)
        if not allow_id_collision:
            check_output_id(encoder, vehicle, pipeline.decoder.keys)
    finally:
        _release(vehicle)
    bus = BusOptions(interface=cfg.bus.interface, channel=cfg.bus.channel, fd=cfg.bus.fd,
                     bitrate=cfg.bus.bitrate, listen_only=listen_only)
    return Runtime(pipeline, encoder, bus, cfg)


def _release(vehicle: VehicleDbc) -> None:
    """Free the vehicle's databases a message at a time (the decoder keeps the messages it uses). Dropped
    at once, a 10 000-message database is freed in one go, holding the GIL for several output periods: the
    loop publishing beside a reload's build would wait that long."""
    for _path, db in vehicle.databases:
        messages = list(db.messages)
        db.messages.clear()
        db.refresh()
        while messages:
            messages.pop()


@contextmanager
def signals_stop(svc: Service) -> Iterator[None]:
    """While inside: SIGTERM/SIGINT stop ``svc``, SIGHUP reloads it (main thread only; else a no-op). A
    SIGHUP during start-up (see :mod:`.signals`) reloads it once it runs; a stop during start-up whose
    ``SystemExit`` was swallowed stops it before it runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_stop(signum: int, frame: FrameType | None) -> None:
        svc.signal_stop()

    def on_hup(signum: int, frame: FrameType | None) -> None:
        svc.signal_reload()

    old = {sig: signal.signal(sig, handler) for sig, handler in
           ((signal.SIGTERM, on_stop), (signal.SIGINT, on_stop), (signal.SIGHUP, on_hup))}
    stop, hup = STARTUP.hand_over()
    if stop:  # its SystemExit was swallowed (see .signals): the service stops before its first turn
        log.info("SIGTERM/SIGINT during start-up: stopping")
        svc.signal_stop()
    elif hup:
        log.info("SIGHUP during start-up: reloading the configuration now")
        svc.signal_reload()
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def serve(svc: Service) -> int:
    """Run ``svc`` under the signal handlers: 0 after a stop, 1 (logged) after an internal error.
    A :class:`SlopeError` at start-up (bad config, DBC, bus type) propagates to the CLI."""
    with signals_stop(svc):
        if svc.stopping:  # a stop taken over from the start-up: do not open the bus only to close it
            return EXIT_OK
        try:
            svc.run()
        except SlopeError:
            raise
        except Exception as exc:
            log.critical("internal error, exiting: %s: %s", type(exc).__name__, exc, exc_info=True)
            return EXIT_BUG
    return EXIT_OK


def runtime_builder(cfg: Config, *, listen_only: bool = False, allow_id_collision: bool = False,
                    config_loader: Callable[[], Config] | None = None) -> Callable[[], Runtime]:
    """The build :class:`Service` calls: the runtime of ``cfg`` first (built now: its errors propagate),
    then on each reload the runtime of ``config_loader()`` (the same command-line overrides; without it,
    ``cfg`` again). A reload's failure that is not a :class:`SlopeError` (a config nested too deep, a device
    read as a DBC, ...) becomes a :class:`ConfigError` naming the files it was reading."""
    first: Runtime | None = build_runtime(cfg, listen_only=listen_only, allow_id_collision=allow_id_collision)

    def build() -> Runtime:
        nonlocal first
        if first is not None:
            rt, first = first, None
            return rt
        try:
            new_cfg = config_loader() if config_loader is not None else cfg
        except SlopeError:
            raise
        except Exception as exc:
            raise ConfigError(f"{cfg.source}: cannot load: {type(exc).__name__}: {exc}") from exc
        try:
            return build_runtime(new_cfg, listen_only=listen_only, allow_id_collision=allow_id_collision)
        except SlopeError:
            raise
        except Exception as exc:
            files = ", ".join(str(p) for p in new_cfg.dbc_files)
            raise ConfigError(f"{new_cfg.source} (DBC {files}): cannot load: {type(exc).__name__}: "
                              f"{exc}") from exc

    return build


def run_service(cfg: Config, *, listen_only: bool = False, allow_id_collision: bool = False,
                config_loader: Callable[[], Config] | None = None, notifier: SdNotifier | None = None,
                bus_factory: BusFactory = open_bus) -> int:
    """``slope-daemon run``: serve until SIGTERM/SIGINT; exit code (see :func:`runtime_builder`)."""
    build = runtime_builder(cfg, listen_only=listen_only, allow_id_collision=allow_id_collision,
                            config_loader=config_loader)
    files = ", ".join(str(p) for p in cfg.dbc_files)
    svc = Service(build, notifier=notifier if notifier is not None else SdNotifier(), bus_factory=bus_factory,
                  reload_what=f"{cfg.source} (DBC {files})")
    return serve(svc)
