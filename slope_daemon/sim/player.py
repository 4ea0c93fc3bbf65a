"""Simulated frames as python-can Messages, at once or paced in real time (``slope-daemon demo``)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence

import can

from slope_daemon.sim.writer import Frame


def messages(frames: Sequence[Frame], channel: str = "can0") -> Iterator[can.Message]:
    """The frames as received Messages with their simulated timestamps."""
    for t, fid, data in frames:
        yield can.Message(timestamp=t, arbitration_id=fid, is_extended_id=False, data=data, channel=channel,
                          is_rx=True)


def play(frames: Sequence[Frame], channel: str = "can0", *, rate: float = 1.0, loop: bool = False,
         clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
         wall: Callable[[], float] = time.time) -> Iterator[can.Message]:
    """Yield each frame when it is due, ``rate`` times real time, timestamps moved to the wall clock.

    Meant for ``bus.send(msg)`` on a python-can ``virtual`` (or vcan) bus. With ``loop`` the drive repeats
    forever (timestamps keep increasing). Never sleeps when behind: late frames go out at once.
    """
    if not frames or rate <= 0.0:
        return
    t_first = frames[0][0]
    span = frames[-1][0] - t_first + 0.01
    start_mono, start_wall = clock(), wall()
    lap = 0
    while True:
        for t, fid, data in frames:
            offset = (lap * span + t - t_first) / rate
            delay = start_mono + offset - clock()
            if delay > 0.0:
                sleep(delay)
            yield can.Message(timestamp=start_wall + offset, arbitration_id=fid, is_extended_id=False,
                              data=data, channel=channel)
        if not loop:
            return
        lap += 1
