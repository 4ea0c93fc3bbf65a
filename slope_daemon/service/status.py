"""systemd status of the live daemon: the ``STATUS=`` text once a second and the watchdog ping, and what
the daemon reports of another node sending on its output ID (:class:`ForeignSender`).

The reporter reads the loop through one callable that returns a :class:`Snapshot` when a status is due: it
needs nothing of the loop's class (the loop imports this module, not the other way round).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import can

from slope_daemon.records import Estimate
from slope_daemon.service.sdnotify import SdNotifier

log = logging.getLogger(__name__)

STATUS_EVERY_S = 1.0  # systemd STATUS= refresh, s
MIN_RATE_SPAN_S = 1e-3  # rates are counted over at least this span, s
# another node on our output ID: logged at most this often, and named in the state this long after, s
FOREIGN_REPORT_S = 10.0


def frame_text(msg: can.Message) -> str:
    """A frame as candump writes it: ``3F0#0102...`` (8 hex digits for an extended ID)."""
    return f"{msg.arbitration_id:{'08X' if msg.is_extended_id else '03X'}}#{bytes(msg.data).hex().upper()}"


class ForeignSender:
    """Data frames on our output ID that we did not send (our own are not looped back to us): another node
    on our ID, whose frames consumers cannot tell from ours (wrong CRCs and counters for them). Nothing can
    stop it from here, so the daemon keeps publishing and says so: each frame is counted; the first is
    logged at WARNING with its data, later ones at most every :data:`FOREIGN_REPORT_S` with the count since
    (:meth:`flush`, also after the sender stopped); :meth:`recent` names it in the state meanwhile. With
    ``--listen-only`` nothing of ours collides, but a transmitting daemon there would: the same."""

    def __init__(self) -> None:
        self.count = 0
        self.last_s = -math.inf  # loop clock of the latest one
        self._where = ""  # "can0: ", of the latest one
        self._shown_id = ""
        self._latest: can.Message | None = None
        self._reported = 0  # count at the latest report
        self._reported_s = -math.inf
        self._next_report_s = -math.inf

    def on_frame(self, msg: can.Message, now_s: float, where: str, shown_id: str) -> None:
        """One such frame at ``now_s`` (loop clock) on ``where`` ("can0: ") for our ID ``shown_id``."""
        self.count += 1
        self.last_s = now_s
        self._where, self._shown_id, self._latest = where, shown_id, msg
        if self._reported == 0:
            log.warning("%sanother node sends on our output ID %s (first frame %s): consumers cannot tell "
                        "its frames from ours; counted as foreign-out-id in STATUS, logged at most every "
                        "%g s", where, shown_id, frame_text(msg), FOREIGN_REPORT_S)
            self._done(now_s)
        else:
            self.flush(now_s)

    def flush(self, now_s: float, final: bool = False) -> None:
        """Log the frames not reported yet when the next report is due (``final``: at once, on stopping)."""
        since = self.count - self._reported
        if since == 0 or (now_s < self._next_report_s and not final):
            return
        assert self._latest is not None  # since > 0
        log.warning("%s%d more frame%s from another node on our output ID %s in the last %.1f s (%d in all; "
                    "latest %s)", self._where, since, "" if since == 1 else "s", self._shown_id,
                    now_s - self._reported_s, self.count, frame_text(self._latest))
        self._done(now_s)

    def _done(self, now_s: float) -> None:
        self._reported, self._reported_s = self.count, now_s
        self._next_report_s = now_s + FOREIGN_REPORT_S

    def recent(self, now_s: float) -> str | None:
        """The state text while the latest one is younger than :data:`FOREIGN_REPORT_S`, else None."""
        if now_s - self.last_s >= FOREIGN_REPORT_S:
            return None
        return f"another node sends on our output ID {self._shown_id}"


@dataclass(frozen=True, slots=True)
class Snapshot:
    """What the status shows, read from the loop at one moment."""

    where: str  # "can0: ", "can0 listen-only: ", or "" before the first build
    problem: str | None  # why the bus does not work, during an outage
    last: Estimate | None  # the latest published estimate
    frames_in: int
    frames_out: int
    tx_dropped: int
    tx_errors: int
    error_frames: int
    bus_off: int
    restarts: int
    accel_samples: int
    speed_samples: int
    foreign_out_id: int  # frames of another node on our output ID
    foreign_sender: str | None  # while recent: "another node sends on our output ID 0x3F0"
    tx_fail: int = 0  # times the output was declared failing (no frame sent for [output] tx_fail_s)
    tx_failing: str | None = None  # while it fails: "OUTPUT FAILING: no frame sent for 12 s (...)"


class StatusReporter:
    """``STATUS=`` text every :data:`STATUS_EVERY_S`, ``WATCHDOG=1`` at the notifier's watchdog interval,
    both from the loop itself (so a stuck loop stops the pings). Times are the loop's monotonic clock, s."""

    def __init__(self, notifier: SdNotifier, snapshot: Callable[[], Snapshot], now_s: float) -> None:
        self.notifier = notifier
        self.snapshot = snapshot
        self.next_tick = 0.0
        self._next_ping = 0.0
        self._last_counts = (0, 0, 0, 0)
        self._last_t = now_s

    def counts(self, snap: Snapshot | None = None) -> str:
        s = self.snapshot() if snap is None else snap
        return (f"in {s.frames_in} out {s.frames_out} tx-dropped {s.tx_dropped} tx-errors {s.tx_errors} "
                f"tx-fail {s.tx_fail} error-frames {s.error_frames} bus-off {s.bus_off} "
                f"restarts {s.restarts} foreign-out-id {s.foreign_out_id}")

    def text(self, rates: str = "", snap: Snapshot | None = None) -> str:
        s = self.snapshot() if snap is None else snap
        if s.problem is not None:
            state = s.problem
        elif s.last is None:
            state = f"{s.where}running, nothing published yet"
        else:
            state = f"{s.where}{s.last.status.word}" + (f" ({s.last.reason})" if s.last.reason else "")
        failing = None if s.tx_failing is None else f"{s.where}{s.tx_failing}"
        return "; ".join(x for x in (failing, state, s.foreign_sender, rates, self.counts(s)) if x)

    def tick(self, now: float) -> None:
        n = self.notifier
        interval = n.watchdog_interval_s
        if interval is not None and now >= self._next_ping:
            n.watchdog()
            self._next_ping = now + interval
        if now < self.next_tick:
            return
        self.next_tick = now + STATUS_EVERY_S
        if not n.enabled:
            return
        s = self.snapshot()
        counts = (s.frames_in, s.accel_samples, s.speed_samples, s.frames_out)
        dt = max(now - self._last_t, MIN_RATE_SPAN_S)
        r = [(a - b) / dt for a, b in zip(counts, self._last_counts, strict=True)]
        self._last_counts, self._last_t = counts, now
        n.status(self.text(f"accel {r[1]:.0f}/s speed {r[2]:.0f}/s out {r[3]:.0f}/s", s))
