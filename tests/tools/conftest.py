"""Fixtures of the offline tools' tests: a real Dask cluster on the loopback (runner, batch)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """The address of a real Dask scheduler with 2 in-process workers on 127.0.0.1 (skipped, saying why,
    only where dask distributed is not installed)."""
    distributed = pytest.importorskip("distributed", reason="dask distributed is not installed (the "
                                      "'cluster' extra: pip install 'slope-daemon[cluster]')")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as c:
        yield str(c.scheduler_address)
