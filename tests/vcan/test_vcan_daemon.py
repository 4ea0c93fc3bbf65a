"""The real daemon on vcan0: a simulated drive replayed with canplayer, our output captured with candump.

One drive (module fixture) feeds all the checks: cadence, counter/CRC, status init -> valid, tracking against
the truth compared with `slope-daemon replay` of the same log, input timeout after the replay stops, SIGTERM.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from livedrive import (
    ACCEL_ID,
    CAN_UTILS,
    DEGRADED,
    IN_GUEST,
    INIT,
    INPUT_TIMEOUT,
    MAX_GAP_S,
    MIN_VALID_SHARE,
    PERIOD_S,
    SETTLE_IN_S,
    TIMEOUT_BY_S,
    VALID,
    Output,
    canplayer,
    capture,
    daemon,
    decode_outputs,
    keep,
    log_start,
    need_iface,
    need_tools,
    periods,
    read_candump,
    replay,
    report,
    rmse_vs_truth,
    simulate,
)

pytestmark = pytest.mark.vcan
SCENARIO, SEED, DRIVE_S = "grade-step", 7, 22.0  # the 5 deg step up comes at 15 s


@dataclass(frozen=True)
class Drive:
    log: Path
    truth: Path
    outs: list[Output]
    first_in_t: float  # kernel time of the first replayed input frame
    last_in_t: float
    offline: np.ndarray  # replay CSV of the same log
    stop_rc: int | None
    stop_s: float


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Drive:
    need_tools(*CAN_UTILS)
    need_iface("vcan0")
    wd = tmp_path_factory.mktemp("drive")
    log, truth = simulate(wd, SCENARIO, SEED, first_s=DRIVE_S)
    with capture(wd) as cap, daemon(wd) as d:
        time.sleep(0.5)
        canplayer(log)
        time.sleep(0.6)  # input timeout must show within 0.1 s of the replay's end
        assert d.alive(), d.log_text()
        rc, took = d.stop()
    keep(cap, log, d.stderr, tag="drive")
    frames = read_candump(cap, "vcan0")
    inputs = [f for f in frames if f.can_id != 0x3F0]
    assert inputs, "canplayer's frames were not captured"
    return Drive(
        log,
        truth,
        decode_outputs(frames),
        inputs[0].t,
        inputs[-1].t,
        replay(log, wd / "offline.csv"),
        rc,
        took,
    )


def healthy(d: Drive) -> list[Output]:
    first_valid = next(o.t for o in d.outs if o.status == VALID)
    return [o for o in d.outs if first_valid <= o.t <= d.last_in_t]


def test_output_cadence_while_healthy(drive: Drive) -> None:
    p = periods(healthy(drive))
    assert len(p) > 1000
    assert abs(float(np.median(p)) - PERIOD_S) <= 0.1 * PERIOD_S, f"median period {np.median(p) * 1e3:.2f} ms"
    report(
        f"cadence: median {np.median(p) * 1e3:.2f} ms, p99 {np.percentile(p, 99) * 1e3:.1f} ms, "
        f"max {p.max() * 1e3:.1f} ms over {len(p)} periods"
    )
    assert float(p.max()) <= MAX_GAP_S, f"gap {p.max() * 1e3:.1f} ms"


def test_every_frame_has_valid_crc_and_counter(drive: Drive) -> None:
    assert all(o.crc_ok for o in drive.outs)
    counters = [o.counter for o in drive.outs]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))


def test_status_goes_init_then_valid(drive: Drive) -> None:
    before = {o.status for o in drive.outs if o.t < drive.first_in_t}
    assert before <= {INIT, INPUT_TIMEOUT}  # no input yet: init, then input timeout
    during = [o.status for o in drive.outs if drive.first_in_t + SETTLE_IN_S < o.t <= drive.last_in_t]
    first_valid = during.index(VALID)
    assert set(during[:first_valid]) <= {INIT}  # inputs flowing: init until the filter has settled
    t_valid = next(o.t for o in drive.outs if o.t > drive.first_in_t and o.status == VALID)
    assert t_valid - drive.first_in_t < 3.0
    healthy_st = during[first_valid:]
    assert set(healthy_st) <= {VALID, DEGRADED}  # no fault, no timeout while the drive plays
    share = healthy_st.count(VALID) / len(healthy_st)
    report(f"status: valid {t_valid - drive.first_in_t:.2f} s after the first input; {share:.1%} valid")
    assert share >= MIN_VALID_SHARE


def test_live_tracking_matches_offline_replay(drive: Drive) -> None:
    offset = drive.first_in_t - log_start(drive.log)  # kernel time - log time
    live = healthy(drive)
    t_live = np.array([o.t for o in live]) - offset
    s_live = np.array([o.slope_deg for o in live])
    off = drive.offline
    # like with like: every offline row from its first VALID on, as healthy() takes the live ones (since
    # issue 15 an uncertain slope is DEGRADED in between; VALID rows alone left holes to interpolate over)
    first = off["t"][off["status"] == "valid"][0]
    ok = (off["t"] >= first) & np.isin(off["status"], ["valid", "degraded"])
    t_from = log_start(drive.log) + 5.0
    live_rmse = rmse_vs_truth(t_live, s_live, drive.truth, t_from)
    off_rmse = rmse_vs_truth(off["t"][ok], off["slope_deg"][ok], drive.truth, t_from)
    diff = np.abs(s_live - np.interp(t_live, off["t"][ok], off["slope_deg"][ok]))
    report(
        f"tracking: RMSE live {live_rmse:.3f} deg, offline replay {off_rmse:.3f} deg; |live - offline| "
        f"median {np.median(diff):.3f}, p99 {np.percentile(diff, 99):.3f} deg"
    )
    assert live_rmse <= 1.2 * off_rmse + 0.05, f"live {live_rmse:.3f} deg vs offline {off_rmse:.3f} deg"
    # the same path live and offline: point by point the estimates agree
    assert float(np.median(diff)) < 0.05, f"median |live - offline| {np.median(diff):.3f} deg"
    assert float(np.percentile(diff, 99)) < 0.5, f"p99 |live - offline| {np.percentile(diff, 99):.3f} deg"


def test_input_timeout_within_100_ms_of_replay_end(drive: Drive) -> None:
    timeout = next(o for o in drive.outs if o.t > drive.last_in_t and o.status == INPUT_TIMEOUT)
    report(f"input timeout {(timeout.t - drive.last_in_t) * 1e3:.0f} ms after the last input frame")
    assert timeout.t - drive.last_in_t <= TIMEOUT_BY_S, f"{(timeout.t - drive.last_in_t) * 1e3:.0f} ms"


def test_sigterm_exits_0_within_1_s(drive: Drive) -> None:
    assert drive.stop_rc == 0
    assert drive.stop_s < 1.0, f"{drive.stop_s:.2f} s"


def test_update_driven_output_follows_accel_frames(drive: Drive) -> None:
    # the accel message (100 Hz) drives the publish: about one output per accel frame while healthy
    frames = read_candump(drive.log)
    n_accel = sum(f.can_id == ACCEL_ID for f in frames)
    n_out = len([o for o in drive.outs if drive.first_in_t <= o.t <= drive.last_in_t])
    report(f"{n_out} outputs for {n_accel} accel frames")
    assert (0.75 if IN_GUEST else 0.9) * n_accel <= n_out <= 1.1 * n_accel
