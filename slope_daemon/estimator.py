"""Road-slope estimators behind one API: the paper's filter (``paper``, ``paper-fixed``) and our ``default``.

Pure: no I/O, no clock, no logging. Time comes in with every sample (the frames' timestamps, seconds).

Data flow (each profile in its own module, both built from the same parts)::

    samples -> prefilter (low-pass / pitch model) -> kalman (predict, update) + adaptive (R, manoeuvres)
            -> estimator (status, sigma, clamps) -> Estimate

* :mod:`._estimator_base`: the :class:`Estimator` interface (the one API the pipeline uses, a Protocol),
  input limits, output clamps, :func:`finite_or`;
* :mod:`._default_model`: :class:`DefaultModel`, the ``default`` model (``F``, ``Q``, ``H``, constants) shared
  by :class:`DefaultEstimator` and the RTS smoother :mod:`.smooth`;
* :mod:`._paper_estimator`: :class:`PaperEstimator`, ``paper`` / ``paper-fixed`` (Guan et al. 2024);
* :mod:`._default_estimator`: :class:`DefaultEstimator`, ``default``;
* here: :func:`make_estimator`, the profile by name, and the classes above (the constants stay in their
  defining modules).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._default_estimator import DefaultEstimator
from ._default_model import DefaultModel
from ._estimator_base import Estimator
from ._paper_estimator import PaperEstimator

if TYPE_CHECKING:
    from .config import CalibrationConfig, FilterConfig

__all__ = ["DefaultEstimator", "DefaultModel", "Estimator", "PaperEstimator", "make_estimator"]


def make_estimator(cfg: FilterConfig, cal: CalibrationConfig) -> Estimator:
    """The estimator of ``cfg.profile`` (``paper``, ``paper-fixed`` or ``default``)."""
    if cfg.profile == "paper":
        return PaperEstimator(cfg, adaptive=True)
    if cfg.profile == "paper-fixed":
        return PaperEstimator(cfg, adaptive=False)
    if cfg.profile == "default":
        return DefaultEstimator(cfg, cal)
    raise ValueError(f"unknown estimator profile {cfg.profile!r}")
