"""A progress display for the long offline commands (``batch``, ``benchmark``, ``tune``), on stderr.

On a terminal it is one line redrawn in place (``\\r``) at most every :data:`TTY_EVERY_S`: a bar, the items
done of the total, the frames done, the rate in frames/s (items/s where no frames are counted) and the
estimated time left; closed with a newline. Anywhere else (a log file, a pipe, journald) it writes plain
lines, each a complete sentence: with ``plain_every_s=0`` one line per item done (``batch``'s log: the item's
own note), else at most one line per ``plain_every_s`` and nothing at the end, so a quick run that is not on
a terminal prints nothing at all. The ETA weighs each item by its ``weight`` (``batch``: the log's size in
bytes), else counts items. The clock and the stream are injected, so it is tested without waiting.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO

TTY_EVERY_S = 0.2  # a redraw on a terminal at most this often
PLAIN_EVERY_S = 60.0  # the default: a plain line at most this often (0: one per item)
BAR_WIDTH = 24
MIN_ETA_SHARE = 0.01  # no ETA before this share of the work is done (one tiny file says nothing)


def duration(seconds: float) -> str:
    """``42 s``, ``3 min 05 s``, ``2 h 07 min``; ``?`` when not finite."""
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Progress:
    """Counts items done of ``total`` (and the frames they held) and shows it on ``stream``."""

    def __init__(self, label: str, total: int, *, total_weight: float | None = None,
                 stream: TextIO | None = None, clock: Callable[[], float] = time.monotonic,
                 tty: bool | None = None, plain_every_s: float = PLAIN_EVERY_S) -> None:
        self.label = label
        self.total = total
        self.total_weight = float(total if total_weight is None else total_weight)
        self.stream = sys.stderr if stream is None else stream
        self.clock = clock
        self.tty = _isatty(self.stream) if tty is None else tty
        self.plain_every_s = plain_every_s
        self.done = 0
        self.frames = 0
        self.weight = 0.0
        self.start = clock()
        self._shown = -math.inf if self.tty or plain_every_s <= 0 else self.start  # the last line's time
        self._width = 0  # of the last terminal line (to blank its rest)

    def advance(self, n: int = 1, frames: int = 0, weight: float | None = None, note: str = "",
                skipped: bool = False) -> None:
        """``n`` more items done, holding ``frames`` frames and ``weight`` (default ``n``) of the total;
        ``skipped`` items (no work: ``batch``'s unchanged logs) leave the rate and the ETA alone."""
        self.done += n
        self.frames += frames
        if skipped:
            self.total_weight -= float(n if weight is None else weight)
        else:
            self.weight += float(n if weight is None else weight)
        now = self.clock()
        if self.tty:
            if now - self._shown >= TTY_EVERY_S or self.done >= self.total:
                self._draw(now)
        elif self.plain_every_s <= 0:
            self._line(now, note)
        elif now - self._shown >= self.plain_every_s:
            self._line(now, "")

    def close(self) -> None:
        """End the terminal line (after a last redraw); nothing in plain mode."""
        if self.tty and self.done:
            self._draw(self.clock())
            self._write("\n")

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def status(self, now: float) -> str:
        """``12/40 files, 1.2M frames, 35.1k frames/s, 1 min 20 s left`` (without the label or the bar)."""
        elapsed = now - self.start
        parts = [f"{self.done}/{self.total}"]
        if self.frames:
            parts.append(f"{_count(self.frames)} frames")
            rate = f"{_count(self.frames / elapsed)} frames/s" if elapsed > 0 else ""
        else:
            rate = f"{self.done / elapsed:.2f}/s" if elapsed > 0 else ""
        if rate:
            parts.append(rate)
        parts.append(f"{duration(elapsed)} elapsed")
        if self.done < self.total:
            share = self.weight / self.total_weight if self.total_weight > 0 else 0.0
            left = elapsed * (1.0 - share) / share if share >= MIN_ETA_SHARE else math.nan
            parts.append(f"{duration(left)} left")
        return ", ".join(parts)

    def _bar(self) -> str:
        share = min(1.0, self.weight / self.total_weight) if self.total_weight > 0 else 1.0
        full = round(share * BAR_WIDTH)
        return "[" + "#" * full + "." * (BAR_WIDTH - full) + f"] {100 * share:3.0f} %"

    def _draw(self, now: float) -> None:
        text = f"{self.label} {self._bar()} {self.status(now)}"
        pad = " " * max(0, self._width - len(text))
        self._width = len(text)
        self._shown = now
        self._write("\r" + text + pad)

    def _line(self, now: float, note: str) -> None:
        self._shown = now
        self._write(f"{self.label}: {self.status(now)}" + (f": {note}" if note else "") + "\n")

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # a closed or full stderr must not end the work
            pass


def _count(x: float) -> str:
    """``950``, ``12.3k``, ``4.56M``."""
    if x >= 1e6:
        return f"{x / 1e6:.2f}M"
    if x >= 1e4:
        return f"{x / 1e3:.1f}k"
    return f"{x:.0f}"


def _isatty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
