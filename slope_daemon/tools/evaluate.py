"""Accuracy of a slope estimate against ground truth: the paper's Table 1 metrics and ours.

Alignment. Everything is evaluated on the truth's time grid. At each truth time ``t`` the estimate (and its
sigma) is interpolated linearly between the estimate rows just before and just after ``t``; the sample
counts only if both rows have status ``valid`` or ``degraded`` and both are within ``max_age_s`` of ``t``
(so a gap or an invalid stretch is never bridged). ``error = estimate - truth`` (deg).

Unknown truth. A truth row whose ``slope_deg`` is NaN (:mod:`.reference`) is unknown: every metric skips it,
as it skips a truth time without a counted estimate; a metric without any known sample is NaN, printed
``n/a``. The time spans of estimate and truth must overlap (else a :class:`.LogError`).

Settling. ``settle_time_s`` is the first estimate row whose status is ``valid`` or ``degraded``: the
estimator has converged (a profile whose sigma stays above ``[output] valid_sigma_deg``, such as the paper's,
publishes DEGRADED "uncertain" from then on, never VALID); accuracy is measured on the counted truth samples
from then on (the paper's "after the filter has stabilised").

Definitions (all on the counted, settled samples unless said otherwise):

* ``delay_s`` (paper: response delay): the lag ``tau`` in ``[0, max_lag_s]`` that minimises the variance
  of ``estimate(t) - truth(t - tau)``, i.e. the shift that best aligns the estimate with the truth up to a
  constant bias, refined between grid samples by a parabola, over the pairs whose truth is known. NaN when
  the truth slope varies by less than 0.2 deg (std) or fewer than 10 samples count.
* ``err_min_deg``/``err_max_deg`` (paper: error range), ``err_var_deg2`` (paper: error variance,
  ``np.var``), ``bias_deg`` (mean error), ``rmse_deg``, ``p95_deg`` (95th percentile of |error|),
  ``max_abs_deg``.
* Grade steps (:func:`find_steps`): a change of the truth slope of at least ``min_step_deg`` within 4 s,
  with the slope level for 2 s after it. ``t90_s`` is the time from the truth crossing 50 % of the step
  (the instant of the equivalent ideal step) to the estimate first reaching 90 % of it; ``overshoot_pct`` the
  estimate's largest excursion beyond the new level, in % of the step, until the next step or 10 s.
  Each is the worst over the steps (inf when the estimate never reaches 90 %); NaN without steps. An unknown
  truth sample just before a transition or in the 2 s after it leaves that step out.
* ``standstill_err_deg``: for each standstill (truth speed 0) the mean error from ``standstill_delay_s``
  after stopping until moving again; the largest magnitude over standstills (signed). NaN without any.
  Rows with an unknown speed neither start nor end a standstill.
* ``sigma2_fraction``: the fraction of counted samples with ``|error| <= 2 sigma`` (sigma held like the
  estimate): 0.95 for an honest Gaussian sigma.
* ``coverage``: the fraction of settled, known truth time that has a counted estimate at all.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from slope_daemon.tools.reference import Reference, Table, load_reference, read_table, require_overlap

FloatArray = NDArray[np.float64]

log = logging.getLogger(__name__)

_USABLE = {"valid", "degraded", "1", "2"}


@dataclass(frozen=True)
class StepResult:
    t_s: float  # when the truth crossed 50 % of the step (truth time base), s
    size_deg: float  # signed step size
    t90_s: float  # inf when 90 % is never reached
    overshoot_pct: float


@dataclass(frozen=True)
class Metrics:
    n: int  # counted settled samples
    coverage: float
    settle_time_s: float  # from the first truth sample; inf if never valid or degraded
    delay_s: float
    err_min_deg: float
    err_max_deg: float
    err_var_deg2: float
    bias_deg: float
    rmse_deg: float
    p95_deg: float
    max_abs_deg: float
    t90_s: float
    overshoot_pct: float
    standstill_err_deg: float
    sigma2_fraction: float
    steps: tuple[StepResult, ...] = field(default=())

    def format(self) -> str:
        """A two-column table, one metric per line."""
        err_range = (f"[{self.err_min_deg:.2f}, {self.err_max_deg:.2f}] deg" if self.n else "n/a")
        rows = [
            ("samples after settling", f"{self.n}"),
            ("coverage", _fmt(100 * self.coverage, ".1f", " %")),
            ("settling time", _fmt(self.settle_time_s, ".2f", " s")),
            ("response delay", _fmt(self.delay_s, ".2f", " s")),
            ("error range", err_range),
            ("error variance", _fmt(self.err_var_deg2, ".4f", " deg^2")),
            ("bias", _fmt(self.bias_deg, ".3f", " deg")),
            ("RMSE", _fmt(self.rmse_deg, ".3f", " deg")),
            ("p95 |error|", _fmt(self.p95_deg, ".3f", " deg")),
            ("max |error|", _fmt(self.max_abs_deg, ".3f", " deg")),
            ("t90 (worst step)", f"{_fmt(self.t90_s, '.2f', ' s')} ({len(self.steps)} steps)"),
            ("overshoot (worst step)", _fmt(self.overshoot_pct, ".1f", " %")),
            ("standstill error", _fmt(self.standstill_err_deg, ".3f", " deg")),
            ("|error| <= 2 sigma", _fmt(100 * self.sigma2_fraction, ".1f", " %")),
        ]
        width = max(len(r[0]) for r in rows)
        return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _fmt(value: float, spec: str, unit: str) -> str:
    """A metric with its unit, or ``n/a`` for NaN (no known sample to compute it from)."""
    return "n/a" if math.isnan(value) else f"{value:{spec}}{unit}"


def _float(table: Mapping[str, NDArray[np.generic]], key: str) -> FloatArray:
    return np.asarray(table[key], dtype=np.float64)


def _usable(status: NDArray[np.generic]) -> NDArray[np.bool_]:
    """Whether each estimate row is usable (valid or degraded); status as words or Status integers."""
    words = np.char.lower(np.asarray(status).astype(str))
    return np.isin(words, list(_USABLE))


def find_steps(t_s: FloatArray, slope_deg: FloatArray, min_step_deg: float = 2.0
               ) -> list[tuple[int, int, float, float]]:
    """Grade steps in a truth trace: (first index, last index of the transition, from_deg, to_deg)."""
    if len(t_s) < 3:
        return []
    dt = float(np.median(np.diff(t_s)))
    rate = np.abs(np.gradient(slope_deg, dt))
    moving = rate > 0.5  # deg/s
    idx = np.flatnonzero(moving)
    if idx.size == 0:
        return []
    gap = max(1, round(0.3 / dt))
    groups, start = [], idx[0]
    for a, b in itertools.pairwise(idx):
        if b - a > gap:
            groups.append((int(start), int(a)))
            start = b
    groups.append((int(start), int(idx[-1])))
    hold = round(2.0 / dt)
    out = []
    for i0, i1 in groups:
        if (i1 - i0) * dt > 4.0 or i1 + hold >= len(t_s) or (i0 > 0 and np.isnan(rate[i0 - 1])):
            continue  # too slow, too late, or the level before it is unknown
        before = float(slope_deg[max(0, i0 - 1)])
        after = slope_deg[i1 + 1: i1 + 1 + hold]
        size = float(after[0]) - before
        if abs(size) >= min_step_deg and float(np.ptp(after)) <= 0.1 * abs(size):
            out.append((i0, i1, before, float(after[0])))
    return out


def _step_response(t: FloatArray, est: FloatArray, ok: NDArray[np.bool_], truth: FloatArray,
                   step: tuple[int, int, float, float], end: int) -> StepResult:
    i0, i1, before, after = step
    size = after - before
    s = np.sign(size)
    progress = (truth[i0: i1 + 2] - before) * s
    i50 = i0 + int(np.argmax(progress >= 0.5 * abs(size)))
    win = np.arange(i50, end)
    win = win[ok[win]]
    if win.size == 0:
        return StepResult(float(t[i50]), size, math.inf, math.nan)
    reached = (est[win] - before) * s >= 0.9 * abs(size)
    t90 = float(t[win[np.argmax(reached)]] - t[i50]) if reached.any() else math.inf
    over = float(np.max((est[win] - after) * s)) / abs(size) * 100.0
    return StepResult(float(t[i50]), size, t90, max(over, 0.0))


def _delay(est: FloatArray, truth: FloatArray, ok: NDArray[np.bool_], dt: float, max_lag_s: float) -> float:
    """``ok`` counts only known truth samples; the lagged truth sample must be known too."""
    if ok.sum() < 10 or float(np.std(truth[ok])) < 0.2:
        return math.nan
    known = np.isfinite(truth)
    lags = np.arange(0, min(round(max_lag_s / dt), len(est) - 10) + 1)
    mse = np.full(len(lags), np.inf)
    for j, k in enumerate(lags):
        sel = ok[k:] & known[: len(known) - k]
        if sel.sum() >= 10:
            mse[j] = float(np.var(est[k:][sel] - truth[: len(truth) - k][sel]))
    if not np.isfinite(mse).any():
        return math.nan
    j = int(np.argmin(mse))
    frac = 0.0
    if 0 < j < len(lags) - 1 and np.all(np.isfinite(mse[j - 1: j + 2])):
        den = mse[j - 1] - 2 * mse[j] + mse[j + 1]
        frac = 0.5 * (mse[j - 1] - mse[j + 1]) / den if den > 0 else 0.0
    return float((lags[j] + frac) * dt)


def _standstill(t: FloatArray, speed: FloatArray, err: FloatArray, ok: NDArray[np.bool_], delay_s: float
                ) -> float:
    rows = np.flatnonzero(np.isfinite(speed))  # an unknown speed neither starts nor ends a standstill
    stopped = speed[rows] < 1e-3
    edges = np.flatnonzero(np.diff(np.concatenate(([0], stopped.astype(np.int8), [0]))))
    worst = math.nan
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        first, last = int(rows[a]), int(rows[b - 1])
        sel = np.arange(first, last + 1)
        sel = sel[(t[sel] >= t[first] + delay_s) & ok[sel]]
        if sel.size >= 10:
            m = float(np.mean(err[sel]))
            if math.isnan(worst) or abs(m) > abs(worst):
                worst = m
    return worst


def _coverage(ok: NDArray[np.bool_], settled: NDArray[np.bool_], known: NDArray[np.bool_], settle_t: float
              ) -> float:
    if settled.any():
        return float(ok.sum() / settled.sum())
    return 0.0 if math.isinf(settle_t) and known.any() else math.nan  # never usable: nothing covered


@dataclass(frozen=True)
class Aligned:
    """Estimates on the truth's time grid (see the module docstring, "Alignment" and "Settling")."""

    t_s: FloatArray  # the truth's times
    truth_deg: FloatArray  # NaN = unknown
    est_deg: FloatArray  # the estimate interpolated at t_s; NaN where the sample is not counted
    sigma_deg: FloatArray  # its sigma, likewise (NaN without a sigma column)
    counted: NDArray[np.bool_]  # known truth, settled, both neighbouring rows usable and young enough
    settle_t_s: float  # the first usable (VALID or DEGRADED) row's time (inf: none)

    @property
    def err_deg(self) -> FloatArray:
        """estimate - truth (NaN where not counted)."""
        return self.est_deg - self.truth_deg


def align(est: Mapping[str, NDArray[np.generic]], truth: Mapping[str, NDArray[np.generic]],
          max_age_s: float = 0.1) -> Aligned:
    """Estimates (``t, slope_deg, status`` and optionally ``sigma_deg``) on the truth's grid (``t,
    slope_deg``), the truth's ``t`` increasing; the counted samples are those every metric uses."""
    order = np.argsort(_float(est, "t"), kind="stable")  # replay writes them in order; be safe anyway
    te, ye = _float(est, "t")[order], _float(est, "slope_deg")[order]
    se = _float(est, "sigma_deg")[order] if "sigma_deg" in est else np.full(len(te), np.nan)
    tt, yt = _float(truth, "t"), _float(truth, "slope_deg")
    if len(te) and len(tt):  # without estimates every metric is NaN (coverage 0)
        require_overlap(te, tt, "the estimate", "the truth")
    known = np.isfinite(yt)
    usable = _usable(np.asarray(est["status"])[order])
    n_e = len(te)
    i_prev = np.searchsorted(te, tt, side="right") - 1
    i_next = np.searchsorted(te, tt, side="left")
    ok = (i_prev >= 0) & (i_next < n_e)
    p, q = np.clip(i_prev, 0, max(n_e - 1, 0)), np.clip(i_next, 0, max(n_e - 1, 0))
    settle_t = float(te[np.argmax(usable)]) if usable.any() else math.inf
    ok &= (tt >= settle_t) & known
    if n_e:
        ok &= usable[p] & usable[q] & (tt - te[p] <= max_age_s) & (te[q] - tt <= max_age_s)
        span = te[q] - te[p]
        w = np.divide(tt - te[p], span, out=np.zeros_like(tt), where=span > 0)
        y_all = ye[p] + w * (ye[q] - ye[p])
        s_all = se[p] + w * (se[q] - se[p])
        ok &= np.isfinite(y_all)
    else:
        y_all = s_all = np.zeros_like(tt)
    return Aligned(tt, yt, np.where(ok, y_all, np.nan), np.where(ok, s_all, np.nan), ok, settle_t)


def evaluate(est: Mapping[str, NDArray[np.generic]], truth: Mapping[str, NDArray[np.generic]], *,
             min_step_deg: float = 2.0, standstill_delay_s: float = 2.0, max_lag_s: float = 3.0,
             max_age_s: float = 0.1) -> Metrics:
    """Metrics of estimates (``t, slope_deg, status`` and optionally ``sigma_deg``) against a truth
    (``t, slope_deg`` and optionally ``speed_mps``; NaN = unknown), dicts of arrays in one time base (s),
    the truth's ``t`` increasing (:func:`.reference.load_reference` makes it so). See the module docstring."""
    a = align(est, truth, max_age_s)
    tt, yt, y, sig, ok, settle_t = a.t_s, a.truth_deg, a.est_deg, a.sigma_deg, a.counted, a.settle_t_s
    known = np.isfinite(yt)
    err = a.err_deg
    e = err[ok]
    dt = float(np.median(np.diff(tt))) if len(tt) > 1 else 0.01
    settled = (tt >= settle_t) & known
    nan = math.nan
    steps = find_steps(tt, yt, min_step_deg)
    results = []
    for k, st in enumerate(steps):
        end = steps[k + 1][0] if k + 1 < len(steps) else len(tt)
        end = min(end, st[1] + round(10.0 / dt))
        results.append(_step_response(tt, y, ok, yt, st, end))
    speed = _float(truth, "speed_mps") if "speed_mps" in truth else np.ones_like(tt)
    return Metrics(
        n=int(e.size),
        coverage=_coverage(ok, settled, known, settle_t),
        settle_time_s=settle_t - float(tt[0]) if len(tt) else nan,
        delay_s=_delay(np.nan_to_num(y), yt, ok, dt, max_lag_s),
        err_min_deg=float(e.min()) if e.size else nan,
        err_max_deg=float(e.max()) if e.size else nan,
        err_var_deg2=float(np.var(e)) if e.size else nan,
        bias_deg=float(np.mean(e)) if e.size else nan,
        rmse_deg=float(np.sqrt(np.mean(e**2))) if e.size else nan,
        p95_deg=float(np.percentile(np.abs(e), 95)) if e.size else nan,
        max_abs_deg=float(np.max(np.abs(e))) if e.size else nan,
        t90_s=max((r.t90_s for r in results), default=nan),
        overshoot_pct=max((r.overshoot_pct for r in results if not math.isnan(r.overshoot_pct)), default=nan),
        standstill_err_deg=_standstill(tt, speed, err, ok, standstill_delay_s),
        sigma2_fraction=float(np.mean(np.abs(e) <= 2.0 * sig[ok])) if e.size and "sigma_deg" in est else nan,
        steps=tuple(results),
    )


def load_estimates(path: str | Path) -> Table:
    """An estimates CSV (replay's ``t,slope_deg,grade_pct,sigma_deg,status,...``); status stays text."""
    return read_table(path, ("t", "slope_deg", "status"), text={"status", "reason"})


def load_truth(path: str | Path) -> Table:
    """A truth CSV (the simulator's ``t,slope_deg,grade_pct,speed_mps,...``), sorted, one row per time; what
    the reader repaired is logged as a warning."""
    ref = load_reference(path)
    if ref.repaired():
        log.warning("%s", ref.summary())
    return ref.columns


def run_evaluate(est_path: str | Path, truth: str | Path | Reference) -> str:
    """``slope-daemon evaluate EST.csv TRUTH.csv``: what was read, then the metrics table. ``truth`` is a
    path or a reference already read (``replay --truth`` reads it before replaying)."""
    est = load_estimates(est_path)
    ref = truth if isinstance(truth, Reference) else load_reference(truth)
    require_overlap(np.asarray(est["t"], dtype=np.float64), ref.t_s, str(est_path), ref.path)
    return ref.summary() + "\n" + evaluate(est, ref.columns).format()
