"""canio/bus.py: the bus adapter's filters (kernel and python-can software filters), own frames not looped
back, error frames as events, what opening an interface without its driver gives."""

from __future__ import annotations

import can
import pytest

from slope_daemon.canio.bus import (
    IFNAME_MAX_BYTES,
    BusOptions,
    bus_event,
    error_errno,
    input_filters,
    open_bus,
)
from slope_daemon.errors import BusError
from slope_daemon.records import BusEvent

INPUTS = [(0x130, False), (0x1A4, False)]


def test_filters_cover_exactly_the_input_ids_as_data_frames() -> None:
    filters = input_filters(INPUTS)
    assert sorted(f["can_id"] for f in filters) == [0x130, 0x1A4]
    assert all(f["can_mask"] == 0x7FF | 0x80000000 | 0x40000000 and f["extended"] is False for f in filters)
    (ext,) = input_filters([(0x18FEF100, True)])
    assert ext == {"can_id": 0x18FEF100, "can_mask": 0x1FFFFFFF | 0x80000000 | 0x40000000, "extended": True}


def test_filters_also_work_as_python_can_software_filters() -> None:
    """Interfaces without hardware filters (virtual, pcan, ...) apply can_filters in python-can itself:
    an extended input ID must pass there too, and only the frame format it was configured for."""
    bus = can.Bus(interface="virtual", channel="filters-test", receive_own_messages=True)
    try:
        bus.set_filters(input_filters([*INPUTS, (0x18FEF100, True)]))  # type: ignore[arg-type]
        assert bus._matches_filters(can.Message(arbitration_id=0x18FEF100, is_extended_id=True))
        assert bus._matches_filters(can.Message(arbitration_id=0x130, is_extended_id=False))
        assert not bus._matches_filters(can.Message(arbitration_id=0x130, is_extended_id=True))
        assert not bus._matches_filters(can.Message(arbitration_id=0x131, is_extended_id=False))
    finally:
        bus.shutdown()


OUTPUTS = [(0x3F0, False), (0x7FF, False), (0x18FEF100, True), (0x3F0, True), *INPUTS,
           *((i, not e) for i, e in INPUTS)]


@pytest.mark.parametrize("output", OUTPUTS)
def test_filters_also_let_our_output_id_in_once(output: tuple[int, bool]) -> None:
    """Our output key passes too (another node on it must be seen), once even when it is also an input
    (an allowed collision), and only in its own ID format."""
    filters = input_filters(INPUTS, output)
    assert [(f["can_id"], f["extended"]) for f in filters] == list(dict.fromkeys([*INPUTS, output]))
    assert filters[:len(INPUTS)] == input_filters(INPUTS)
    bus = can.Bus(interface="virtual", channel="filters-out-test", receive_own_messages=True)
    try:
        bus.set_filters(filters)  # type: ignore[arg-type]
        can_id, ext = output
        assert bus._matches_filters(can.Message(arbitration_id=can_id, is_extended_id=ext))
        assert bus._matches_filters(can.Message(arbitration_id=can_id, is_extended_id=not ext)) == (
            (can_id, not ext) in INPUTS)
    finally:
        bus.shutdown()


@pytest.mark.parametrize("output", OUTPUTS[:3])
def test_our_own_frames_do_not_come_back_another_nodes_do(output: tuple[int, bool]) -> None:
    """What the service relies on to tell another node on our output ID: the bus it opens does not deliver
    its own transmissions (the virtual interface here, as SocketCAN in the vcan tier)."""
    channel = f"own-{output[0]:x}-{output[1]}"
    ours = open_bus(BusOptions(interface="virtual", channel=channel), input_filters(INPUTS, output))
    other = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        frame = can.Message(arbitration_id=output[0], is_extended_id=output[1], data=bytes(8))
        ours.send(frame)
        assert ours.recv(0.0) is None
        assert other.recv(0.0) is not None
        other.send(frame)
        got = ours.recv(0.0)
        assert got is not None and (got.arbitration_id, got.is_extended_id) == output
    finally:
        ours.shutdown()
        other.shutdown()


@pytest.mark.parametrize(("err_class", "event"), [
    (0x040, BusEvent(bus_off=True)),  # CAN_ERR_BUSOFF
    (0x100, BusEvent(restarted=True)),  # CAN_ERR_RESTARTED
    (0x140, BusEvent(bus_off=True, restarted=True)),
    (0x004, BusEvent()),  # CAN_ERR_CRTL (controller problems): counted, no state change
    (0x1FFFFFFF & ~0x140, BusEvent()),
])
def test_socketcan_error_classes_become_bus_events(err_class: int, event: BusEvent) -> None:
    frame = can.Message(timestamp=1.0, arbitration_id=err_class, is_error_frame=True, dlc=8)
    assert bus_event(frame) == event


@pytest.mark.parametrize("interface", sorted(set(can.interfaces.VALID_INTERFACES) - {"virtual"}))
def test_opening_any_interface_fails_as_a_bus_error_or_a_retryable_os_error(interface: str) -> None:
    """Every python-can interface type, with whatever drivers this machine has: opening either works, or
    fails as a BusError (no driver, no driver library, settings it refuses: exit 8 at start), or as an error
    with an OS error number that the service retries (the interface is absent or down). Never an
    ImportError/NameError from the driver, nor an errno-less OSError that would be retried for ever."""
    try:
        bus = open_bus(BusOptions(interface=interface, channel="0"), input_filters(INPUTS))
    except BusError as exc:
        assert f"--bustype {interface}" in str(exc)
        return
    except (can.CanError, OSError) as exc:
        assert error_errno(exc) is not None, f"{interface}: {type(exc).__name__}: {exc}"
        return
    bus.shutdown()


def test_a_missing_driver_library_is_a_bus_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """The three ways python-can's drivers say their vendor part is missing, as they reach open_bus."""
    for exc in (ImportError("Please install python-ics"), NameError("name 'canGetNumberOfChannels' is not "
                                                                     "defined"),
                OSError("pcanbasic library not found.")):
        def fail(*args: object, _exc: BaseException = exc, **kwargs: object) -> can.BusABC:
            raise _exc

        monkeypatch.setattr(can, "Bus", fail)
        with pytest.raises(BusError, match="--bustype pcan"):
            open_bus(BusOptions(interface="pcan", channel="0"), [])
    monkeypatch.setattr(can, "Bus", lambda *a, **k: (_ for _ in ()).throw(OSError(19, "No such device")))
    with pytest.raises(OSError):  # the interface is absent: the service retries
        open_bus(BusOptions(interface="socketcan", channel="can9"), [])


@pytest.mark.parametrize("extra", [1, 2, 40])
def test_a_socketcan_name_no_interface_can_have_is_a_bus_error(extra: int) -> None:
    """Not retried for ever: a Linux interface name has at most 15 bytes."""
    with pytest.raises(BusError, match="longer than a Linux interface name"):
        open_bus(BusOptions(interface="socketcan", channel="c" * (IFNAME_MAX_BYTES + extra)), [])
