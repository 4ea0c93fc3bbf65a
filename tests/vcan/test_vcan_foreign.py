"""Another node on our output ID, on real SocketCAN: the daemon on vcan0 publishes alone (its own frames do
not come back to it: nothing reported), then `cansend` sends on 0x3F0; the daemon reports exactly those frames
(not an extended 0x3F0, not a remote frame) in its log and keeps publishing its own."""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

import can
import pytest
from livedrive import IN_GUEST, OUT_ID, crc8_j1850, daemon

pytestmark = pytest.mark.vcan
N_FOREIGN = 5
SETTLE_S = 1.0 if IN_GUEST else 0.3  # for the daemon to publish alone, and to read what was sent


def foreign_payload(i: int) -> bytes:
    data = bytes([0xA5, i, 0, 0, 0, 0, 0, 0])
    assert crc8_j1850(data[:7]) != data[7]  # never mistaken for one of ours
    return data


def reported(line: str) -> int:
    """Frames a foreign-sender warning reports: 1 for the first, N for "N more frames"."""
    more = re.search(r"(\d+) more frames?", line)
    return int(more.group(1)) if more else 1


def test_another_node_on_our_output_id_is_reported(vcan0: str, can_utils: None, tmp_path: Path) -> None:
    flt = [{"can_id": OUT_ID, "can_mask": 0x7FF | 0x80000000 | 0x40000000, "extended": False}]
    with (
        daemon(tmp_path, vcan0) as d,
        can.Bus(interface="socketcan", channel=vcan0, can_filters=flt) as probe,
    ):
        time.sleep(SETTLE_S)
        assert "our output ID" not in d.log_text()  # publishing alone: our own frames are not seen as foreign
        sends = [f"{OUT_ID:03X}#{foreign_payload(i).hex()}" for i in range(N_FOREIGN)]
        sends += [f"{OUT_ID:08X}#{foreign_payload(0).hex()}", f"{OUT_ID:03X}#R"]  # look-alikes: not counted
        for frame in sends:
            subprocess.run(["cansend", vcan0, frame], check=True, timeout=10)
        deadline = time.monotonic() + SETTLE_S
        ours = 0
        while time.monotonic() < deadline:
            m = probe.recv(timeout=0.1)
            if m is not None and not m.is_remote_frame and crc8_j1850(bytes(m.data[:7])) == m.data[7]:
                ours += 1
        assert d.alive(), d.log_text()
        rc, _ = d.stop()
    log = d.log_text()
    lines = [line for line in log.splitlines() if f"our output ID 0x{OUT_ID:X}" in line]
    assert rc == 0, log
    assert lines and f"first frame {OUT_ID:03X}#A500000000000000" in lines[0], log
    assert sum(reported(line) for line in lines) == N_FOREIGN, log  # the last one, at the stop at the latest
    assert ours > 10, f"only {ours} of our frames in {SETTLE_S} s after the foreign ones"
