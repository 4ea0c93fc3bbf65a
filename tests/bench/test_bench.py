"""``slope-daemon bench`` in quick mode: every figure printed, numbers finite (timings are not asserted)."""

from __future__ import annotations

import math
import re

import pytest

from slope_daemon.bench import run as bench
from slope_daemon.bench.timing import percentile, summarize


@pytest.fixture(scope="module")
def report() -> str:
    return bench.run_bench(quick=True)


def _row(report: str, name: str) -> list[str]:
    rows = [ln for ln in report.splitlines() if ln.startswith(f"| {name} |")]
    assert len(rows) == 1, f"figure {name!r} printed {len(rows)} times"
    return [c.strip() for c in rows[0].strip("|").split("|")][1:]


@pytest.mark.parametrize("name", bench.TIMING_ROWS)
def test_timing_rows_have_finite_median_p99_p999_mean(report: str, name: str) -> None:
    cells = _row(report, name)
    for cell in cells[:4]:
        assert math.isfinite(float(cell)), (name, cell)
    assert int(cells[4]) > 0


@pytest.mark.parametrize("name", bench.VALUE_ROWS)
def test_value_rows_are_finite(report: str, name: str) -> None:
    value = float(_row(report, name)[0])
    assert math.isfinite(value) and value >= 0.0, (name, value)


def test_the_tables_print_exactly_the_listed_figures(report: str) -> None:
    """The tables hold the listed figures and nothing else (a row added without being listed fails)."""
    printed = [ln.strip("|").split("|")[0].strip() for ln in report.splitlines() if ln.startswith("| ")]
    figures = [name for name in printed if name not in ("figure (us)", "figure")]
    assert sorted(figures) == sorted(bench.TIMING_ROWS + bench.VALUE_ROWS)
    assert "not measured here" in report  # the flood on SocketCAN is said to be unmeasured, not given a 0


def test_environment_and_targets_printed(report: str) -> None:
    for word in ("CPU:", "Python 3", "numpy", "python-can", "cantools", "BLAS env:", "load average",
                 "Numpy floor"):
        assert word in report
    verdicts = re.findall(r"\| (meets|misses) \|", report)
    assert len(verdicts) >= 8


def test_percentiles_nearest_rank() -> None:
    s = list(range(1, 1001))
    assert percentile(s, 50) == 500
    assert percentile(s, 99) == 990
    assert percentile(s, 99.9) == 999
    t = summarize([3000, 1000, 2000])
    assert (t.n, t.median_us, t.mean_us) == (3, 2.0, 2.0)
    assert math.isnan(percentile([], 50))
