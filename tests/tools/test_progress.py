"""progress: the terminal bar (redrawn in place, throttled, closed with a newline), the plain lines of a log
(one per item, or one a minute and nothing for a quick run), the rate and the ETA, on an injected clock."""

from __future__ import annotations

import io

import pytest

from slope_daemon.tools.progress import Progress, duration


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_durations() -> None:
    assert duration(42.4) == "42 s"
    assert duration(185) == "3 min 05 s"
    assert duration(7620) == "2 h 07 min"
    assert duration(float("nan")) == "?" and duration(float("inf")) == "?"


def test_the_terminal_bar_is_one_line_redrawn_with_rate_and_eta() -> None:
    clock, out = Clock(), io.StringIO()
    bar = Progress("batch", 4, total_weight=400.0, stream=out, clock=clock, tty=True)
    clock.now += 10.0
    bar.advance(frames=50_000, weight=100.0)
    first = out.getvalue()
    assert first.startswith("\rbatch [######..................]  25 % 1/4, 50.0k frames, 5000 frames/s")
    assert first.endswith("10 s elapsed, 30 s left")  # 100 of 400 in 10 s: 30 s for the other 300
    assert "\n" not in first
    clock.now += 0.05  # within the redraw interval: nothing written
    bar.advance(frames=1, weight=1.0)
    assert out.getvalue() == first
    clock.now += 20.0
    bar.advance(2, frames=100_000, weight=299.0)  # the last items: always drawn
    bar.close()
    text = out.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and text.count("\n") == 1
    last = text.split("\r")[-1]
    assert "4/4, 150.0k frames" in last and "left" not in last and "100 %" in last


def test_a_shorter_redraw_blanks_the_rest_of_the_line() -> None:
    clock, out = Clock(), io.StringIO()
    bar = Progress("x", 2, stream=out, clock=clock, tty=True)
    clock.now += 1.0
    bar.advance()
    clock.now += 1.0
    bar.advance()  # the last: no "left" any more
    one, two = out.getvalue().split("\r")[1:]
    assert one.endswith("1 s left") and "left" not in two
    assert len(two) == len(one) and two.endswith(" ")


def test_plain_lines_one_per_item_with_its_note() -> None:
    clock, out = Clock(), io.StringIO()
    bar = Progress("batch", 2, stream=out, clock=clock, tty=False, plain_every_s=0)
    clock.now += 2.0
    bar.advance(frames=1000, note="a.log: done")
    clock.now += 2.0
    bar.advance(note="b.log: failed: no frames")
    bar.close()
    lines = out.getvalue().splitlines()
    assert lines == ["batch: 1/2, 1000 frames, 500 frames/s, 2 s elapsed, 2 s left: a.log: done",
                     "batch: 2/2, 1000 frames, 250 frames/s, 4 s elapsed: b.log: failed: no frames"]


def test_plain_lines_at_most_once_a_minute_and_none_for_a_quick_run() -> None:
    clock, out = Clock(), io.StringIO()
    quick = Progress("benchmark", 3, stream=out, clock=clock, tty=False)
    for _ in range(3):
        clock.now += 5.0
        quick.advance()
    quick.close()
    assert out.getvalue() == ""  # the first line is due a minute after the start
    slow = Progress("benchmark", 10, stream=out, clock=clock, tty=False)
    for _ in range(10):
        clock.now += 25.0
        slow.advance()
    slow.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 3  # at 75 s, 150 s and 225 s: 25 s steps, 60 s apart at least
    assert lines[0] == "benchmark: 3/10, 0.04/s, 1 min 15 s elapsed, 2 min 55 s left"


def test_skipped_items_leave_the_eta_to_the_work_done() -> None:
    clock, out = Clock(), io.StringIO()
    bar = Progress("batch", 3, total_weight=300.0, stream=out, clock=clock, tty=False, plain_every_s=0)
    bar.advance(weight=100.0, skipped=True)  # stored: no time spent, no work
    clock.now += 10.0
    bar.advance(frames=10, weight=100.0)
    assert out.getvalue().splitlines()[-1].endswith("10 s elapsed, 10 s left")  # 100 of the 200 to do


def test_no_eta_before_a_share_of_the_work_and_a_broken_stream_is_ignored() -> None:
    clock = Clock()
    out = io.StringIO()
    bar = Progress("batch", 2, total_weight=1e6, stream=out, clock=clock, tty=False, plain_every_s=0)
    clock.now += 1.0
    bar.advance(weight=5.0)  # a tiny broken file first says nothing about the time left
    assert out.getvalue().rstrip().endswith("? left")
    out.close()
    bar.advance(weight=5.0)  # a closed stderr does not end the work


@pytest.mark.parametrize("tty", [True, False])
def test_auto_detects_a_terminal(tty: bool) -> None:
    class Stream(io.StringIO):
        def isatty(self) -> bool:
            return tty

    assert Progress("x", 1, stream=Stream()).tty is tty
