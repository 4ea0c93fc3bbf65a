"""Road-slope estimators behind one API: the paper's filter (``paper``, ``paper-fixed``) and our ``default``.

Pure: no I/O, no clock, no logging. Time comes in with every sample (the frames' timestamps, seconds).

Data flow (each profile in its own module, both built from the same parts)::

    samples -> prefilter (low-pass / pitch model) -> kalman (predict, update) + adaptive (R, manoeuvres)
            -> estimator (status, sigma, clamps) -> Estimate

* :mod:`._estimator_base`: the :class:`Estimator` base class (the API the pipeline uses), input limits,
  output clamps, :func:`finite_or`;
* :mod:`._paper_estimator`: :class:`PaperEstimator`, ``paper`` / ``paper-fixed`` (Guan et al. 2024);
* :mod:`._default_estimator`: :class:`DefaultEstimator`, ``default``;
* here: :func:`make_estimator`, the profile by name; every public name above is re-exported.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._default_estimator import (
    A_STILL_MPS2,
    ACCEL_STALE_S,
    BACK_RESET_S,
    GAP_S,
    SPEED_STALE_S,
    STANDSTILL_S,
    V_ZERO_MPS,
    DefaultEstimator,
)
from ._estimator_base import (
    ACCEL_LIMIT_MPS2,
    SIGMA_LIMIT_RAD,
    SLOPE_LIMIT_RAD,
    SPEED_LIMIT_MPS,
    Estimator,
    finite_or,
)
from ._paper_estimator import R1, R3_GAIN, PaperEstimator

if TYPE_CHECKING:
    from .config import CalibrationConfig, FilterConfig

__all__ = [
    "ACCEL_LIMIT_MPS2",
    "ACCEL_STALE_S",
    "A_STILL_MPS2",
    "BACK_RESET_S",
    "GAP_S",
    "R1",
    "R3_GAIN",
    "SIGMA_LIMIT_RAD",
    "SLOPE_LIMIT_RAD",
    "SPEED_LIMIT_MPS",
    "SPEED_STALE_S",
    "STANDSTILL_S",
    "V_ZERO_MPS",
    "DefaultEstimator",
    "Estimator",
    "PaperEstimator",
    "finite_or",
    "make_estimator",
]



def make_estimator(cfg: FilterConfig, cal: CalibrationConfig) -> Estimator:
    """The estimator of ``cfg.profile`` (``paper``, ``paper-fixed`` or ``default``)."""
    if cfg.profile == "paper":
        return PaperEstimator(cfg, adaptive=True)
    if cfg.profile == "paper-fixed":
        return PaperEstimator(cfg, adaptive=False)
    if cfg.profile == "default":
        return DefaultEstimator(cfg, cal)
    raise ValueError(f"unknown estimator profile {cfg.profile!r}")
