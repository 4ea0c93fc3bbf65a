"""A small linear Kalman filter (hand-written numpy) and the paper's 3-state slope model.

Names follow the textbook/filterpy convention: state ``x``, covariance ``P``, transition ``F``, process noise
``Q``, measurement matrix ``H``, measurement noise ``R``, gain ``K``, innovation ``y`` and its variance ``S``.

Hot-path discipline: every array is allocated once in ``__init__`` and the steps write into it with ``out=``.
The measurement noise is diagonal in every model here, so :meth:`KalmanFilter.update` processes the
measurement rows one at a time (sequential scalar updates): the innovation variance is a scalar, the gain is a
division, and no matrix is ever inverted. For a diagonal ``R`` this is algebraically identical to the joint
update ``K = P H^T (H P H^T + R)^-1``.

The paper's model (Guan et al. 2024, eq. 3-4): ``x = [v, a_senx, i]`` (speed m/s, accelerometer reading m/s^2,
slope rad), ``z = [v, a_senx]``::

    A = [[1, T, -g*T],        v(k)      = v(k-1) + (a_senx(k-1) - g*i(k-1)) * T
         [0, 1,  0  ],        a_senx(k) = a_senx(k-1)
         [0, 0,  1  ]]        i(k)      = i(k-1)
    H = [[1, 0, 0],
         [0, 1, 0]]
"""

from __future__ import annotations

import math
from operator import mul

import numpy as np
from numpy.typing import NDArray

G_MPS2 = 9.80665  # standard gravity, m/s^2

FloatArray = NDArray[np.float64]


def paper_F(T_s: float, g_mps2: float = G_MPS2) -> FloatArray:
    """The paper's transition matrix ``A`` (eq. 4) for the period ``T_s``."""
    return np.array([[1.0, T_s, -g_mps2 * T_s], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def paper_H() -> FloatArray:
    """The paper's measurement matrix ``H`` (eq. 4): speed and accelerometer are measured directly."""
    return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


class KalmanFilter:
    """Linear KF ``x' = F x + w, w ~ N(0, Q)``; ``z = H x + v, v ~ N(0, R)`` with diagonal ``R``.

    Set ``F``, ``Q``, ``H``, ``R`` by writing into the arrays (``kf.F[0, 1] = dt``, ``kf.R[0, 0] = r``), not
    by rebinding them. :meth:`update_row` is the building block; it also serves models whose measurement rows
    arrive at different times.
    """

    def __init__(self, dim_x: int, dim_z: int) -> None:
        self.dim_x = dim_x
        self.dim_z = dim_z
        self.x: FloatArray = np.zeros(dim_x)  # state estimate
        self.P: FloatArray = np.eye(dim_x)  # state covariance
        self.F: FloatArray = np.eye(dim_x)  # state transition
        self.Q: FloatArray = np.eye(dim_x)  # process noise covariance
        self.H: FloatArray = np.zeros((dim_z, dim_x))  # measurement matrix
        self.R: FloatArray = np.eye(dim_z)  # measurement noise covariance (diagonal)
        self.K: FloatArray = np.zeros(dim_x)  # gain of the last scalar update
        self.y: FloatArray = np.zeros(dim_z)  # innovations of the last update, one per row
        self.S: FloatArray = np.zeros(dim_z)  # innovation variances of the last update, one per row
        # scratch, preallocated
        self._FP: FloatArray = np.empty((dim_x, dim_x))
        self._x: FloatArray = np.empty(dim_x)
        self._PHt: FloatArray = np.empty(dim_x)
        self._Ky: FloatArray = np.empty(dim_x)
        self._KPHt: FloatArray = np.empty((dim_x, dim_x))
        self._Kcol = self.K.reshape(dim_x, 1)  # views for the outer product K (P H^T)^T
        self._PHtrow = self._PHt.reshape(1, dim_x)

    def predict(self) -> None:
        """Time update: ``x = F x``, ``P = F P F^T + Q``."""
        np.dot(self.F, self.x, out=self._x)  # x = F x
        np.copyto(self.x, self._x)
        np.dot(self.F, self.P, out=self._FP)  # F P
        np.dot(self._FP, self.F.T, out=self.P)  # P = F P F^T
        self.P += self.Q  # P = F P F^T + Q

    def update(self, z: FloatArray) -> None:
        """Measurement update with all rows of ``H``, one scalar row at a time (``R`` must be diagonal)."""
        for j in range(self.dim_z):
            self.update_row(self.H[j], float(z[j]), float(self.R[j, j]), j)

    def update_row(self, h: FloatArray, z: float, r: float, j: int = 0, gate: float = math.inf) -> bool:
        """Scalar update with one measurement row ``h`` (shape (dim_x,)) and noise variance ``r``.

        Stores the innovation and its variance in ``y[j]``, ``S[j]``. When ``y^2 / S > gate`` (chi-square
        gating, 1 degree of freedom) the measurement is rejected: nothing changes and False is returned.
        """
        np.dot(self.P, h, out=self._PHt)  # P H^T
        hl = h.tolist()  # the two inner products in Python floats: cheaper than numpy on 3 elements
        S = sum(map(mul, hl, self._PHt.tolist())) + r  # S = H P H^T + R
        y = z - sum(map(mul, hl, self.x.tolist()))  # y = z - H x
        self.y[j] = y
        self.S[j] = S
        if not y * y <= gate * S:  # y^T S^-1 y > chi2 gate (or NaN)
            return False
        np.multiply(self._PHt, 1.0 / S, out=self.K)  # K = P H^T S^-1
        np.multiply(self.K, y, out=self._Ky)  # K y
        self.x += self._Ky  # x = x + K y
        np.multiply(self._Kcol, self._PHtrow, out=self._KPHt)  # K (P H^T)^T = K H P
        self.P -= self._KPHt  # P = (I - K H) P
        return True

    def update_state(self, i: int, z: float, r: float, j: int = 0, gate: float = math.inf) -> bool:
        """Scalar update of a direct measurement of state ``i`` (``h`` = unit row ``e_i``): no dot products.

        Same equations, storage in ``y[j]``/``S[j]`` and gating as :meth:`update_row`.
        """
        PHt = self.P[:, i]  # P H^T = column i of P
        S = PHt.item(i) + r  # S = H P H^T + R = P_ii + r
        y = z - self.x.item(i)  # y = z - H x
        self.y[j] = y
        self.S[j] = S
        if not y * y <= gate * S:  # y^T S^-1 y > chi2 gate (or NaN)
            return False
        np.multiply(PHt, 1.0 / S, out=self.K)  # K = P H^T S^-1
        np.copyto(self._PHt, PHt)  # P H^T, kept before P changes
        np.multiply(self.K, y, out=self._Ky)  # K y
        self.x += self._Ky  # x = x + K y
        np.multiply(self._Kcol, self._PHtrow, out=self._KPHt)  # K H P
        self.P -= self._KPHt  # P = (I - K H) P
        return True
