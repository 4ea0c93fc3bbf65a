"""runner: the same results in the jobs' order in this process, on worker processes and on a real Dask
cluster (a ``distributed.LocalCluster`` started here); a job's exception propagates or becomes a result;
a worker process that dies is its jobs' results, not the end of the run; a missing extra or an unreachable
scheduler is one line (exit 2)."""

from __future__ import annotations

import os
import sys

import pytest

from slope_daemon.errors import UsageError
from slope_daemon.tools.runner import progress_map, run_map


def _square(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


def _die(x: int) -> int:
    if x == 2:
        os._exit(3)  # a worker killed mid-job (the OOM killer, a segfault)
    return x


def test_in_process_and_on_workers_the_results_keep_the_jobs_order() -> None:
    jobs = list(range(7))
    seen: list[tuple[int, int]] = []
    assert run_map(_square, jobs, 1, on_done=lambda i, r: seen.append((i, r))) == [x * x for x in jobs]
    assert seen == [(i, i * i) for i in jobs]  # in process: in order
    seen.clear()
    assert run_map(_square, jobs, 2, on_done=lambda i, r: seen.append((i, r))) == [x * x for x in jobs]
    assert sorted(seen) == [(i, i * i) for i in jobs]  # each once, in the order they finished
    assert progress_map("t", _square, jobs, 2) == [x * x for x in jobs]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_job_raises_unless_on_crash_makes_it_a_result(workers: int) -> None:
    with pytest.raises(ValueError, match="negative: -1"):
        run_map(_square, [1, -1, 2], workers)
    got = run_map(_square, [1, -1, 2], workers, on_crash=lambda job, exc: -100 - job)
    assert got == [1, -99, 4]


def test_a_worker_process_that_dies_fails_only_its_own_job() -> None:
    """The pool breaks and every unfinished job with it; the others are run again (those that had started
    each alone), so only the job that kills its worker is a crash, however many were queued."""
    jobs = list(range(1, 21))
    got = run_map(_die, jobs, 2, on_crash=lambda job, exc: -job)
    assert got == [-2 if j == 2 else j for j in jobs]


def test_no_worker_is_a_usage_error() -> None:
    with pytest.raises(UsageError, match="--jobs: expected at least 1"):
        run_map(_square, [1], 0)


def test_without_the_cluster_extra_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(UsageError, match=r"--scheduler: Dask distributed is not installed \(pip install "
                                         r"'slope-daemon\[cluster\]'\)"):
        run_map(_square, [1], scheduler="tcp://127.0.0.1:1")


def test_on_a_dask_cluster_the_same_results(cluster: str) -> None:
    seen: list[int] = []
    assert run_map(_square, list(range(6)), scheduler=cluster, on_done=lambda i, r: seen.append(i)) == [
        x * x for x in range(6)]
    assert sorted(seen) == list(range(6))
    assert run_map(_square, [3, -2], scheduler=cluster, on_crash=lambda job, exc: 0) == [9, 0]
    with pytest.raises(ValueError, match="negative: -2"):
        run_map(_square, [3, -2], scheduler=cluster)


def test_an_unreachable_scheduler_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("distributed", reason="dask distributed is not installed (the 'cluster' extra)")
    monkeypatch.setattr("slope_daemon.tools.runner.CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(UsageError, match=r"--scheduler: cannot reach a Dask scheduler at 'tcp://127\.0\.0\.1:9'"):
        run_map(_square, [1], scheduler="tcp://127.0.0.1:9")
