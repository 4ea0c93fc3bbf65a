"""Smoke tests of the vcan tier itself: SocketCAN, kernel filters, can-utils and two isolated interfaces."""

from __future__ import annotations

import itertools
import subprocess
import time
from pathlib import Path

import can
import pytest

pytestmark = pytest.mark.vcan

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
STD_EXACT = 0x7FF | CAN_EFF_FLAG | CAN_RTR_FLAG  # exactly this standard data frame id


def recv_all(bus: can.BusABC, quiet_s: float = 0.2) -> list[can.Message]:
    out: list[can.Message] = []
    while (m := bus.recv(timeout=quiet_s)) is not None:
        out.append(m)
    return out


def test_python_can_roundtrip_with_kernel_timestamps(vcan0: str, bus0: can.BusABC) -> None:
    with can.Bus(interface="socketcan", channel=vcan0) as tx:
        before = time.time()
        tx.send(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False))
        m = bus0.recv(timeout=1.0)
    assert m is not None
    assert (m.arbitration_id, bytes(m.data), m.is_extended_id) == (0x123, b"\x01\x02\x03", False)
    assert m.channel == vcan0
    # SO_TIMESTAMP(NS) from the kernel: wall clock at reception, not 0 and not python's later clock read
    assert before - 0.01 <= m.timestamp <= time.time() + 0.01


def test_kernel_filter_passes_only_the_exact_id(vcan0: str) -> None:
    flt = [{"can_id": 0x3F0, "can_mask": STD_EXACT, "extended": False}]
    with (
        can.Bus(interface="socketcan", channel=vcan0, can_filters=flt) as rx,
        can.Bus(interface="socketcan", channel=vcan0) as tx,
    ):
        for arb, ext, rtr in [
            (0x3F1, False, False),
            (0x3F0, True, False),
            (0x3F0, False, True),
            (0x7F0, False, False),
            (0x3F0, False, False),
        ]:
            tx.send(
                can.Message(
                    arbitration_id=arb,
                    is_extended_id=ext,
                    is_remote_frame=rtr,
                    data=b"" if rtr else b"\xaa",
                    dlc=1,
                )
            )
        got = recv_all(rx)
    assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame) for m in got] == [(0x3F0, False, False)]


def test_cansend_candump_log_format(vcan0: str, can_utils: None) -> None:
    dump = subprocess.Popen(
        ["candump", "-L", "-n", "1", f"{vcan0},123:7FF"], stdout=subprocess.PIPE, text=True
    )
    try:
        time.sleep(0.3)
        subprocess.run(["cansend", vcan0, "321#00"], check=True)  # filtered out by candump
        subprocess.run(["cansend", vcan0, "123#DEADBEEF"], check=True)
        out, _ = dump.communicate(timeout=5)
    finally:
        dump.kill()
    ts, iface, frame = out.split()
    assert float(ts.strip("()")) == pytest.approx(time.time(), abs=5)
    assert (iface, frame) == (vcan0, "123#DEADBEEF")


def test_canplayer_replays_a_log_in_real_time(
    vcan0: str, bus0: can.BusABC, can_utils: None, tmp_path: Path
) -> None:
    log = tmp_path / "drive.log"
    log.write_text("".join(f"({100.0 + 0.1 * i:.6f}) can0 1A4#{i:02X}00\n" for i in range(4)))
    t0 = time.monotonic()
    subprocess.run(["canplayer", "-I", str(log), f"{vcan0}=can0"], check=True, timeout=10)
    took = time.monotonic() - t0
    got = recv_all(bus0)
    assert [(m.arbitration_id, m.data[0]) for m in got] == [(0x1A4, i) for i in range(4)]
    gaps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(got)]
    assert all(0.08 < g < 0.2 for g in gaps), gaps
    assert took >= 0.28


def test_vcan1_is_isolated_from_vcan0(vcan0: str, vcan1: str) -> None:
    with (
        can.Bus(interface="socketcan", channel=vcan0) as b0,
        can.Bus(interface="socketcan", channel=vcan1) as b1,
        can.Bus(interface="socketcan", channel=vcan1) as tx1,
        can.Bus(interface="socketcan", channel=vcan0) as tx0,
    ):
        tx1.send(can.Message(arbitration_id=0x130, data=b"\xff" * 8, is_extended_id=False))
        tx0.send(can.Message(arbitration_id=0x131, data=b"\x00", is_extended_id=False))
        got0, got1 = recv_all(b0), recv_all(b1)
    assert [m.arbitration_id for m in got0] == [0x131]
    assert [m.arbitration_id for m in got1] == [0x130]
