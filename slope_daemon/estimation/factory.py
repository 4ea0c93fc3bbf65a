"""Road-slope estimators behind one API: the paper's filter (``paper``, ``paper-fixed``) and our ``default``.

Pure: no I/O, no clock, no logging. Time comes in with every sample (the frames' timestamps, seconds).

Data flow (each profile in its own module, both built from the same parts)::

    samples -> prefilter (low-pass / pitch model) -> kalman (predict, update) + adaptive (R, manoeuvres)
            -> estimator (status, sigma, clamps) -> Estimate

* :mod:`.base`: the :class:`Estimator` interface (the one API the pipeline uses, a Protocol),
  input limits, output clamps, :func:`finite_or`;
* :mod:`.model`: :class:`DefaultModel`, the ``default`` model (``F``, ``Q``, ``H``, constants) shared
  by :class:`DefaultEstimator` and the RTS smoother :mod:`.smooth`;
* :mod:`.paper`: :class:`PaperEstimator`, ``paper`` / ``paper-fixed`` (Guan et al. 2024);
* :mod:`.default`: :class:`DefaultEstimator`, ``default``;
* here: :func:`make_estimator`, the profile by name, and the classes above (the constants stay in their
  defining modules).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from slope_daemon.estimation.base import Estimator
from slope_daemon.estimation.default import DefaultEstimator
from slope_daemon.estimation.model import DefaultModel
from slope_daemon.estimation.paper import PaperEstimator

if TYPE_CHECKING:
    from slope_daemon.config import CalibrationConfig, FilterConfig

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
