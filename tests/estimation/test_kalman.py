"""kalman: the hand-written KF against an independent textbook implementation, and the paper's matrices."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slope_daemon.estimation.kalman import KalmanFilter, _floats, paper_F, paper_H
from slope_daemon.units import G_MPS2


def textbook_step(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray, H: np.ndarray, R: np.ndarray,
                  z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's eq. 2 written out with a matrix inverse (the reference, not the implementation)."""
    x = F @ x
    P = F @ P @ F.T + Q
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ (z - H @ x)
    P = (np.eye(len(x)) - K @ H) @ P
    return x, P


def random_spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return np.asarray(scale * (a @ a.T + n * np.eye(n)), dtype=np.float64)


def test_paper_matrices() -> None:
    T = 0.01
    np.testing.assert_array_equal(paper_F(T), [[1.0, T, -G_MPS2 * T], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(paper_H(), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert G_MPS2 == 9.80665


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_predict_update_match_textbook_on_paper_model(seed: int) -> None:
    rng = np.random.default_rng(seed)
    kf = KalmanFilter(3, 2)
    kf.F[:] = paper_F(0.01)
    kf.H[:] = paper_H()
    kf.Q[:] = np.eye(3)
    x = rng.normal(size=3)
    P = random_spd(rng, 3, 0.5)
    kf.x[:] = x
    kf.P[:] = P
    for _ in range(200):
        r = rng.uniform(0.01, 1e4, 2)  # variances, as R(k) of the paper
        R = np.diag(r)
        kf.R[:] = r
        z = rng.normal(size=2) * 3.0
        x, P = textbook_step(x, P, kf.F, kf.Q, kf.H, R, z)
        kf.predict()
        kf.update(z)
        np.testing.assert_allclose(kf.x, x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(kf.P, P, rtol=0, atol=1e-9)


def test_general_model_rows_and_direct_state_updates_match_textbook() -> None:
    """A time-varying 4-state model, one measurement row at a time, generic rows and unit rows."""
    rng = np.random.default_rng(5)
    kf = KalmanFilter(4, 2)
    x = rng.normal(size=4)
    P = random_spd(rng, 4, 1.0)
    kf.x[:] = x
    kf.P[:] = P
    for k in range(300):
        F = np.eye(4) + 0.05 * rng.normal(size=(4, 4))
        Q = random_spd(rng, 4, 0.01)
        kf.F[:] = F
        kf.Q[:] = Q
        kf.predict()
        x = F @ x
        P = F @ P @ F.T + Q
        h = rng.normal(size=4) if k % 2 else np.eye(4)[k % 4]
        r = float(rng.uniform(0.1, 2.0))
        z = float(rng.normal())
        x, P = textbook_step(x, P, np.eye(4), np.zeros((4, 4)), h[None, :], np.array([[r]]), np.array([z]))
        if k % 2:
            assert kf.update_row(h, z, r, 1)
        else:
            assert kf.update_state(k % 4, z, r, 1)
        np.testing.assert_allclose(kf.x, x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(kf.P, P, rtol=0, atol=1e-9)


def test_innovation_and_its_variance_are_stored() -> None:
    kf = KalmanFilter(2, 1)
    kf.P[:] = np.diag([4.0, 1.0])
    h = np.array([1.0, 0.0])
    kf.update_row(h, 3.0, 1.0, 0)
    assert kf.y[0] == 3.0  # y = z - H x
    assert kf.S[0] == 5.0  # S = H P H^T + R
    np.testing.assert_allclose(kf.K, [0.8, 0.0])  # K = P H^T / S


def test_chi_square_gate_rejects_without_changing_anything() -> None:
    kf = KalmanFilter(3, 1)
    x0, P0 = kf.x.copy(), kf.P.copy()
    assert not kf.update_state(0, 10.0, 1.0, gate=9.0)  # y^2/S = 100/2 > 9
    assert not kf.update_row(np.array([1.0, 0.0, 0.0]), np.nan, 1.0, gate=9.0)  # NaN is never accepted
    np.testing.assert_array_equal(kf.x, x0)
    np.testing.assert_array_equal(kf.P, P0)
    assert kf.update_state(0, 4.0, 1.0, gate=9.0)  # 16/2 = 8 <= 9


def test_steps_allocate_nothing_new() -> None:
    """The hot path writes into preallocated arrays: the arrays are the same objects after many steps."""
    kf = KalmanFilter(3, 2)
    ids = [id(a) for a in (kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R, kf.K)]
    kf.H[:] = paper_H()
    for _ in range(10):
        kf.predict()
        kf.update(np.array([1.0, 2.0]))
    assert [id(a) for a in (kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R, kf.K)] == ids


def plain_update(x: np.ndarray, P: np.ndarray, h: np.ndarray, z: float, r: float,
                 gate: float) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray | None]:
    """One gated scalar update written out plainly (the reference for the optimised paths)."""
    S = float(h @ P @ h) + r
    y = z - float(h @ x)
    if not y * y <= gate * S:
        return x, P, y, S, None
    K = P @ h / S
    return x + K * y, P - np.outer(K, h @ P), y, S, K


def assert_close(actual: np.ndarray, expected: np.ndarray, rel: float = 1e-12) -> None:
    scale = 1.0 + float(np.max(np.abs(expected)))
    assert float(np.max(np.abs(actual - expected))) <= rel * scale


def test_optimised_steps_match_a_plain_reference_over_thousands_of_gated_steps() -> None:
    """Predict, generic rows, unit rows and full updates in random order, some rejected by the gate, with
    F, Q, H, R, x and P written in place between the steps (as the estimators do): 1e-12 at every step."""
    rng = np.random.default_rng(11)
    n = 4
    kf = KalmanFilter(n, 2)
    x_view, P_view, K_view = kf.x, kf.P, kf.K  # held across the run: must stay the live state
    x = rng.normal(size=n)
    P = random_spd(rng, n, 0.5)
    kf.x[:] = x
    kf.P[:] = P
    accepted = rejected = 0
    for k in range(4000):
        op = k % 5
        if op == 0:
            F = np.eye(n) + 0.03 * rng.normal(size=(n, n))
            F /= max(1.0, float(np.max(np.abs(np.linalg.eigvals(F)))))
            Q = random_spd(rng, n, 0.002)
            kf.F[:] = F
            kf.Q[:] = Q
            kf.F[0, 1] = F[0, 1] = 0.01 * (k % 7)  # a single element, as the estimator writes dt
            kf.predict()
            x, P = F @ x, F @ P @ F.T + Q
        elif op in (1, 2):
            gate = (math.inf, 9.0, 1.0, 0.05)[k % 4]
            r = float(rng.uniform(0.01, 2.0))
            if op == 1:
                h = rng.normal(size=n)
                z = float(h @ x + rng.normal() * (1.0 + 20.0 * (k % 3 == 0)))  # some outliers
                ok = kf.update_row(h, z, r, k % 2, gate)
            else:
                i = int(rng.integers(n))
                h = np.eye(n)[i]
                z = float(x[i] + rng.normal() * (1.0 + 20.0 * (k % 3 == 0)))
                ok = kf.update_state(i, z, r, k % 2, gate)
            x, P, y, S, K = plain_update(x, P, h, z, r, gate)
            assert ok == (K is not None)
            assert abs(kf.y[k % 2] - y) <= 1e-12 * (1.0 + abs(y))
            assert abs(kf.S[k % 2] - S) <= 1e-12 * (1.0 + abs(S))
            if K is None:
                rejected += 1
            else:
                accepted += 1
                assert_close(kf.K, K)
        elif op == 3:
            H = rng.normal(size=(2, n))
            r2 = rng.uniform(0.01, 3.0, 2)  # both rows' (r above is one row's float)
            R = np.diag(r2)
            kf.H[:] = H
            kf.R[:] = r2
            kf.R[1] = R[1, 1] = 0.5  # in place, as the paper estimator writes R(k)
            z2 = H @ x + rng.normal(size=2)
            kf.update(z2)
            for j in range(2):
                x, P, _, _, _ = plain_update(x, P, H[j], float(z2[j]), float(R[j, j]), math.inf)
        else:  # the estimator's direct writes into the state
            i = int(rng.integers(n))
            kf.x[i] = x[i] = float(rng.normal())
            kf.P[i, i] += 0.1
            P[i, i] += 0.1
            if k % 10 == 4:
                kf.x[:] = x = rng.normal(size=n)
                kf.P[:] = P = random_spd(rng, n, 0.5)
        assert_close(kf.x, x)
        assert_close(kf.P, P)
    assert accepted > 1000 and rejected > 200
    assert x_view is kf.x and P_view is kf.P and K_view is kf.K


def test_writes_through_x_and_P_are_seen_by_the_next_steps() -> None:
    """x and P are views into the filter's combined storage: element, slice and whole-array writes all reach
    predict, update_row and update_state, and the state read back through them is the filter's."""
    kf = KalmanFilter(3, 1)
    kf.F[:] = paper_F(0.1)
    kf.Q[:] = np.zeros((3, 3))
    kf.x[0] = 2.0  # element write
    kf.x[1:] = [0.5, 0.1]  # slice write
    kf.P[:] = np.diag([1.0, 2.0, 3.0])  # whole write
    kf.P[0, 1] = kf.P[1, 0] = 0.25  # element writes
    x = np.array([2.0, 0.5, 0.1])
    P = np.array([[1.0, 0.25, 0.0], [0.25, 2.0, 0.0], [0.0, 0.0, 3.0]])
    kf.predict()
    F = paper_F(0.1)
    x, P = F @ x, F @ P @ F.T
    np.testing.assert_allclose(kf.x, x, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(kf.P, P, rtol=1e-14, atol=1e-14)
    kf.x[2] = 0.3  # a write between predict and update
    x[2] = 0.3
    kf.P[2, 2] += 1.0
    P[2, 2] += 1.0
    h = np.array([0.0, 1.0, G_MPS2])
    assert kf.update_row(h, 3.0, 0.5)
    x, P, _, _, _ = plain_update(x, P, h, 3.0, 0.5, math.inf)
    np.testing.assert_allclose(kf.x, x, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(kf.P, P, rtol=1e-14, atol=1e-14)
    kf.P[:] = np.eye(3)  # reset-style writes
    kf.x[:] = 0.0
    assert kf.update_state(1, 1.0, 1.0)
    np.testing.assert_allclose(kf.x, [0.0, 0.5, 0.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(kf.P, np.diag([1.0, 0.5, 1.0]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(kf.K, [0.0, 0.5, 0.0], rtol=0, atol=1e-15)


def test_r_holds_variances_and_a_full_covariance_cannot_be_written_into_it() -> None:
    """``R`` is the vector of the rows' noise variances: the joint update with ``diag(R)``; a full
    (correlated) ``R`` is refused by its shape instead of silently losing its off-diagonal terms."""
    rng = np.random.default_rng(7)
    kf = KalmanFilter(3, 2)
    kf.H[:] = rng.normal(size=(2, 3))
    x = rng.normal(size=3)
    P = random_spd(rng, 3, 0.5)
    kf.x[:] = x
    kf.P[:] = P
    r = np.array([0.3, 2.0])
    kf.R[:] = r
    z = rng.normal(size=2)
    kf.update(z)
    S = kf.H @ P @ kf.H.T + np.diag(r)  # S = H P H^T + R
    K = P @ kf.H.T @ np.linalg.inv(S)  # K = P H^T S^-1, the joint update
    np.testing.assert_allclose(kf.x, x + K @ (z - kf.H @ x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(kf.P, P - K @ kf.H @ P, rtol=0, atol=1e-12)
    assert kf.R.shape == (2,)
    with pytest.raises(ValueError):
        kf.R[:] = np.array([[0.3, 0.1], [0.1, 2.0]])


@pytest.mark.parametrize("name", ["x", "P", "F", "Q", "H", "R", "y", "S", "K"])
def test_assigning_an_array_copies_it_in_and_a_wrong_shape_is_refused(name: str) -> None:
    """filterpy style ``kf.R = ...`` must neither rebind (the steps hold views of the arrays) nor accept a
    shape the steps would read wrongly (a full R read as a vector)."""
    rng = np.random.default_rng(11)
    kf = KalmanFilter(3, 2)
    before = getattr(kf, name)
    value = rng.normal(size=before.shape)
    setattr(kf, name, value)
    assert getattr(kf, name) is before  # the same array, its content replaced
    np.testing.assert_array_equal(before, value)
    wrong = np.ones((*before.shape, 2))
    with pytest.raises(ValueError, match=f"KalmanFilter.{name} has shape"):
        setattr(kf, name, wrong)
    np.testing.assert_array_equal(before, value)  # a refused assignment changes nothing


def test_rebinding_h_keeps_the_joint_update_right() -> None:
    rng = np.random.default_rng(12)
    kf, ref = KalmanFilter(3, 2), KalmanFilter(3, 2)
    H = rng.normal(size=(2, 3))
    kf.H = H  # assigned whole: copied into the array the update's row views look at
    ref.H[:] = H
    z = rng.normal(size=2)
    kf.update(z)
    ref.update(z)
    np.testing.assert_array_equal(kf.x, ref.x)
    np.testing.assert_array_equal(kf.P, ref.P)


def test_the_flat_views_are_the_arrays_own_numbers() -> None:
    """xm, Pm, Fm, Qm, ym, Sm read and write the same 8 bytes as the arrays, through steps, in-place writes
    and whole-array assignment; an array that is not C-contiguous cannot be viewed flat."""
    rng = np.random.default_rng(5)
    n = 4
    kf = KalmanFilter(n, 2)
    kf.P = random_spd(rng, n, 0.5)
    kf.x[:] = rng.normal(size=n)
    kf.Fm[0 * n + 1] = 0.01  # F[0, 1] = dt, as DefaultModel.fill writes it
    kf.Qm[2 * n + 2] = 1e-4
    assert kf.F[0, 1] == 0.01 and kf.Q[2, 2] == 1e-4
    kf.F = np.eye(n) + 0.02 * rng.normal(size=(n, n))  # copied in: the views stay the filter's
    for _ in range(20):
        kf.predict()
        kf.update_row(rng.normal(size=n), float(rng.normal()), 0.5, 1)
        kf.update_state(2, float(rng.normal()), 0.3, 0)
        assert list(kf.xm) == kf.x.tolist()
        assert list(kf.Pm) == kf.P.reshape(-1).tolist()
        assert list(kf.Fm) == kf.F.reshape(-1).tolist()
        assert (list(kf.ym), list(kf.Sm)) == (kf.y.tolist(), kf.S.tolist())
    kf.xm[3] = 2.5
    kf.Pm[3 * n + 3] = 7.0
    assert kf.x[3] == 2.5 and kf.P[3, 3] == 7.0
    with pytest.raises(ValueError, match="C-contiguous"):
        _floats(np.eye(n)[:, 1])

