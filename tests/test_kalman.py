"""kalman: the hand-written KF against an independent textbook implementation, and the paper's matrices."""

from __future__ import annotations

import numpy as np
import pytest

from slope_daemon.kalman import G_MPS2, KalmanFilter, paper_F, paper_H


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
        R = np.diag(rng.uniform(0.01, 1e4, 2))  # diagonal, as R(k) of the paper
        kf.R[:] = R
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
