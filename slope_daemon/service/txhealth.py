"""Whether our output still goes out: a transmit path that fails for good (:class:`TxHealth`).

A single failed send is routine (a full transmit queue drops that frame, counted as ``tx-dropped``). A
send path that accepts nothing for ``[output] tx_fail_s`` (default 1 s) is not: ENOBUFS for ever (a
controller whose frames are never acknowledged fills its queue and keeps it full, a qdisc that drops
everything), a socket that stays unwritable, an interface that is down or absent. Consumers then see no
ROAD_SLOPE at all, so the daemon says so, from the first failure after the last successful send:

- after ``tx_fail_s`` without one successful send the output is *failing*: one ERROR line, counted
  (``tx-fail`` in ``STATUS=``: the number of such episodes), the state in ``STATUS=`` says so while it
  lasts, and the loop reopens the bus then and every ``retry_s`` after (a new socket gets a new send
  buffer; a bus-off that the driver did not restart ends with a reopen);
- while it lasts an ERROR line at most every :data:`TX_FAIL_REPORT_S` with the frames lost since;
- the first successful send ends it: one WARNING line with how long it lasted and the frames lost.

The watchdog is not touched: it proves that the loop turns, and a restart does not repair a bus (the
daemon already reopens it), it only loses the estimator's state and, repeated, ends in systemd's start
limit with no daemon at all. The fault shows in ``systemctl status`` (the ``STATUS=`` text), in the
journal at ERROR, and in the ``tx-fail`` counter. All times are the loop's monotonic clock, s.
"""

from __future__ import annotations

import logging
import math

log = logging.getLogger(__name__)

TX_FAIL_REPORT_S = 60.0  # while the output fails: an ERROR line at most this often, s
TX_FAIL_PERIODS = 3.0  # the limit is at least this many output periods (the loop: max(tx_fail_s, this * T))


class TxHealth:
    """Fed by the loop: :meth:`failed` for every send that did not go out (and when the bus is lost or
    cannot be opened), :meth:`sent` for every one that did; :meth:`due_reopen` once per turn."""

    def __init__(self, where: str = "") -> None:
        self.where = where  # "can0: ", for the log lines
        self.episodes = 0  # times the output was declared failing
        self.lost = 0  # sends failed in the current run of failures
        self.why = ""  # the latest failure
        self.failing = False  # declared: longer than the limit without a successful send
        self._last_sent: float | None = None
        self._since: float | None = None  # start of the current run of failures (the last success)
        self._next_report = math.inf
        self._next_reopen = math.inf

    def sent(self, now_s: float) -> bool:
        """A frame went out; True when that ended a declared failure."""
        self._last_sent = now_s
        if self._since is None:
            return False
        ended = self.failing
        if ended:
            log.warning("%soutput back: frames sent again after %.1f s without one (%d not sent)",
                        self.where, now_s - self._since, self.lost)
        self.failing = False
        self._since = None
        self.lost = 0
        self._next_report = self._next_reopen = math.inf
        return ended

    def failed(self, now_s: float, why: str, *, frame: bool = True) -> None:
        """A send failed (``frame``: a frame was lost; False: the bus was lost or could not be opened)."""
        self.why = why
        if frame:
            self.lost += 1
        if self._since is None:
            self._since = self._last_sent if self._last_sent is not None else now_s

    def failing_for(self, now_s: float) -> float:
        """Seconds since the last successful send while sends fail, else 0."""
        return 0.0 if self._since is None else now_s - self._since

    def check(self, now_s: float, limit_s: float, retry_s: float) -> bool:
        """Declare and report the failure when due; True when the bus should be reopened now."""
        if self._since is None or now_s - self._since < limit_s:
            return False
        if not self.failing:
            self.failing = True
            self.episodes += 1
            log.error("%soutput failing: no frame sent for %.1f s (%s); consumers get no ROAD_SLOPE. "
                      "Reopening the bus every %g s; counted as tx-fail in STATUS, logged again at most "
                      "every %g s", self.where, now_s - self._since, self.why, retry_s, TX_FAIL_REPORT_S)
            self._next_report = now_s + TX_FAIL_REPORT_S
            self._next_reopen = now_s
        elif now_s >= self._next_report:
            log.error("%soutput still failing after %.0f s: %d frames not sent (%s)", self.where,
                      now_s - self._since, self.lost, self.why)
            self._next_report = now_s + TX_FAIL_REPORT_S
        if now_s < self._next_reopen:
            return False
        self._next_reopen = now_s + retry_s
        return True

    def state(self, now_s: float) -> str | None:
        """The ``STATUS=`` state text while failing, else None."""
        if not self.failing:
            return None
        return f"OUTPUT FAILING: no frame sent for {self.failing_for(now_s):.0f} s ({self.why})"
