"""The output failing for good (:mod:`slope_daemon.service.txhealth`): the tracker on its own, then the live
loop on the fake clock with bus doubles whose sends fail (no test sleeps). The same on real SocketCAN is
``tests/vcan/test_vcan_txfail.py``."""

from __future__ import annotations

import errno
import io
import itertools
import logging
import re
import uuid
from collections.abc import Callable

import can
import pytest

from slope_daemon.canio.bus import BusOptions, Filters
from slope_daemon.config import load_config
from slope_daemon.errors import ConfigError
from slope_daemon.service.daemon import build_runtime
from slope_daemon.service.loop import Service
from slope_daemon.service.txhealth import TX_FAIL_REPORT_S, TxHealth

from .test_service import (
    T0,
    FakeBus,
    FakeClock,
    Traffic,
    _RecordingNotifier,
    make_service,
    traffic,
    virtual_cfg,
)

ENOBUFS = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
UNWRITABLE = can.CanOperationError("Transmit buffer full")  # python-can: the socket stayed unwritable
EIO = can.CanOperationError("Failed to transmit: Input/output error", errno.EIO)
ENETDOWN = can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)


@pytest.fixture
def channel() -> str:
    return f"test-{uuid.uuid4().hex[:8]}"


def messages(caplog: pytest.LogCaptureFixture, level: str, text: str) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelname == level and text in r.getMessage()]


# -- the tracker ----------------------------------------------------------------------------------------


def failing(tx: TxHealth) -> bool:
    """``tx.failing``, read by a call: mypy would keep an earlier ``assert tx.failing``'s narrowing (to
    True) across ``tx.sent()``, and take what follows ``not tx.failing`` for unreachable."""
    return tx.failing


def test_declared_once_after_the_limit_reopens_on_the_retry_interval_and_ends_at_a_send(
        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    tx = TxHealth("can0: ")
    tx.sent(10.0)
    reopens = []
    t = 10.0
    n = 0
    while t < 10.0 + 2 * TX_FAIL_REPORT_S + 5.0:  # a frame due every 10 ms, none goes out
        t = round(t + 0.01, 6)
        tx.failed(t, "CanOperationError: No buffer space available")
        n += 1
        if tx.check(t, 1.0, 1.0):
            reopens.append(t)
        if t < 11.0:
            assert not tx.failing and tx.state(t) is None
    assert tx.failing and tx.episodes == 1
    assert reopens[0] == pytest.approx(11.0)  # 1 s after the last frame that went out
    assert len(reopens) == 125
    assert [b - a for a, b in itertools.pairwise(reopens)] == pytest.approx([1.0] * 124)
    errors = messages(caplog, "ERROR", "output")
    assert len(errors) == 3  # declared, then at most every TX_FAIL_REPORT_S
    assert errors[0].startswith("can0: output failing: no frame sent for 1.0 s (CanOperationError: No buffer")
    assert "still failing after 61 s: 6100 frames not sent" in errors[1]  # declared at 11 s, +60 s
    assert "still failing after 121 s: 12100 frames not sent" in errors[2]
    state = tx.state(t)
    assert state is not None
    assert state.startswith("OUTPUT FAILING: no frame sent for 125 s (CanOperationError")
    assert tx.sent(t + 0.01) and not failing(tx) and tx.state(t) is None
    back = messages(caplog, "WARNING", "output back")
    assert len(back) == 1 and f"after 125.0 s without one ({n} not sent)" in back[0], back
    assert not tx.sent(t + 0.02) and len(messages(caplog, "WARNING", "output back")) == 1
    assert not tx.check(t + 5.0, 1.0, 1.0) and tx.episodes == 1  # over: nothing due


def test_one_send_within_the_limit_keeps_it_healthy() -> None:
    tx = TxHealth()
    t = 0.0
    for i in range(1000):  # 10 s: nine of ten frames fail, one goes out every 0.1 s
        t = i * 0.01
        if i % 10 == 0:
            tx.sent(t)
        else:
            tx.failed(t, "ENOBUFS")
        assert not tx.check(t, 0.2, 1.0)
    assert tx.episodes == 0 and not tx.failing


def test_a_lost_bus_counts_from_the_last_frame_that_went_out() -> None:
    tx = TxHealth()
    tx.sent(5.0)
    tx.failed(5.5, "can0 lost (receive failed)", frame=False)
    assert tx.lost == 0 and tx.failing_for(5.9) == pytest.approx(0.9)
    assert not tx.check(5.9, 1.0, 1.0) and tx.check(6.0, 1.0, 1.0)
    fresh = TxHealth()  # never sent: from the first failure
    fresh.failed(7.0, "can0 not available", frame=False)
    assert not fresh.check(7.9, 1.0, 1.0) and fresh.check(8.0, 1.0, 1.0)


def test_the_limit_is_a_validated_config_key() -> None:
    assert load_config().output.tx_fail_s == 1.0
    assert load_config(overrides={"output": {"tx_fail_s": 0.3}}).output.tx_fail_s == 0.3
    for bad in (0.0, -1.0, 1e9, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match=r"\[output\] tx_fail_s"):
            load_config(overrides={"output": {"tx_fail_s": bad}})


# -- the live loop --------------------------------------------------------------------------------------


def failing_between(clock: FakeClock, start: float, end: float,
                    exc: BaseException) -> Callable[[int], BaseException | None]:
    """``send_errors`` for a :class:`FakeBus`: every send from T0 + ``start`` to T0 + ``end`` fails."""
    return lambda n: exc if T0 + start <= clock.t < T0 + end else None


def run_failing(channel: str, exc: BaseException, start: float, end: float, run_s: float, *,
                retry_s: float = 1.0, **output: float) -> tuple[Service, list[FakeBus], list[str], FakeClock]:
    cfg = virtual_cfg(channel, **output)
    clock = FakeClock()
    buses: list[FakeBus] = []
    feed: Traffic = []

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        bus = FakeBus(clock, feed, send_errors=failing_between(clock, start, end, exc), channel=opts.channel)
        buses.append(bus)
        return bus

    notes: list[str] = []
    notifier = _RecordingNotifier(notes)
    notifier.watchdog_interval_s = 0.5
    svc = make_service(clock, lambda: build_runtime(cfg), bus_factory=factory, retry_s=retry_s,
                       notifier=notifier)
    feed[:] = traffic(svc.clock.offset_s, run_s)
    clock.at(T0 + run_s, svc.stop)
    clock.limit = T0 + run_s + 5.0
    notes_at: list[tuple[float, str]] = []
    record = notifier.notify

    def timed(*assignments: str) -> bool:
        notes_at.extend((clock.t, a) for a in assignments)
        return record(*assignments)

    notifier.notify = timed  # type: ignore[method-assign]
    svc.run()
    svc.notes_at = notes_at  # type: ignore[attr-defined]
    return svc, buses, notes, clock


@pytest.mark.parametrize("exc", [ENOBUFS, UNWRITABLE, EIO], ids=["enobufs", "unwritable", "eio"])
def test_a_send_path_that_fails_for_good_is_logged_shown_counted_reopened_and_recovers(
        channel: str, exc: BaseException, caplog: pytest.LogCaptureFixture) -> None:
    """Every send fails from 2 s to 5.5 s: declared 1 s after the last frame out (1.99 s), the bus reopened
    then and every second, frames again from 5.5 s; the watchdog pinged all along."""
    caplog.set_level(logging.INFO)
    svc, buses, notes, _clock = run_failing(channel, exc, 2.0, 5.5, 7.0)
    notes_at: list[tuple[float, str]] = svc.notes_at  # type: ignore[attr-defined]
    errors = messages(caplog, "ERROR", "output failing")
    assert len(errors) == 1, errors
    assert re.match(rf"{channel}: output failing: no frame sent for 1\.0 s \(CanOperationError: ", errors[0])
    assert len(messages(caplog, "WARNING", "output back")) == 1
    assert svc.stats.tx_fail == 1
    opened = [b.sent[0][0] - T0 if b.sent else None for b in buses]
    assert len(buses) == 4, opened  # the first, then reopened at 2.99, 3.99 and 4.99 s
    assert [bool(b.sent) for b in buses] == [True, False, False, True]
    assert all(b.closed for b in buses[:3])
    assert buses[0].sent[-1][0] < T0 + 2.0 and T0 + 5.5 <= buses[-1].sent[0][0] < T0 + 5.52
    status = [(t - T0, n) for t, n in notes_at if n.startswith("STATUS=")]
    failing = [t for t, n in status if "OUTPUT FAILING: no frame sent for" in n]
    last_out = buses[0].sent[-1][0] - T0
    assert failing and failing[0] == pytest.approx(last_out + 1.0, abs=0.002)  # at once when declared
    assert all(last_out + 1.0 <= t < 5.5 for t in failing)  # and only while it lasts
    back = [t for t, n in status if t >= 5.5 and "OUTPUT FAILING" not in n and "tx-fail 1" in n]
    assert back and back[0] < 5.52  # the end at once too
    assert all(f"{channel}: OUTPUT FAILING" in n for t, n in status if t in failing)
    pings = [t - T0 for t, n in notes_at if n == "WATCHDOG=1"]
    assert sum(3.0 <= t < 5.5 for t in pings) >= 4  # a restart does not repair a bus: the loop goes on
    dropped = svc.stats.tx_dropped + svc.stats.tx_errors
    assert 340 <= dropped <= 360  # 3.5 s of frames at 100/s, each counted as before
    assert any(n.startswith("STOPPING=1") for n in notes)


def test_a_link_that_stays_down_is_an_outage_and_a_failing_output(
        channel: str, caplog: pytest.LogCaptureFixture) -> None:
    """ENETDOWN from 1 s to 3.5 s: the outage (WARNING once, retried every 0.2 s) and, after 1 s without a
    frame, the output failure (ERROR once); both end with the first frame sent."""
    caplog.set_level(logging.INFO)
    svc, buses, _notes, _clock = run_failing(channel, ENETDOWN, 1.0, 3.5, 5.0, retry_s=0.2)
    assert len(messages(caplog, "WARNING", "lost")) == 1
    assert len(messages(caplog, "ERROR", "output failing")) == 1
    assert len(messages(caplog, "WARNING", "output back")) == 1
    assert svc.stats.tx_fail == 1 and svc.stats.bus_losses >= 10 and svc.bus_problem is None
    assert buses[-1].sent and buses[-1].sent[0][0] >= T0 + 3.5


def test_the_configured_limit_applies_and_short_failures_stay_quiet(
        channel: str, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    svc, buses, _n, _c = run_failing(channel, ENOBUFS, 1.0, 1.25, 2.0, tx_fail_s=0.3)  # 0.25 s: below
    assert svc.stats.tx_fail == 0 and len(buses) == 1 and not messages(caplog, "ERROR", "output")
    assert svc.stats.tx_dropped >= 24
    svc, buses, _n, _c = run_failing(channel, ENOBUFS, 1.0, 1.5, 2.0, tx_fail_s=0.3)  # 0.5 s: above
    assert svc.stats.tx_fail == 1 and len(buses) == 2
    assert len(messages(caplog, "ERROR", "no frame sent for 0.3 s")) == 1


def test_a_slow_output_is_not_failing_for_one_routine_drop(
        channel: str, caplog: pytest.LogCaptureFixture) -> None:
    """With a 0.5 s output period the limit is at least 3 periods (1.5 s), not tx_fail_s = 0.3 s: one
    dropped frame is routine, not an output that fails for good (0.3 s after the last frame out it was)."""
    caplog.set_level(logging.INFO)
    svc, buses, _n, _c = run_failing(channel, ENOBUFS, 0.9, 1.4, 4.0, tx_fail_s=0.3, period_ms=500.0)
    assert svc.stats.tx_fail == 0 and len(buses) == 1 and not messages(caplog, "ERROR", "output")
    assert svc.stats.tx_dropped >= 1
    svc, buses, _n, _c = run_failing(channel, ENOBUFS, 1.0, 3.5, 4.5, tx_fail_s=0.3, period_ms=500.0)
    assert svc.stats.tx_fail == 1


@pytest.mark.parametrize("listen_only", [False, True])
def test_an_absent_interface_is_a_failing_output_but_not_in_listen_only(
        channel: str, listen_only: bool, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    clock = FakeClock()
    attempts: list[float] = []

    def factory(opts: BusOptions, filters: Filters) -> can.BusABC:
        attempts.append(clock.t)
        if clock.t < T0 + 2.5:
            raise OSError(errno.ENODEV, "No such device")
        return FakeBus(clock, channel=opts.channel)

    rt = build_runtime(virtual_cfg(channel), listen_only=listen_only)
    svc = make_service(clock, lambda: rt, bus_factory=factory, retry_s=0.5, out=io.StringIO())
    clock.at(T0 + 4.0, svc.stop)
    clock.limit = T0 + 9.0
    svc.run()
    assert attempts == pytest.approx([T0 + 0.5 * i for i in range(6)])  # retried as before
    failing = messages(caplog, "ERROR", "output failing")
    if listen_only:
        assert not failing and svc.stats.tx_fail == 0  # nothing is sent there
    else:
        assert len(failing) == 1 and "not available" in failing[0] and svc.stats.tx_fail == 1
        assert len(messages(caplog, "WARNING", "output back")) == 1
