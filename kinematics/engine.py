"""Where many independent jobs run: in this process, or on dask.distributed (a LocalCluster or a scheduler).

An engine maps a module-level function over argument tuples and yields ``(index, result)`` as results arrive,
in any order; the caller puts them back in order. Closing the iterator early (a cancel) cancels what has not
run yet. dask.distributed is imported only when a dask engine is opened, never when ``kinematics`` is imported.

- :class:`SerialEngine`: in this process, one job after the other, BLAS held to one thread (as on a worker).
- :class:`DaskEngine`: on a ``distributed.Client`` — a ``LocalCluster`` of worker processes started here
  (``workers``), or the scheduler of a cluster (``scheduler = "tcp://HOST:8786"``). Dask's nanny starts every
  worker with ``OMP/MKL/OPENBLAS_NUM_THREADS=1``, so a job computes the same bits wherever it runs.
"""

from __future__ import annotations

import contextlib
import logging
import os
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

from .errors import CockpitError


class EngineError(CockpitError):
    """An engine that cannot be opened (a scheduler that does not answer, a bad worker count)."""


class Engine(Protocol):
    """Runs independent jobs; ``description`` goes into the result files (``engine``)."""

    description: dict

    def map_unordered(self, fn: Callable[..., Any], items: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        """``fn(*items[i])`` for every i, yielded as ``(i, result)`` when each is done."""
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


class DaskEngine:
    """Jobs on a dask.distributed client; cancelling the iterator cancels the jobs still queued."""

    def __init__(self, client: Any, description: dict):
        self.client = client
        self.description = description

    def map_unordered(self, fn: Callable[..., Any], items: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        from distributed import as_completed

        tag = uuid.uuid4().hex[:10]
        futures = [self.client.submit(fn, *args, key=f"{getattr(fn, '__name__', 'job')}-{tag}-{i}", pure=False)
                   for i, args in enumerate(items)]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures):
                try:
                    out = fut.result()
                except Exception as exc:  # a lost worker or connection: named, never a traceback
                    raise EngineError(f"job {index[fut.key]} did not come back from the dask cluster: "
                                      f"{type(exc).__name__}: {exc}") from None
                yield index[fut.key], out
        finally:
            self.client.cancel([f for f in futures if not f.done()])
            del futures


@contextlib.contextmanager
def open_engine(workers: int | None = None, scheduler: str | None = None,
                connect_timeout_s: float = 20.0) -> Iterator[Engine]:
    """An engine for the duration of a ``with`` block.

    ``scheduler``: the address of a running ``dask scheduler`` (its workers do the work). Otherwise a
    ``LocalCluster`` of ``workers`` processes (default: one per CPU) bound to 127.0.0.1 without a dashboard;
    ``workers = 0`` runs everything in this process without dask."""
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
        n = len(client.scheduler_info().get("workers", {}))
        try:
            yield DaskEngine(client, {"kind": "scheduler", "address": scheduler, "workers": n})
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
        yield DaskEngine(client, {"kind": "local", "workers": n})
    finally:
        client.close()
        cluster.close()
