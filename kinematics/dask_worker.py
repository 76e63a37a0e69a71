"""The dask worker plugin of :mod:`kinematics.engine` (imports distributed: loaded only when an engine opens)."""

from __future__ import annotations

from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin


class WorkerSetup(WorkerPlugin):
    """A worker's process computes as this one does: one BLAS thread, glibc's malloc keeping what is freed
    (:mod:`kinematics.threads`; the nanny's ``MALLOC_TRIM_THRESHOLD_=65536`` handed freed pages back at once and
    every run faulted them in again). Registered on every worker of a :class:`kinematics.engine.DaskEngine`, those
    there at the start and those that join later."""

    name = "accurate-robot-cockpit-setup"
    idempotent = True

    def setup(self, worker: Any = None) -> None:
        from .threads import keep_freed_memory, limit_blas_threads

        limit_blas_threads()
        keep_freed_memory()
