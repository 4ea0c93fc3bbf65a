"""A small linear Kalman filter (hand-written numpy) and the paper's 3-state slope model.

Names follow the textbook/filterpy convention: state ``x``, covariance ``P``, transition ``F``, process noise
``Q``, measurement matrix ``H``, measurement noise ``R``, gain ``K``, innovation ``y`` and its variance ``S``.

Hot-path discipline: every array is allocated once in ``__init__`` and the steps write into it (``out``
arguments, no temporaries, no views made per call), with as few numpy calls as the equations allow, since a
numpy call on 3-4 elements costs its dispatch, not its arithmetic. The measurement noise is diagonal in every
model here (independent sensors), so ``R`` is stored as the vector of its variances (``R[j]`` = variance of
row ``j``; a full matrix cannot be written into it: numpy refuses the shape) and :meth:`KalmanFilter.update`
processes the measurement rows one at a time (sequential scalar updates): the innovation variance is a
scalar, the gain is a division, and no matrix is ever inverted. For a diagonal ``R`` this is algebraically
identical to the joint update ``K = P H^T (H P H^T + R)^-1``.

Storage: ``x`` and ``P`` are the rows of one ``(dim_x + 1, dim_x)`` array ``[x^T ; P]`` (``x`` is row 0,
``P`` the rows below). One matrix-vector product with it gives ``H x`` and ``P H^T`` together, one product
with ``F^T`` gives ``(F x)^T`` and ``P F^T`` together, and one rank-1 subtraction applies both ``x = x + K y``
and ``P = (I - K H) P``. ``x`` and ``P`` stay ordinary ndarrays (views into that array): read them and write
into them (``kf.x[0] = v``, ``kf.P[:] = P0``) as before, but do not rebind them.

Single numbers go through flat memoryviews of the same memory (``xm``, ``Pm``, ``Fm``, ``Qm``, ``ym``,
``Sm``; ``Pm[i * dim_x + j]`` is ``P[i, j]``): a float read or written through one is the same 8 bytes as
``P.item(i, j)`` or ``P[i, j] = v``, at a third of the cost (the index is not parsed into a numpy index).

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

import numpy as np
from numpy.typing import NDArray

from slope_daemon.units import G_MPS2

FloatArray = NDArray[np.float64]
# the arrays that steps and views use: assigned by copying into them (a rebinding would leave the steps'
# views and the flat memoryviews on the old array)
_ARRAYS = frozenset(("x", "P", "F", "Q", "H", "R", "y", "S", "K"))


def paper_F(T_s: float, g_mps2: float = G_MPS2) -> FloatArray:
    """The paper's transition matrix ``A`` (eq. 4) for the period ``T_s``."""
    return np.array([[1.0, T_s, -g_mps2 * T_s], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def paper_H() -> FloatArray:
    """The paper's measurement matrix ``H`` (eq. 4): speed and accelerometer are measured directly."""
    return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _floats(a: FloatArray) -> memoryview[float]:
    """A flat memoryview of ``a``'s own memory (C-contiguous: never a copy), one float per item."""
    if not a.flags.c_contiguous:
        raise ValueError("a flat view needs a C-contiguous array")
    return memoryview(a.data).cast("B").cast("d")


class KalmanFilter:
    """Linear KF ``x' = F x + w, w ~ N(0, Q)``; ``z = H x + v, v ~ N(0, diag(R))``.

    ``R`` is the vector of the measurement noise variances (shape ``(dim_z,)``): independent measurement
    rows. ``x``, ``P``, ``F``, ``Q``, ``H``, ``R`` are preallocated: write into them (``kf.F[0, 1] = dt``,
    ``kf.R[0] = r``) or assign a whole array (``kf.F = F``), which is copied in after a shape check, so
    the views the steps use stay valid and a full ``R`` matrix is refused instead of read wrongly.
    :meth:`update_row` is the building block; it also serves models whose measurement rows arrive at
    different times.
    """

    def __init__(self, dim_x: int, dim_z: int) -> None:
        n = dim_x
        self.dim_x = dim_x
        self.dim_z = dim_z
        self._xP: FloatArray = np.zeros((n + 1, n))  # [x^T ; P], updated as one array
        self.x: FloatArray = self._xP[0]  # state estimate (view: row 0)
        self.P: FloatArray = self._xP[1:]  # state covariance (view: rows 1..n)
        self.P[:] = np.eye(n)
        self.F: FloatArray = np.eye(n)  # state transition
        self.Q: FloatArray = np.eye(n)  # process noise covariance
        self.H: FloatArray = np.zeros((dim_z, n))  # measurement matrix
        self.R: FloatArray = np.ones(dim_z)  # measurement noise variances: R = diag(self.R)
        self._Kx: FloatArray = np.zeros(n + 1)  # [-y S^-1 ; K]: the coefficients of the rank-1 update
        self.K: FloatArray = self._Kx[1:]  # gain of the last scalar update (view)
        self.y: FloatArray = np.zeros(dim_z)  # innovations of the last update, one per row
        self.S: FloatArray = np.zeros(dim_z)  # innovation variances of the last update, one per row
        # scratch and views, made once: the steps create no arrays
        self._Ft: FloatArray = self.F.T  # F^T (a view: stays valid as F is written in place)
        self._xPFt: FloatArray = np.empty((n + 1, n))  # [(F x)^T ; P F^T]
        self._Fx: FloatArray = self._xPFt[0]
        self._PFt: FloatArray = self._xPFt[1:]
        self._HxPHt: FloatArray = np.empty(n + 1)  # [H x ; P H^T], then [-y ; P H^T]
        self._PHt: FloatArray = self._HxPHt[1:]
        self._HP: FloatArray = self._PHt.reshape(1, n)  # H P = (P H^T)^T as a row (P is symmetric)
        self._Kcol: FloatArray = self._Kx.reshape(n + 1, 1)
        self._KHP: FloatArray = np.empty((n + 1, n))  # [-y S^-1 H P ; K H P]
        self._Hrows: list[FloatArray] = list(self.H)  # row views of H, for update()
        self._xPcol: list[FloatArray] = [self._xP[:, i] for i in range(n)]  # [x_i ; P e_i] per state i
        self._Prow: list[FloatArray] = [self._xP[i + 1 : i + 2] for i in range(n)]  # e_i^T P, shape (1, n)
        # flat memoryviews of the same memory, for single numbers (module docstring)
        self._xPm = _floats(self._xP)  # [x ; P] row-major: x_i at i, P_ij at (i + 1) n + j
        self.xm = self._xPm[:n]  # x_i
        self.Pm = self._xPm[n:]  # P_ij at i n + j
        self.Fm = _floats(self.F)  # F_ij at i n + j
        self.Qm = _floats(self.Q)  # Q_ij at i n + j
        self.ym = _floats(self.y)
        self.Sm = _floats(self.S)
        self._HxPHtm = _floats(self._HxPHt)
        self._Kxm = _floats(self._Kx)

    def __setattr__(self, name: str, value: object) -> None:
        if name in _ARRAYS and name in self.__dict__:
            target: FloatArray = self.__dict__[name]
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape != target.shape:
                what = " (the vector of the rows' variances)" if name == "R" else ""
                raise ValueError(f"KalmanFilter.{name} has shape {target.shape}{what}, not {arr.shape}")
            np.copyto(target, arr)
            return
        object.__setattr__(self, name, value)

    def predict(self) -> None:
        """Time update: ``x = F x``, ``P = F P F^T + Q``."""
        self._xP.dot(self._Ft, out=self._xPFt)  # [x^T ; P] F^T = [(F x)^T ; P F^T]
        self.F.dot(self._PFt, out=self.P)  # P = F P F^T
        np.add(self.P, self.Q, self.P)  # P = F P F^T + Q
        self.x[...] = self._Fx  # x = F x

    def update(self, z: FloatArray) -> None:
        """Measurement update with all rows of ``H`` and noise ``diag(R)``, one scalar row at a time."""
        R = self.R
        for j in range(self.dim_z):
            self.update_row(self._Hrows[j], float(z[j]), R.item(j), j)

    def update_row(self, h: FloatArray, z: float, r: float, j: int = 0, gate: float = math.inf) -> bool:
        """Scalar update with one measurement row ``h`` (shape (dim_x,)) and noise variance ``r``.

        Stores the innovation and its variance in ``y[j]``, ``S[j]``. When ``y^2 / S > gate`` (chi-square
        gating, 1 degree of freedom) the measurement is rejected: nothing changes and False is returned.
        """
        xP = self._xP
        HxPHt = self._HxPHt
        xP.dot(h, out=HxPHt)  # [x^T ; P] H^T = [H x ; P H^T]
        S = float(h.dot(self._PHt)) + r  # S = H P H^T + R
        HxPHtm = self._HxPHtm
        y = z - HxPHtm[0]  # y = z - H x
        self.ym[j] = y
        self.Sm[j] = S
        if not y * y <= gate * S:  # y^T S^-1 y > chi2 gate (or NaN)
            return False
        HxPHtm[0] = -y  # [-y ; P H^T]
        np.multiply(HxPHt, 1.0 / S, self._Kx)  # [-y S^-1 ; K = P H^T S^-1]
        self._Kcol.dot(self._HP, out=self._KHP)  # [-y S^-1 H P ; K H P]
        np.subtract(xP, self._KHP, xP)  # x = x + K y; P = (I - K H) P
        return True

    def update_state(self, i: int, z: float, r: float, j: int = 0, gate: float = math.inf) -> bool:
        """Scalar update of a direct measurement of state ``i`` (``h`` = unit row ``e_i``): no dot products.

        Same equations, storage in ``y[j]``/``S[j]`` and gating as :meth:`update_row`.
        """
        xP = self._xP
        xPm = self._xPm
        S = xPm[(i + 1) * self.dim_x + i] + r  # S = H P H^T + R = P_ii + r
        y = z - xPm[i]  # y = z - H x = z - x_i
        self.ym[j] = y
        self.Sm[j] = S
        if not y * y <= gate * S:  # y^T S^-1 y > chi2 gate (or NaN)
            return False
        S_inv = 1.0 / S  # S^-1
        np.multiply(self._xPcol[i], S_inv, self._Kx)  # [x_i S^-1 ; K = P H^T S^-1] (P H^T = column i of P)
        self._Kxm[0] = -y * S_inv  # [-y S^-1 ; K]
        self._Kcol.dot(self._Prow[i], out=self._KHP)  # [-y S^-1 H P ; K H P] (H P = row i of P)
        np.subtract(xP, self._KHP, xP)  # x = x + K y; P = (I - K H) P
        return True
