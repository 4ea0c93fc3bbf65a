"""records: the estimate's degree and percent views, and the CSV row against the properties it stands for."""

from __future__ import annotations

import math

import numpy as np

from slope_daemon.records import CSV_COLUMNS, Estimate, Status, csv_row


def reference_row(e: Estimate) -> str:
    """The row written out from the properties, one format each (what csv_row must equal)."""
    return ",".join([f"{e.t:.6f}", f"{e.slope_deg:.4f}", f"{e.grade_pct:.4f}", f"{e.sigma_deg:.4f}",
                     e.status.word, f"{e.speed_mps:.4f}", f"{e.accel_mps2:.4f}"])


def test_the_views_in_degrees_and_percent() -> None:
    e = Estimate(1.0, math.radians(5.0), math.radians(0.5), Status.VALID, 3.0, 0.1)
    assert (e.slope_deg, e.sigma_deg) == (math.degrees(e.slope_rad), math.degrees(e.sigma_rad))
    assert e.grade_pct == 100.0 * math.tan(math.radians(5.0)) and e.reason == ""
    assert [s.word for s in Status] == ["init", "valid", "degraded", "input_timeout", "fault"]


def test_the_csv_row_is_the_properties_formatted_for_any_values() -> None:
    rng = np.random.default_rng(3)
    odd = [math.nan, math.inf, -math.inf, -0.0, 0.0, 1e-300, -5e-5, 4.99995e-5, 1e17]
    for k in range(3000):
        t, slope, sigma, v, a = (float(x) for x in rng.normal(size=5) * 10.0 ** rng.uniform(-6, 6, 5))
        if k % 3 == 0:  # the edges: NaN before the first input, infinities, signed zeros, rounding ties
            t, slope, sigma, v, a = (odd[int(i)] for i in rng.integers(len(odd), size=5))
            slope = slope if math.isfinite(slope) or math.isnan(slope) else 0.5  # tan(inf) has no value
        e = Estimate(1.7e9 + t, slope, sigma, Status(k % 5), v, a, "why")
        row = csv_row(e)
        assert row == reference_row(e)
        assert len(row.split(",")) == len(CSV_COLUMNS)
