"""sim.player: Messages from frames, paced by an injected clock."""

from __future__ import annotations

import itertools

import can
import pytest

from slope_daemon.sim import simulate
from slope_daemon.sim.player import messages, play

FRAMES = [(100.0, 0x130, b"\x01" * 8), (100.01, 0x1A4, b"\x02" * 8), (100.5, 0x130, b"\x03" * 8)]


def test_messages_keep_the_simulated_timestamps() -> None:
    out = list(messages(FRAMES, "vcan0"))
    assert [m.timestamp for m in out] == [100.0, 100.01, 100.5]
    assert out[1].arbitration_id == 0x1A4 and out[1].data == bytearray(b"\x02" * 8)
    assert out[1].channel == "vcan0"
    assert not out[0].is_extended_id


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += s


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_play_paces_frames_and_moves_them_to_the_wall_clock(rate: float) -> None:
    clock = FakeClock()
    out = list(play(FRAMES, rate=rate, clock=clock, sleep=clock.sleep, wall=lambda: 5000.0))
    assert [m.timestamp for m in out] == pytest.approx([5000.0, 5000.0 + 0.01 / rate, 5000.0 + 0.5 / rate])
    assert clock.now == pytest.approx(0.5 / rate)


def test_play_loops_with_increasing_timestamps() -> None:
    clock = FakeClock()
    gen = play(FRAMES, loop=True, clock=clock, sleep=clock.sleep, wall=lambda: 0.0)
    stamps = [next(gen).timestamp for _ in range(7)]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert stamps[3] == pytest.approx(0.51)
    assert list(play([], clock=clock, sleep=clock.sleep)) == []


def test_play_feeds_a_virtual_bus() -> None:
    frames = simulate("demo", 1).frames[:200]
    with can.Bus(interface="virtual", channel="sim-test", receive_own_messages=False) as tx, \
            can.Bus(interface="virtual", channel="sim-test") as rx:
        for msg in play(frames, "sim-test", rate=1000.0):
            tx.send(msg)
        got = [rx.recv(1.0) for _ in frames]
    assert [(m.arbitration_id, bytes(m.data)) for m in got if m is not None] == [f[1:] for f in frames]
