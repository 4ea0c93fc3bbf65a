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
* :mod:`.plain`: :class:`PlainKalmanEstimator`, ``plain-kf``, a textbook 3-state filter kept as the
  real-drive benchmark's comparison baseline (not meant to be driven with);
* here: :func:`make_estimator`, the profile by name.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from slope_daemon.estimation.base import Estimator
from slope_daemon.estimation.default import DefaultEstimator
from slope_daemon.estimation.paper import PaperEstimator
from slope_daemon.estimation.plain import PlainKalmanEstimator

if TYPE_CHECKING:
    from slope_daemon.config import CalibrationConfig, FilterConfig


def make_estimator(cfg: FilterConfig, cal: CalibrationConfig, accel_period_s: float | None = None,
                   speed_period_s: float | None = None) -> Estimator:
    """The estimator of ``cfg.profile`` (``paper``, ``paper-fixed``, ``default`` or ``plain-kf``).
    ``accel_period_s``: the accelerometer's expected period (configured or from the DBC; None: not known),
    the paper's and ``default``'s starting point for their sample period until they have measured it;
    ``speed_period_s`` the same for the speed (``default``: when the speed is stale)."""
    if cfg.profile in ("paper", "paper-fixed"):
        return PaperEstimator(cfg, adaptive=cfg.profile == "paper", accel_period_s=accel_period_s)
    if cfg.profile == "default":
        return DefaultEstimator(cfg, cal, accel_period_s=accel_period_s, speed_period_s=speed_period_s)
    if cfg.profile == "plain-kf":
        return PlainKalmanEstimator()
    raise ValueError(f"unknown estimator profile {cfg.profile!r}")
