"""paper.py: the paper's filter at its T (value for value) and at other input rates (measured period, the
paper's time constants kept in seconds)."""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np
import pytest

from slope_daemon.config import CalibrationConfig, FilterConfig, load_config
from slope_daemon.estimation import paper
from slope_daemon.estimation.factory import make_estimator
from slope_daemon.estimation.kalman import paper_F
from slope_daemon.estimation.paper import R1, PaperEstimator, paper_tuning
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.records import Kind, Status
from slope_daemon.tools.benchmark import columns
from slope_daemon.tools.evaluate import Metrics, evaluate
from slope_daemon.tools.replay import estimates
from slope_daemon.units import G_MPS2

if TYPE_CHECKING:
    from slope_daemon.sim import SimResult

sim = pytest.importorskip("slope_daemon.sim")

Sample = tuple[float, float | None, float]  # (accel time, speed sent just before it or None, accel value)


def _stream(period_s: float, n: int, seed: int, *, jitter_s: float = 0.0, lose_every: int = 0,
            speed_every: int = 2) -> list[Sample]:
    """``n`` accelerometer samples every ``period_s`` (a speed sample before every ``speed_every``-th), a
    gentle speed and a noisy accelerometer; every ``lose_every``-th frame lost (not sent at all)."""
    rng = np.random.default_rng(seed)
    out: list[Sample] = []
    for k in range(n):
        if lose_every and k % lose_every == lose_every - 1:
            continue
        t = k * period_s + float(rng.normal(0.0, jitter_s)) if jitter_s else k * period_s
        v = 12.0 + 0.5 * math.sin(t / 2.0) + 0.05 * float(rng.standard_normal())
        out.append((t, v if k % speed_every == 0 else None, 0.4 + 0.2 * float(rng.standard_normal())))
    return out


def _feed(e: PaperEstimator, samples: list[Sample]) -> None:
    for t, v, a in samples:
        if v is not None:
            e.on_speed(t - 1e-4, v)
        e.on_accel(t, a)


def _reference(samples: list[Sample], step_s: float, alpha: float, n: int, p: float, q: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """The paper's adaptive filter written independently (eq. 2, 4, 5, 8, 9; joint update with an inverse)."""
    F = np.array([[1, step_s, -G_MPS2 * step_s], [0, 1, 0], [0, 0, 1.0]])
    H = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    x, P = np.zeros(3), np.eye(3)
    zv = za = 0.0
    vs: list[float] = []
    as_: list[float] = []
    v = math.nan
    for k, (_, v_new, a) in enumerate(samples):
        v = v_new if v_new is not None else v
        vs.append(v)
        as_.append(a)
        zv, za = (v, a) if k == 0 else (zv + alpha * (v - zv), za + alpha * (a - za))
        lo = max(0, k + 1 - n)
        R = np.diag([np.var(vs[lo:]), np.var(as_[lo:])]) * p
        if k == 0:
            x = np.array([zv, za, 0.0])
            continue
        x = F @ x
        P = F @ P @ F.T + q * np.eye(3)
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        x = x + K @ (np.array([zv, za]) - H @ x)
        P = (np.eye(3) - K @ H) @ P
    return x, P


def test_tuning_at_T_is_the_papers_value_for_value_and_keeps_time_constants_elsewhere() -> None:
    cfg = FilterConfig(profile="paper", alpha=0.2, window=100, gain=1e4)
    at_t = paper_tuning(cfg, True, 0.01)
    assert (at_t.step_s, at_t.ratio, at_t.alpha, at_t.window) == (0.01, 1.0, 0.2, 100)
    assert (at_t.gain, at_t.q, at_t.r) == (1e4, 1.0, (R1[0] * 1e4, R1[1] * 1e4))
    slow = paper_tuning(cfg, True, 0.1)  # 10 Hz
    assert slow.window == 10  # N*T = 1 s
    assert slow.alpha == pytest.approx(1.0 - 0.8**10)  # the low-pass's time constant -T/ln(1 - alpha) ...
    assert -0.1 / math.log(1.0 - slow.alpha) == pytest.approx(-0.01 / math.log(0.8))  # ... 45 ms at both
    assert slow.gain == pytest.approx(1e3) and slow.q == pytest.approx(10.0)  # p/r, Q*r: the same densities
    fixed = paper_tuning(FilterConfig(profile="paper-fixed"), False, 0.012)
    assert fixed.r == pytest.approx((R1[0] * 1e4 / 1.2, R1[1] * 1e4 / 1.2))
    assert fixed.q == pytest.approx(1.2) and fixed.window == 83
    assert paper_tuning(cfg, True, 1.0).window == 2  # never a window of one sample


def test_at_100_hz_with_jitter_and_lost_frames_it_is_the_paper_exactly() -> None:
    """Jitter and one frame in 20 lost (a block's mean interval 5 % long) keep T: the paper's filter."""
    samples = _stream(0.01, 1500, seed=3, jitter_s=3e-4, lose_every=20)
    e = make_estimator(FilterConfig(profile="paper", alpha=0.3), CalibrationConfig())
    assert isinstance(e, PaperEstimator)
    _feed(e, samples)
    assert e.period.period_s == pytest.approx(0.01 * 20 / 19, rel=0.01)  # measured: the losses count
    assert e.step_s == 0.01 and e.tuning == paper_tuning(e.cfg, True, 0.01)
    x, P = _reference(samples, 0.01, 0.3, 100, 1e4, 1.0)
    np.testing.assert_allclose(e.kf.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e.kf.P, P, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(e.kf.F, paper_F(0.01))


def test_at_10_hz_it_runs_at_the_measured_period_with_the_rescaled_tuning() -> None:
    """10 Hz inputs, nothing told in advance: after the first block of 20 frames the filter restarts at the
    measured period, and from there it is the paper's filter with A(P), N = 10, alpha' , p/10, Q = 10 I."""
    samples = _stream(0.1, 300, seed=4, speed_every=1)
    e = make_estimator(FilterConfig(profile="paper"), CalibrationConfig())
    assert isinstance(e, PaperEstimator) and e.step_s == 0.01  # nothing measured yet: T
    _feed(e, samples[:20])
    assert e.step_s == 0.01
    _feed(e, samples[20:21])  # the first block ends: 20 intervals since the first frame
    assert e.step_s == pytest.approx(0.1) and e.k == 1 and e.window == 10
    _feed(e, samples[21:])
    x, P = _reference(samples[20:], e.step_s, 1.0 - 0.8**10, 10, 1e3, 10.0)
    np.testing.assert_allclose(e.kf.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e.kf.P, P, rtol=0, atol=1e-9)


def test_the_expected_period_is_used_until_measured_and_reset_returns_to_it() -> None:
    cfg = FilterConfig(profile="paper-fixed")
    e = PaperEstimator(cfg, adaptive=False, accel_period_s=0.1)  # the DBC or config says 100 ms
    assert e.step_s == 0.1 and e.window == 10 and e.kf.F[0, 1] == 0.1
    assert PaperEstimator(cfg, adaptive=False, accel_period_s=0.0105).step_s == 0.01  # close to T: T
    _feed(e, _stream(0.012, 100, seed=5))  # the data say 83 Hz
    assert e.step_s == pytest.approx(0.012, rel=1e-3)
    e.reset()
    assert e.step_s == 0.1


def test_a_change_of_rate_is_followed_with_restarts_and_back_at_T_it_is_exact_again() -> None:
    """Mid-stream (no reset) the measured period moves at SamplePeriod's pace (by 2 % a block once 25 blocks
    are in); each move of the period in use restarts the filter (INIT), and back at 100 Hz it is T again."""
    e = PaperEstimator(FilterConfig(profile="paper-fixed"), adaptive=False)
    _feed(e, _stream(0.01, 500, seed=6))
    assert e.step_s == 0.01 and e.estimate(5.0).status is Status.VALID
    steps = []
    for s in [(5.0 + t, v, a) for t, v, a in _stream(0.1, 300, seed=7, speed_every=1)]:
        _feed(e, [s])
        steps.append((e.step_s, e.k))
    moves = [i for i in range(1, len(steps)) if steps[i][0] != steps[i - 1][0]]
    assert moves and all(steps[i][1] == 1 for i in moves)  # each move: a restart (x0 = [v0, a0, 0])
    assert all(steps[j][0] > steps[i][0] for i, j in itertools.pairwise(moves))  # towards 100 ms
    assert steps[moves[0]][0] > 1.1 * 0.01  # it left T only beyond T_BAND
    _feed(e, [(40.0 + t, v, a) for t, v, a in _stream(0.01, 3000, seed=8)])
    assert e.step_s == 0.01 and e.tuning == paper_tuning(e.cfg, False, 0.01)


def test_duplicated_frames_do_not_halve_the_period() -> None:
    """Every frame twice with the same stamp (a duplicated stream, a logger's echo): the same samples."""
    e = PaperEstimator(FilterConfig(profile="paper-fixed"), adaptive=False)
    doubled = [s for s in _stream(0.01, 600, seed=10) for _ in (0, 1)]
    _feed(e, doubled)
    assert e.step_s == 0.01 and e.k > 500  # never restarted: at T all along


def test_frames_stamped_in_pairs_still_give_T() -> None:
    """A USB adapter stamps two frames at once (intervals 0 and 2T), each with its own value: they count."""
    e = PaperEstimator(FilterConfig(profile="paper-fixed"), adaptive=False)
    paired = [(t - (k % 2) * 0.01, v, a) for k, (t, v, a) in enumerate(_stream(0.01, 600, seed=11))]
    _feed(e, paired)
    assert e.step_s == 0.01 and e.window == 100


def test_flagged_frames_count_for_the_period() -> None:
    """Every other frame flagged (on_missing): the period is that of the frames, not of the good samples."""
    e = PaperEstimator(FilterConfig(profile="paper"))
    for k, (t, v, a) in enumerate(_stream(0.01, 400, seed=9)):
        if v is not None:
            e.on_speed(t - 1e-4, v)
        if k % 2:
            e.on_missing(t, Kind.ACCEL)
        else:
            e.on_accel(t, a)
    assert e.step_s == 0.01 and e.period.period_s == pytest.approx(0.01)


def _decimated(result: SimResult, accel_every: int, speed_every: int) -> list[tuple[float, int, bytes]]:
    """The simulated drive's frames with only every ``n``-th frame of each message kept: a slower ECU."""
    db = sim.example_db()
    accel_id = db.get_message_by_name("Accelerometer").frame_id
    speed_id = db.get_message_by_name("WheelSpeeds").frame_id
    count = {accel_id: 0, speed_id: 0}
    every = {accel_id: accel_every, speed_id: speed_every}
    out = []
    for t, fid, data in result.frames:
        if fid in count:
            count[fid] += 1
            if count[fid] % every[fid]:
                continue
        out.append((t, fid, data))
    return out


@pytest.mark.parametrize("profile", ["paper-fixed", "paper"])
def test_a_10_hz_simulated_drive_has_the_papers_accuracy(profile: str,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """The simulated uphill drive with both inputs at 10 Hz: the accuracy and the delay (in seconds) of the
    same drive at 100 Hz, not the 17-20 deg RMSE of a filter that integrates 100 ms as 10 ms (what it was,
    and is again when T is kept whatever the period)."""
    result = sim.simulate("uphill", 2)
    slow = _decimated(result, 10, 5)
    overrides: dict[str, dict[str, object]] = {"filter": {"profile": profile}}

    def metrics(frames: list[tuple[float, int, bytes]], period_ms: float | None = None) -> Metrics:
        if period_ms is not None:
            overrides.update(accel={"period_ms": period_ms}, speed={"period_ms": period_ms})
        cfg = load_config(overrides=overrides)
        return evaluate(columns(list(estimates(build_pipeline(cfg), sim.messages(frames)))), result.truth)

    at_100 = metrics(result.frames)
    at_10 = metrics(slow, 100.0)
    assert at_10.rmse_deg < 1.2 * at_100.rmse_deg + 0.1  # paper-fixed 1.09 deg (1.07 at 100 Hz)
    assert at_10.max_abs_deg < 1.2 * at_100.max_abs_deg + 1.0
    assert abs(at_10.delay_s - at_100.delay_s) < 0.1
    monkeypatch.setattr(paper, "T_BAND", math.inf)  # the old behaviour: T whatever the period
    assert metrics(slow, 100.0).rmse_deg > 10.0
