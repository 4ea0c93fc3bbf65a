"""The output failing for good on real SocketCAN: the real daemon on vcan0, its every ROAD_SLOPE frame refused
by the kernel for seconds, then accepted again.

The refusal is the kernel's own: a ``prio`` qdisc on vcan0 whose band for ID 0x3F0 (``basic`` filter,
``canid`` ematch) is a ``pfifo`` of limit 0, so every send of ours fails with ENOBUFS (a transmit queue that
stays full, as on a controller whose frames nobody acknowledges), while the inputs still pass. Where the
classifier modules cannot be loaded, the fallback is a ``pfifo limit 0`` on the whole interface (then the
inputs stop too; said in the run's measurements). A link that stays down for 3 s is the other case.
The daemon's ``STATUS=`` and watchdog pings come to a notify socket of the test's own, its log from stderr.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import pytest
from livedrive import (
    ACCEL_ID,
    CAN_UTILS,
    IN_GUEST,
    OUT_ID,
    SPEED_ID,
    Frame,
    Player,
    capture,
    crc8_j1850,
    ip,
    need_iface,
    need_tools,
    read_candump,
    report,
    simulate,
)

pytestmark = pytest.mark.vcan
SCHED = ("sch_prio", "cls_basic", "em_canid")  # the classifier for "only our ID": modules on Debian kernels
BLOCK_S = 4.0  # how long the output is refused
# the daemon sees it within tx_fail_s (1 s) of its last frame; the guest's pauses add up to ~0.3 s (livedrive)
NOTICE_S = 1.0 + (1.0 if IN_GUEST else 0.2)
SETTLE_S = 0.3
SLACK_S = 3.0 if IN_GUEST else 0.5  # a notification's or frame's delay on its way to this test, s


@pytest.fixture(scope="module")
def drive_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    need_tools(*CAN_UTILS, "tc")
    need_iface("vcan0")
    log, _ = simulate(tmp_path_factory.mktemp("txfail"), "grade-step", 12, first_s=14.0)
    return log


def tc(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["tc", *args], check=check, timeout=10, capture_output=True, text=True)


def _load_module(name: str) -> bool:
    if Path("/sys/module", name).exists():
        return True
    if subprocess.run(["modprobe", name], capture_output=True, timeout=30).returncode == 0:
        return True
    ko = list(Path(f"/usr/lib/uml/modules/{os.uname().release}/kernel/net/sched").glob(f"{name}.ko"))
    return bool(ko) and subprocess.run(["insmod", str(ko[0])], capture_output=True,
                                       timeout=30).returncode == 0


@contextlib.contextmanager
def refused_output(iface: str = "vcan0") -> Iterator[str]:
    """While inside, every frame with ID 0x3F0 sent on ``iface`` fails with ENOBUFS; yields how."""
    tc("qdisc", "del", "dev", iface, "root", check=False)
    if all(_load_module(m) for m in SCHED):
        cmds = [["qdisc", "add", "dev", iface, "root", "handle", "1:", "prio"],
                ["qdisc", "add", "dev", iface, "parent", "1:1", "handle", "10:", "pfifo", "limit", "0"],
                ["qdisc", "add", "dev", iface, "parent", "1:2", "handle", "20:", "pfifo", "limit", "1000"],
                ["qdisc", "add", "dev", iface, "parent", "1:3", "handle", "30:", "pfifo", "limit", "1000"],
                ["filter", "add", "dev", iface, "parent", "1:", "prio", "1", "basic", "match",
                 f"canid(sff 0x{OUT_ID:X})", "flowid", "1:1"]]
        how = f"prio qdisc, ID 0x{OUT_ID:X} to a pfifo of limit 0 (inputs pass)"
    else:
        cmds = [["qdisc", "add", "dev", iface, "root", "pfifo", "limit", "0"]]
        how = "pfifo limit 0 on the whole interface (no classifier modules: inputs refused too)"
    try:
        for cmd in cmds:
            tc(*cmd)
        # frames of ours queued in a passing band before the filter came may leave a little later (the
        # qdisc is dequeued late when the guest starves): the refusal counts from here
        time.sleep(SETTLE_S)
        yield how
    finally:
        stats = tc("-s", "qdisc", "show", "dev", iface, check=False).stdout
        tc("qdisc", "del", "dev", iface, "root", check=False)
        dropped = [line.strip() for line in stats.splitlines() if "dropped" in line]
        report("txfail qdisc: " + " | ".join(dropped))


@dataclass
class Notes:
    """What the daemon sends to its NOTIFY_SOCKET: (wall clock, datagram)."""

    got: list[tuple[float, str]] = field(default_factory=list)

    def status(self) -> list[tuple[float, str]]:
        return [(t, n.split("STATUS=", 1)[1]) for t, n in self.got if "STATUS=" in n]

    def pings(self) -> list[float]:
        return [t for t, n in self.got if n == "WATCHDOG=1"]


@contextlib.contextmanager
def notify_socket(path: Path) -> Iterator[Notes]:
    notes = Notes()
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(0.2)
    quit_ = threading.Event()

    def read() -> None:
        while not quit_.is_set():
            with contextlib.suppress(TimeoutError):
                notes.got.append((time.time(), sock.recv(65536).decode()))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        yield notes
    finally:
        quit_.set()
        reader.join(2.0)
        sock.close()


@contextlib.contextmanager
def notified_daemon(workdir: Path, notify: Path) -> Iterator[tuple[subprocess.Popen[bytes], Path]]:
    """``slope-daemon --iface vcan0`` with our notify socket and a 1 s watchdog; up once it publishes."""
    err = workdir / "daemon.stderr"
    env = {**os.environ, "NOTIFY_SOCKET": str(notify), "WATCHDOG_USEC": "1000000"}
    with can.Bus(interface="socketcan", channel="vcan0",
                 can_filters=[{"can_id": OUT_ID, "can_mask": 0x7FF, "extended": False}]) as probe:
        with err.open("wb") as ef:
            proc = subprocess.Popen(["slope-daemon", "--iface", "vcan0"], stdout=subprocess.DEVNULL,
                                    stderr=ef, env=env)
        try:
            deadline = time.monotonic() + 30.0
            while probe.recv(timeout=0.2) is None:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"daemon did not start publishing:\n{err.read_text(errors='replace')}")
            yield proc, err
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def lines(err: Path, text: str) -> list[str]:
    return [ln for ln in err.read_text(errors="replace").splitlines() if text in ln]


def run_fault(drive_log: Path, tmp_path: Path, fault: contextlib.AbstractContextManager[str]
              ) -> tuple[str, float, float, float, Notes, Path, Path, Player, int | None]:
    """Play the drive; 3 s in, ``fault`` for BLOCK_S; then 3 s more. Returns how, the fault's start, the
    start and the end of its repair (wall clock = the kernel's frame stamps), the notifications, the
    daemon's stderr, the capture, the player and the daemon's exit code after SIGTERM."""
    with notify_socket(tmp_path / "notify") as notes, capture(tmp_path) as cap, \
            notified_daemon(tmp_path, tmp_path / "notify") as (proc, err):
        player = Player(drive_log)
        player.start()
        time.sleep(3.0)
        with fault as how:
            t_on = time.time()
            time.sleep(BLOCK_S)
            t_end = time.time()  # the repair starts
        t_off = time.time()  # repaired
        time.sleep(3.0)
        assert proc.poll() is None, err.read_text(errors="replace")
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10)
        player.join(timeout=30)
    return how, t_on, t_end, t_off, notes, err, cap, player, rc


def test_output_refused_by_the_kernel_is_logged_shown_counted_and_recovers(
        drive_log: Path, tmp_path: Path, root: None) -> None:
    how, t_on, t_end, t_off, notes, err, cap, _player, rc = run_fault(drive_log, tmp_path, refused_output())
    log = err.read_text(errors="replace")
    assert rc == 0, log[-3000:]
    failing = lines(err, "output failing: no frame sent for")
    assert len(failing) == 1, log[-3000:]
    assert "ERROR" in failing[0] and "No buffer space available" in failing[0], failing
    back = lines(err, "output back")
    assert len(back) == 1 and "WARNING" in back[0], log[-3000:]
    status = notes.status()
    shown = [t for t, s in status if "vcan0: OUTPUT FAILING: no frame sent for" in s]
    assert shown, "\n".join(s for _t, s in status)
    # stamped when the test's reader got them: late when the guest starves (the host's load)
    assert t_on < shown[0] <= t_on + NOTICE_S + SLACK_S and shown[-1] <= t_off + NOTICE_S + SLACK_S
    assert any(t > t_off and "OUTPUT FAILING" not in s and "tx-fail 1 " in s for t, s in status[-3:])
    pings = notes.pings()
    assert sum(t_on <= t < t_end for t in pings) >= BLOCK_S / 0.5 * 0.5  # every 0.5 s, half of them at least
    frames = read_candump(cap, "vcan0")
    outs = ours(frames)
    during = [o for o in outs if t_on < o.t < t_end]
    assert not during, f"{len(during)} ROAD_SLOPE frames on the bus while refused"
    after = [o for o in outs if o.t >= t_end]
    assert len(after) > 20 and after[0].t < t_off + NOTICE_S + SLACK_S  # back at the next send
    assert all(crc8_j1850(o.data[:7]) == o.data[7] for o in outs)
    inputs = sum(f.can_id in (ACCEL_ID, SPEED_ID) and t_on < f.t < t_end for f in frames)
    first = [t for t in shown if t > t_on][:1]
    report(f"txfail ({how}): ERROR {_at(failing[0], t_on)}, first STATUS with it {first[0] - t_on:.2f} s "
           f"after the qdisc; output back {after[0].t - t_end:.2f} s after its removal began; {inputs} input "
           f"frames meanwhile; {sum(t_on <= t < t_end for t in pings)} watchdog pings meanwhile")
    # that the inputs pass is the qdisc's own count (reported: band 20: sent N pkt); the player in this
    # process plays late when the guest starves: the input frames in the window are a measurement, not a bound


def ours(frames: list[Frame]) -> list[Frame]:
    """Our ROAD_SLOPE frames (checked by their CRC here: the DBC is not needed)."""
    return [f for f in frames if f.can_id == OUT_ID and len(f.data) == 8]


def _at(line: str, t_on: float) -> str:
    m = re.search(r"no frame sent for ([0-9.]+) s", line)
    return f"after {m[1]} s without a frame" if m else "(no duration)"


@contextlib.contextmanager
def link_down(iface: str = "vcan0") -> Iterator[str]:
    ip("link", "set", "down", iface)
    try:
        yield "ip link set down"
    finally:
        ip("link", "set", "up", iface)


def test_a_link_down_for_seconds_is_an_outage_and_a_failing_output(
        drive_log: Path, tmp_path: Path, root: None) -> None:
    _how, t_on, _t_end, t_off, notes, err, cap, _player, rc = run_fault(drive_log, tmp_path, link_down())
    log = err.read_text(errors="replace")
    assert rc == 0, log[-3000:]
    assert len(lines(err, "output failing: no frame sent for")) == 1, log[-3000:]
    assert len(lines(err, "output back")) == 1, log[-3000:]
    assert len(lines(err, "WARNING slope_daemon.service.link: vcan0 lost")) == 1, log[-3000:]
    status = notes.status()
    assert any(t_on < t < t_off + 1.0 and "OUTPUT FAILING" in s and "lost" in s for t, s in status)
    assert sum(o.t > t_off for o in ours(read_candump(cap, "vcan0"))) > 20
