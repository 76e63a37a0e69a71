"""Where many independent jobs run: in this process, or on dask.distributed (a LocalCluster or a scheduler).

An engine maps a module-level function over argument tuples and yields ``(index, result)`` as results arrive,
in any order; the caller puts them back in order. Closing the iterator early (a cancel) cancels what has not
run yet. dask.distributed is imported only when a dask engine is opened, never when ``kinematics`` is imported.

- :class:`SerialEngine`: in this process, one job after the other, BLAS held to one thread (as on a worker).
- :class:`DaskEngine`: on a ``distributed.Client`` — a ``LocalCluster`` of worker processes started here
  (``workers``), or the scheduler of a cluster (``scheduler = "tcp://HOST:8786"``). Dask's nanny starts every
  worker with ``OMP/MKL/OPENBLAS_NUM_THREADS=1``, so a job computes the same bits wherever it runs. Every worker
  (those there at the start and those that join later) gets :class:`kinematics.dask_worker.WorkerSetup`: one BLAS
  thread and glibc's malloc keeping what is freed (the nanny sets ``MALLOC_TRIM_THRESHOLD_=65536``, which hands
  freed pages back at once and faults them in again for the next array). A result is released on the cluster
  as soon as it is here (a lost worker then takes nothing with it that must be computed again), the arguments
  many jobs share travel once (:meth:`DaskEngine.share`), and a cluster without a worker for
  ``no_worker_timeout_s`` ends the iteration with :class:`NoWorkers`, naming the scheduler and the jobs that came
  back.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

from .errors import CockpitError


class EngineError(CockpitError):
    """An engine that cannot be opened (a scheduler that does not answer, a bad worker count)."""


class NoWorkers(EngineError):
    """The cluster had no worker for longer than the engine waits; ``done`` jobs had come back."""

    def __init__(self, message: str, done: int, total: int):
        super().__init__(message)
        self.done, self.total = done, total


NO_WORKER_TIMEOUT_S = 60.0
"""How long [s] a dask engine waits for results while the cluster has no worker at all (default)."""
POLL_S = 0.1
"""How often [s] a dask engine looks for results and, while none comes, for workers."""


class Engine(Protocol):
    """Runs independent jobs; ``description`` goes into the result files (``engine``)."""

    description: dict

    def map_unordered(self, fn: Callable[..., Any], items: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        """``fn(*items[i])`` for every i, yielded as ``(i, result)`` when each is done."""
        ...

    def share(self, *objs: Any) -> tuple:
        """Handles of ``objs`` to put in many jobs' arguments (on a cluster: sent once, not with every job)."""
        ...


class SerialEngine:
    """Every job in this process, in order (tests, debugging, ``--workers 0``)."""

    def __init__(self) -> None:
        self.description = {"kind": "serial", "workers": 1}

    def map_unordered(self, fn: Callable[..., Any], items: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        from threadpoolctl import threadpool_limits

        for i, args in enumerate(items):
            with threadpool_limits(1):  # as on a dask worker: the same bits whatever runs the job
                out = fn(*args)
            yield i, out

    def share(self, *objs: Any) -> tuple:
        return objs


def _where(description: dict) -> str:
    return (f"the dask scheduler at {description['address']}" if description.get("address")
            else "the local dask cluster")


class DaskEngine:
    """Jobs on a dask.distributed client; cancelling the iterator cancels the jobs still queued."""

    def __init__(self, client: Any, description: dict, no_worker_timeout_s: float = NO_WORKER_TIMEOUT_S):
        self.client = client
        self.description = description
        self.no_worker_timeout_s = no_worker_timeout_s
        self.seen: set[str] = set()
        """Every worker address seen while jobs ran (``description["workers"]`` counts them)."""

    def workers(self) -> int:
        """The workers the scheduler has now (remembered in :attr:`seen`; ``description["workers"]``: how many
        took part, at least those at the start)."""
        now = set(self.client.scheduler_info(n_workers=-1).get("workers", {}))
        self.seen |= now
        self.description["workers"] = max(len(self.seen), int(self.description.get("workers") or 0))
        return len(now)

    def share(self, *objs: Any) -> tuple:
        """Each object scattered to the cluster once (a Future: dask hands the value to the jobs that take it)."""
        return tuple(self.client.scatter(list(objs), hash=False))

    def map_unordered(self, fn: Callable[..., Any], items: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        """As :meth:`Engine.map_unordered`; the results of a batch that finished are fetched at once and released on
        the cluster (a worker lost later holds nothing to compute again). With no worker for
        ``no_worker_timeout_s``: :class:`NoWorkers` after the results already fetched (what is queued is
        cancelled)."""
        from distributed import as_completed

        tag = uuid.uuid4().hex[:10]
        name = getattr(fn, "__name__", "job")
        futures = {}
        for i, args in enumerate(items):
            f = self.client.submit(fn, *args, key=f"{name}-{tag}-{i}", pure=False)
            futures[f.key] = (i, f)
        pending = as_completed([f for _, f in futures.values()])
        watch = _Watch(self, len(items))
        try:
            while not pending.is_empty():
                batch = pending.next_batch(block=False)
                if not batch:
                    watch.check(block=True)
                    time.sleep(POLL_S)
                    continue
                watch.check(block=False)
                fetched: list[tuple[int, Any]] = []
                try:
                    for fut in batch:
                        i, _ = futures.pop(fut.key)
                        fetched.append((i, watch.result(fut, i, len(fetched))))
                        fut.release()  # the cluster forgets it: a worker lost later holds nothing to recompute
                finally:
                    for out in fetched:  # what came back is kept, even when the next one does not
                        watch.done += 1
                        yield out
        finally:
            self.client.cancel([f for _, f in futures.values()])
            futures.clear()


class _Watch:
    """A DaskEngine iteration's count of results and its look-out for a cluster without workers."""

    def __init__(self, engine: DaskEngine, total: int):
        self.engine, self.total = engine, total
        self.done = 0
        self.idle_since: float | None = None
        self.looked = 0.0

    def check(self, block: bool, extra: int = 0) -> None:
        """Look for workers (each second, or at every call while there is none and nothing comes back); raise
        :class:`NoWorkers` once there has been none for the engine's timeout."""
        now = time.monotonic()
        if now - self.looked >= 1.0 or (block and self.idle_since is not None):
            self.looked = now
            self.idle_since = None if self.engine.workers() else (self.idle_since or now)
        if block and self.idle_since is not None and now - self.idle_since >= self.engine.no_worker_timeout_s:
            d, n = self.done + extra, self.total
            where = self.engine.description.get("address") or "ADDRESS"
            raise NoWorkers(f"{_where(self.engine.description)} has had no worker for "
                            f"{self.engine.no_worker_timeout_s:g} s; {d} of {n} jobs came back (the rest are "
                            f"cancelled; start workers with `dask worker {where}`)", d, n)

    def result(self, fut: Any, i: int, extra: int) -> Any:
        """``fut``'s result; while it does not come (its worker lost, say), the look-out for workers."""
        while True:
            try:
                return fut.result(timeout=1.0)
            except TimeoutError:
                self.check(block=True, extra=extra)
            except Exception as exc:  # a lost worker or connection: named, never a traceback
                raise EngineError(f"job {i} did not come back from the dask cluster: {type(exc).__name__}: "
                                  f"{exc}") from None


def _setup_workers(client: Any) -> None:
    from .dask_worker import WorkerSetup

    client.register_plugin(WorkerSetup())


@contextlib.contextmanager
def open_engine(workers: int | None = None, scheduler: str | None = None,
                connect_timeout_s: float = 20.0, no_worker_timeout_s: float = NO_WORKER_TIMEOUT_S) -> Iterator[Engine]:
    """An engine for the duration of a ``with`` block.

    ``scheduler``: the address of a running ``dask scheduler`` (its workers do the work). Otherwise a
    ``LocalCluster`` of ``workers`` processes (default: one per CPU) bound to 127.0.0.1 without a dashboard;
    ``workers = 0`` runs everything in this process without dask. ``no_worker_timeout_s``: how long the jobs wait
    while the cluster has no worker (:class:`NoWorkers`)."""
    if scheduler and workers is not None:
        raise EngineError("give either a worker count (a local cluster) or a scheduler address, not both")
    if workers is not None and workers < 0:
        raise EngineError(f"workers must be 0 (in this process) or more, got {workers}")
    if not scheduler and workers == 0:
        yield SerialEngine()
        return
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=connect_timeout_s)
        except (OSError, TimeoutError, ValueError) as exc:
            raise EngineError(f"no dask scheduler answers at {scheduler}: {exc} (start one with `dask scheduler` "
                              "and workers with `dask worker ADDRESS`)") from None
        eng = DaskEngine(client, {"kind": "scheduler", "address": scheduler, "workers": 0}, no_worker_timeout_s)
        eng.description["workers"] = eng.workers()
        try:
            _setup_workers(client)
            yield eng
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    with warnings.catch_warnings():  # the scheduler's health endpoint moves off a busy 8787 by itself
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(cluster)
    try:
        _setup_workers(client)
        yield DaskEngine(client, {"kind": "local", "workers": n}, no_worker_timeout_s)
    finally:
        client.close()
        cluster.close()
