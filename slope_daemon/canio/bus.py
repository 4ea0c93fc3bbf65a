"""The bus adapter: opening the CAN bus, its filters, what its error frames mean, and which errors mean what.

The pipeline knows no bus encoding: data frames go to it as they come, an error frame is turned into a
:class:`~slope_daemon.records.BusEvent` here (:func:`bus_event`), by the live service and by replay alike,
and the filters are built here from the pipeline's input keys and our output key (:func:`input_filters`).

On SocketCAN the input filters go to the kernel (``CAN_RAW_FILTER``), so frames we do not use are not even
copied to us; error frames are enabled separately by python-can (``CAN_RAW_ERR_FILTER`` = all classes,
unless ``ignore_rx_error_frames``), independently of the ID filters, so bus-off and controller-restart
error frames still arrive. Our own transmissions are not looped back to us (``receive_own_messages=False``).

The error classes read by :func:`bus_event` are SocketCAN's encoding (``linux/can/error.h``: the class bits
in the error frame's ID), which python-can's ``socketcan`` interface delivers as ``is_error_frame`` frames
and candump logs record (``virtual`` passes frames through unchanged). Other python-can interfaces (pcan,
kvaser, vector, ...) deliver their driver's error frames with ``is_error_frame`` set but with IDs in the
driver's own encoding: there they are counted, not read (:attr:`BusOptions.reads_error_classes`), and the
service reads the controller's state instead (:class:`StateWatch`, ``BusABC.state == BusState.ERROR`` is a
bus-off: ixxat reports it; an interface whose ``state`` cannot tell, the base class always says ``ACTIVE``,
shows a bus-off only as an exception from ``recv``/``send``, which the service handles as a lost bus,
closed and reopened, which ends a bus-off). Replayed logs are read as SocketCAN's (candump records them).
"""

from __future__ import annotations

import errno
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import can

from slope_daemon.errors import BusError
from slope_daemon.records import BusEvent

CAN_EFF_FLAG = 0x80000000  # SocketCAN's flags in a filter's can_id/can_mask
CAN_RTR_FLAG = 0x40000000
CAN_ERR_BUSOFF = 0x040  # SocketCAN error classes, in the error frame's arbitration id
CAN_ERR_RESTARTED = 0x100
ERROR_CLASS_INTERFACES = frozenset(("socketcan", "virtual"))  # error frames as linux/can/error.h has them

IFNAME_MAX_BYTES = 15  # IFNAMSIZ - 1: a SocketCAN channel is a Linux interface name

# errno values that mean "the interface is gone or down": close, retry every second.
LINK_ERRNOS = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF, errno.ENETUNREACH,
                         errno.EAFNOSUPPORT})


@dataclass(frozen=True)
class BusOptions:
    interface: str = "socketcan"  # python-can interface type (--bustype)
    channel: str = "can0"  # --iface
    fd: bool = False  # open for CAN FD frames
    bitrate: int | None = None  # bit/s, for interfaces that set it themselves (not socketcan)
    listen_only: bool = False  # never transmit; estimates go to stdout as CSV

    @property
    def reads_error_classes(self) -> bool:
        """Its error frames carry SocketCAN's error classes (else bus-off comes from :class:`StateWatch`)."""
        return self.interface in ERROR_CLASS_INTERFACES


Filters = Sequence[dict[str, Any]]
BusFactory = Callable[[BusOptions, Filters], can.BusABC]


def input_filters(keys: Iterable[tuple[int, bool]],
                  output: tuple[int, bool] | None = None) -> list[dict[str, Any]]:
    """python-can ``can_filters`` for exactly the (arbitration id, is_extended) ``keys`` (the kernel's
    single-ID fast path), data frames of that ID format only, and for our ``output`` key too: our own
    transmissions are not looped back to us, so a frame with it is another node on our output ID, which the
    service must see (counted and reported, never decoded as an input)."""
    out = []
    for can_id, ext in dict.fromkeys([*keys, *([] if output is None else [output])]):
        mask = (0x1FFFFFFF if ext else 0x7FF) | CAN_EFF_FLAG | CAN_RTR_FLAG
        # the plain ID: python-can adds CAN_EFF_FLAG for SocketCAN itself ("extended"), and software
        # filters (virtual, pcan, ...) compare it with the arbitration id, which never has the flag
        out.append({"can_id": can_id, "can_mask": mask, "extended": ext})
    return out


def bus_event(error_frame: can.Message, classes: bool = True) -> BusEvent:
    """What an error frame (``is_error_frame``) says, read as SocketCAN's error classes (see above);
    ``classes=False`` (another driver's encoding): counted as an error frame, its ID not read."""
    if not classes:
        return BusEvent()
    err_class = error_frame.arbitration_id
    return BusEvent(bus_off=bool(err_class & CAN_ERR_BUSOFF), restarted=bool(err_class & CAN_ERR_RESTARTED))


class StateWatch:
    """Bus-off from the controller's state (``BusABC.state``), for interfaces whose error frames are not
    SocketCAN's: ``BusState.ERROR`` is a bus-off, any other state after it a restart. An interface that
    cannot tell (the base class always says ``ACTIVE``) never reports one."""

    def __init__(self) -> None:
        self.off = False

    def poll(self, bus: can.BusABC) -> BusEvent | None:
        """The change since the last poll, if any."""
        try:
            off = bus.state is can.BusState.ERROR
        except (NotImplementedError, can.CanError, OSError):  # a driver that cannot say now
            return None
        if off == self.off:
            return None
        self.off = off
        return BusEvent(bus_off=off, restarted=not off, error_frame=False)


def open_bus(opts: BusOptions, filters: Filters) -> can.BusABC:
    """Open the bus. :class:`BusError` for a configuration that can never work (unknown interface type, its
    driver or driver library not installed, settings it refuses); :class:`can.CanError`/:class:`OSError`
    with an OS error number for one that may work later (interface absent or down)."""
    if opts.interface == "socketcan" and len(opts.channel.encode()) > IFNAME_MAX_BYTES:
        raise BusError(f"--iface {opts.channel}: longer than a Linux interface name can be "
                       f"({IFNAME_MAX_BYTES} bytes), so it can never appear")
    kwargs: dict[str, Any] = {"receive_own_messages": False, "fd": opts.fd}
    if opts.bitrate is not None:
        kwargs["bitrate"] = opts.bitrate
    try:
        return can.Bus(interface=opts.interface, channel=opts.channel, can_filters=list(filters), **kwargs)
    except can.CanInterfaceNotImplementedError as exc:
        raise BusError(f"--bustype {opts.interface}: {exc}") from exc
    except (TypeError, ValueError) as exc:  # the interface wants other settings (host/port, a bitrate...)
        raise BusError(f"--bustype {opts.interface} --iface {opts.channel}: cannot be opened with these "
                       f"settings ({exc})") from exc
    except (ImportError, NameError) as exc:  # python-can's drivers import their vendor module only now, and
        # some (kvaser) call functions that are defined only when the vendor library loaded
        raise BusError(f"--bustype {opts.interface}: its driver is not installed ({exc})") from exc
    except OSError as exc:
        if exc.errno is None:  # not the OS about the interface: a driver's library that cannot be loaded
            raise BusError(f"--bustype {opts.interface}: driver library cannot be loaded: {exc}") from exc
        raise


def error_errno(exc: BaseException) -> int | None:
    """The OS error number behind a python-can or OS error, if any."""
    if isinstance(exc, can.CanError) and exc.error_code is not None:
        return int(exc.error_code)
    if isinstance(exc, OSError):
        return exc.errno
    cause = exc.__cause__
    return error_errno(cause) if cause is not None else None


def is_queue_full(exc: BaseException) -> bool:
    """The transmit queue is full (ENOBUFS, or python-can's "Transmit buffer full"): drop the frame."""
    code = error_errno(exc)
    return code in (errno.ENOBUFS, errno.EAGAIN) or (code is None and "buffer full" in str(exc).lower())


def is_link_error(exc: BaseException) -> bool:
    """The interface is down or gone: close the bus and retry."""
    return error_errno(exc) in LINK_ERRNOS
