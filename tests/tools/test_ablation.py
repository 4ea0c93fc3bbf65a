"""The ``default`` profile's feature switches (FilterConfig) and the ablation benchmark (ablation.py).

All on is the default and changes nothing; each switch, turned off, makes the metric its feature targets
measurably worse on a drive where the feature matters (seed 1, the car's own flat-calibration fit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from slope_daemon.config import CalibrationConfig, FilterConfig, load_config
from slope_daemon.errors import ConfigError, UsageError
from slope_daemon.pipeline.core import build_pipeline
from slope_daemon.sim import messages, simulate
from slope_daemon.tools.ablation import BASELINE, VARIANTS, Variant, run_ablation, variant_calibration
from slope_daemon.tools.evaluate import Metrics
from slope_daemon.tools.replay import estimates

SWITCHES = ("pitch_compensation", "dropout_handling", "bump_rejection", "standstill_mode",
            "grade_change_detector", "slope_rate_state", "vibration_noise")
SEED = 1
SimCalibration = Callable[[int], CalibrationConfig]  # the fixtures of conftest.py
VariantMetrics = Callable[..., Metrics]


@pytest.fixture(scope="module")
def cal(sim_calibration: SimCalibration) -> CalibrationConfig:
    return sim_calibration(SEED)


OFF_BY_DEFAULT = ("grade_change_detector", "slope_rate_state")  # they hurt on the real drives


def test_switches_default() -> None:
    cfg = FilterConfig()
    assert all(getattr(cfg, name) is (name not in OFF_BY_DEFAULT) for name in SWITCHES)
    assert load_config().filter == cfg
    assert {n for v in VARIANTS for n in v.switches} == set(SWITCHES)  # the ablation covers every switch


def test_switch_is_validated_as_a_bool() -> None:
    assert load_config(overrides={"filter": {"bump_rejection": False}}).filter.bump_rejection is False
    with pytest.raises(ConfigError, match="bump_rejection"):
        load_config(overrides={"filter": {"bump_rejection": 0}})


def _columns(cfg_filter: dict[str, object], cal: CalibrationConfig, scenario: str) -> list[np.ndarray]:
    cfg = dataclasses.replace(load_config(overrides={"filter": cfg_filter}), calibration=cal)
    rows = list(estimates(build_pipeline(cfg), messages(simulate(scenario, SEED).frames)))
    return [np.array([e.t for e in rows]), np.array([e.slope_rad for e in rows]),
            np.array([e.sigma_rad for e in rows]), np.array([int(e.status) for e in rows]),
            np.array([e.reason for e in rows])]


@pytest.mark.parametrize("scenario", ["garage-ramp", "urban-bumps"])
def test_the_defaults_set_explicitly_are_bit_for_bit(cal: CalibrationConfig, scenario: str) -> None:
    default = _columns({}, cal, scenario)
    explicit = _columns({name: name not in OFF_BY_DEFAULT for name in SWITCHES}, cal, scenario)
    for a, b in zip(default, explicit, strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)


# (switch, scenario, metric, default bound, switched-off bound), seed 1 after the retune on real drives:
# bump max 1.24 -> 1.89 deg, standstill error 0.018 -> 0.100, garage-ramp 0.21 -> 0.83 (max 1.11 -> 4.65),
# urban RMSE 0.19 -> 0.49. The measured vibration R no longer shows on the simulator (highway max 0.52 ->
# 0.56); it is pinned on the real RAV4 instead (test_realablation)
CASES = [
    ("bump_rejection", "urban-bumps", "max_abs_deg", 1.5, 1.7),
    ("standstill_mode", "standstill-slope", "standstill_err_deg", 0.05, 0.08),
    ("dropout_handling", "garage-ramp", "rmse_deg", 0.3, 0.7),
    ("dropout_handling", "garage-ramp", "max_abs_deg", 1.5, 4.0),
    ("pitch_compensation", "urban-bumps", "rmse_deg", 0.25, 0.4),
]


@pytest.mark.parametrize(("switch", "scenario", "metric", "on_max", "off_min"), CASES)
def test_switching_a_feature_off_makes_its_target_worse(cal: CalibrationConfig,
                                                        variant_metrics: VariantMetrics, switch: str,
                                                        scenario: str, metric: str, on_max: float,
                                                        off_min: float) -> None:
    on = getattr(variant_metrics(scenario, SEED, (), cal), metric)  # shared by the switches of a scenario
    off = getattr(variant_metrics(scenario, SEED, ((switch, False),), cal), metric)
    assert on <= on_max
    assert off >= off_min


def test_the_grade_change_detector_still_speeds_up_a_simulated_step(cal: CalibrationConfig,
                                                                   variant_metrics: VariantMetrics) -> None:
    """Off by default (it trips on real, processed wheel speeds), it is kept as an option for what it does
    on the simulator's clean step: a shorter t90."""
    default = variant_metrics("grade-step", SEED, (), cal).t90_s
    on = variant_metrics("grade-step", SEED, (("grade_change_detector", True),), cal).t90_s
    assert on < 0.8 * default


def test_the_offset_matters_at_standstill(cal: CalibrationConfig, variant_metrics: VariantMetrics) -> None:
    no_offset = variant_calibration(Variant("x", calibration="no offset"), cal)
    assert no_offset is not None and no_offset.accel_offset_mps2 == 0.0
    assert no_offset.pitch_gain_rad_per_mps2 == cal.pitch_gain_rad_per_mps2
    assert variant_metrics("standstill-slope", SEED, (), no_offset).standstill_err_deg >= 0.3  # ~0.57 deg
    assert variant_calibration(Variant("x", calibration="none"), cal) is None


def test_run_ablation_table() -> None:
    variants = (BASELINE, Variant("no standstill mode", {"standstill_mode": False}))
    text = run_ablation(seeds=1, jobs=1, scenarios=("standstill-slope",), variants=variants)
    rows = [line for line in text.splitlines() if line.startswith("| no standstill mode |")]
    assert len(rows) == 2  # the RMSE/max table and the targeted-metrics table
    assert "- no standstill mode: worse: standstill-slope RMSE +" in text


@pytest.mark.parametrize(("seeds", "jobs"), [(0, 1), (-3, 2), (1, 0), (2, -1)])
def test_no_seeds_or_no_workers_is_a_usage_error_not_a_traceback(seeds: int, jobs: int) -> None:
    with pytest.raises(UsageError, match="--seeds" if seeds < 1 else "--jobs"):
        run_ablation(seeds=seeds, jobs=jobs, scenarios=("demo",))
