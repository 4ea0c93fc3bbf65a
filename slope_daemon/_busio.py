"""Opening the CAN bus and telling which errors mean what (for :mod:`slope_daemon.service`).

On SocketCAN the input filters go to the kernel (``CAN_RAW_FILTER``), so frames we do not use are not even
copied to us; error frames are enabled separately by python-can (``CAN_RAW_ERR_FILTER`` = all classes,
unless ``ignore_rx_error_frames``), independently of the ID filters, so bus-off and controller-restart
error frames still arrive. Our own transmissions are not looped back to us (``receive_own_messages=False``).
"""

from __future__ import annotations

import errno
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import can

from .errors import BusError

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


Filters = Sequence[dict[str, Any]]
BusFactory = Callable[[BusOptions, Filters], can.BusABC]


def open_bus(opts: BusOptions, filters: Filters) -> can.BusABC:
    """Open the bus. :class:`BusError` for a configuration that can never work (unknown interface type);
    :class:`can.CanError`/:class:`OSError` for one that may work later (interface absent or down)."""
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
