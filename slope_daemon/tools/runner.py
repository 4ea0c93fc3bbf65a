"""The one way the offline tools run a set of independent jobs: in this process, on N local worker
processes, or on a Dask distributed cluster.

:func:`run_map` returns the results in the order of the jobs and calls ``on_done`` as each one finishes
(in the order they finish), which is where a progress display ticks. A job that raises propagates its
exception, unless ``on_crash`` turns it into a result (``batch``: a worker process that died is that
job's error line, not the end of the run). A local worker that dies breaks its whole pool, and every job
not finished then fails with it; so the jobs that had not started go to a new pool, and those that had
started are run again each alone, where only the one that kills its worker fails. Ctrl-C cancels the
jobs not started and returns at once.

Dask (``scheduler``: the address of a running ``dask scheduler``, e.g. ``tcp://10.0.0.5:8786``) is imported
only then: the optional extra ``slope-daemon[cluster]``. The job function and its arguments are pickled
to the workers, which need this package installed and the files the jobs name at the same paths.
"""

from __future__ import annotations

import importlib
import multiprocessing
import re
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Generic, TypeVar

from slope_daemon.errors import UsageError
from slope_daemon.tools.progress import PLAIN_EVERY_S, Progress

T = TypeVar("T")
R = TypeVar("R")
CLUSTER_EXTRA = "pip install 'slope-daemon[cluster]'"
CONNECT_TIMEOUT_S = 30.0
_ADDRESS = re.compile(r"([a-z]+://)?[A-Za-z0-9._-]{1,253}:[0-9]{1,5}|\[[0-9A-Fa-f:.]+\]:[0-9]{1,5}")


def check_scheduler(address: str) -> str:
    """``address`` if it has the form of a Dask scheduler's (``[tcp://]host:port``), else a UsageError: a
    mistyped one is refused at once, not after the connection timeout."""
    host = address.split("://", 1)[-1]
    if not _ADDRESS.fullmatch(address) and not _ADDRESS.fullmatch(host):
        raise UsageError(f"--scheduler: {address!r} is not a scheduler address ([tcp://]host:port, e.g. "
                         "tcp://10.0.0.5:8786)")
    return address


def run_map(fn: Callable[[T], R], jobs: Sequence[T], workers: int = 1, *, scheduler: str | None = None,
            on_done: Callable[[int, R], None] | None = None,
            on_crash: Callable[[T, BaseException], R] | None = None) -> list[R]:
    """``[fn(j) for j in jobs]`` on ``workers`` processes (1: in this process) or on the Dask cluster at
    ``scheduler``."""
    if workers < 1:
        raise UsageError(f"--jobs: expected at least 1 worker process, got {workers}")
    collect = _Collect(jobs, on_done, on_crash)
    if scheduler is not None:
        check_scheduler(scheduler)
        return _dask_map(fn, jobs, scheduler, collect)
    finish = collect.finish
    if workers == 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            finish(i, lambda job=job: fn(job))  # type: ignore[misc]
        return collect.results()
    pending = list(range(len(jobs)))
    while pending:
        broken, started = _pool_run(fn, jobs, pending, workers, collect)
        for i in [i for i in broken if i in started]:  # each alone: only a job that kills its worker fails
            for j in _pool_run(fn, jobs, [i], 1, collect)[0]:
                finish(j, _raiser(BrokenProcessPool(f"a worker process died running job {j}")))
        pending = [i for i in broken if i not in started]
        if pending and not started:  # broken before any job started (workers that cannot start): no retry
            for i in pending:
                finish(i, _raiser(BrokenProcessPool("the worker processes could not start")))
            pending = []
    return collect.results()


_STARTED: Any = None  # in a worker process: the queue it reports the jobs it starts on


def _init_worker(started: Any) -> None:
    global _STARTED
    _STARTED = started


def _tracked(fn: Callable[[T], R], i: int, job: T) -> R:
    _STARTED.put(i)
    return fn(job)


def _raiser(exc: BaseException) -> Callable[[], Any]:
    def get() -> Any:
        raise exc
    return get


def _pool_run(fn: Callable[[T], R], jobs: Sequence[T], todo: list[int], workers: int,
              collect: _Collect[T, R]) -> tuple[list[int], set[int]]:
    """``jobs[todo]`` on a pool of ``workers`` processes (no idle ones forked), each finished one handed to
    ``collect``. Returns the jobs not finished because the pool broke (a worker died), and which jobs had
    started."""
    started = multiprocessing.get_context().SimpleQueue()
    pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), initializer=_init_worker,
                               initargs=(started,))
    broken: list[int] = []
    try:
        futures: dict[Future[R], int] = {pool.submit(_tracked, fn, i, jobs[i]): i for i in todo}
        for fut in as_completed(futures):
            if isinstance(fut.exception(), BrokenProcessPool):
                broken.append(futures[fut])
            else:
                collect.finish(futures[fut], fut.result)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    ran = set()
    while not started.empty():
        ran.add(started.get())
    started.close()
    return sorted(broken), ran


class _Collect(Generic[T, R]):
    """The results by job index as they finish; ``on_crash`` for a job that raised, then ``on_done``."""

    def __init__(self, jobs: Sequence[T], on_done: Callable[[int, R], None] | None,
                 on_crash: Callable[[T, BaseException], R] | None) -> None:
        self.jobs, self.on_done, self.on_crash = jobs, on_done, on_crash
        self.done: dict[int, R] = {}

    def finish(self, i: int, get: Callable[[], R]) -> None:
        try:
            r = get()
        except Exception as exc:
            if self.on_crash is None:
                raise
            r = self.on_crash(self.jobs[i], exc)
        self.done[i] = r
        if self.on_done is not None:
            self.on_done(i, r)

    def results(self) -> list[R]:
        return [self.done[i] for i in range(len(self.jobs))]


def _dask_map(fn: Callable[[T], R], jobs: Sequence[T], scheduler: str, collect: _Collect[T, R]) -> list[R]:
    try:  # typed as Any: the extra may be absent where mypy runs, and distributed is not fully typed
        distributed: Any = importlib.import_module("distributed")
    except ImportError as exc:
        raise UsageError(f"--scheduler: Dask distributed is not installed ({CLUSTER_EXTRA})") from exc
    try:
        client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise UsageError(f"--scheduler: cannot reach a Dask scheduler at {scheduler!r}: "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from exc
    futures: list[Any] = []
    try:
        futures = client.map(fn, list(jobs), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in distributed.as_completed(futures, loop=client.loop):
            collect.finish(index[fut.key], fut.result)
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        client.close()
    return collect.results()


def progress_map(label: str, fn: Callable[[T], R], jobs: Sequence[T], workers: int = 1,
                 frames_of: Callable[[R], int] | None = None,
                 plain_every_s: float = PLAIN_EVERY_S) -> list[R]:
    """:func:`run_map` with a :class:`.progress.Progress` on stderr (``benchmark``, ``tune``)."""
    with Progress(label, len(jobs), plain_every_s=plain_every_s) as bar:
        return run_map(fn, jobs, workers,
                       on_done=lambda _i, r: bar.advance(frames=frames_of(r) if frames_of else 0))
