"""A short soak of the real ``slope-daemon --iface vcan0`` process at 10x the input rate on real SocketCAN
(:mod:`slope_daemon.tools.soak` with ``iface``): its descriptors and threads do not change after the
warm-up, its memory stays within a generous bound, every frame's CRC and counter are right. The guest's
real-time pauses (see livedrive) make its output gaps a measurement here, not a bound; the long run is a
command in README "Tests"."""

from __future__ import annotations

import pytest
from livedrive import IN_GUEST, MAX_GAP_S, need_iface, report

from slope_daemon.tools.soak import run_soak

pytestmark = pytest.mark.vcan
RUN_S = 40.0
WARMUP_S = 15.0  # the daemon's start (imports, DBC) is slow in the guest


def test_the_daemon_process_soaked_at_ten_times_the_input_rate() -> None:
    need_iface("vcan0")
    res = run_soak(RUN_S, rate_x=10, sample_s=2.0, warmup_s=WARMUP_S, iface="vcan0")
    text = res.report()
    for line in text.splitlines():
        report(f"soak vcan0{' (guest)' if IN_GUEST else ''}: {line}")
    late = res.after_warmup()
    assert len(late) >= 8, text
    assert len({s.fds for s in late}) == 1 and len({s.threads for s in late}) == 1, text
    assert late[-1].rss_kib - min(s.rss_kib for s in late) < 8192, text
    assert (res.crc_errors, res.lost, res.repeated) == (0, 0, 0), text
    assert res.frames_in > 3 * 150 * (RUN_S - WARMUP_S), text
    assert res.frames_out > 10 * (RUN_S - WARMUP_S), text  # 100/s; the guest on a loaded host is slow
    # a gap while the car (this process, on the guest's one CPU with the daemon) was late too is the CPU's
    judged = [g for t, g in res.gaps if t >= WARMUP_S and (t, g) not in res.starved]
    assert max(judged, default=0.0) <= MAX_GAP_S, text
