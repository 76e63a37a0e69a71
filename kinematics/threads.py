"""One BLAS thread inside the product: our matrices are small (a few thousand rows, ≤ a few hundred columns).

With OpenBLAS's default of one thread per core on a busy 2-core machine, one QR of the ``seed`` solve grows from
3 ms to ~300 ms (threads spin waiting for each other); with one thread it stays at 3 ms whatever the load. Every
entry point (the ``cockpit`` command, the server's job workers, the benches, the tests) calls
:func:`limit_blas_threads` first. ``threadpoolctl`` is used rather than ``OPENBLAS_NUM_THREADS`` because the
environment variable only works if it is set before numpy is imported, which an entry point cannot promise;
numpy and scipy each ship their own OpenBLAS, and both are limited. OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE are
left alone.

The processes that compute (the ``cockpit`` commands but ``serve``, the server's job processes) also keep freed
memory (:func:`keep_freed_memory`): a diagnosis allocates and frees Jacobians of tens of MB hundreds of times,
which glibc maps and unmaps each time, and every new page of every new mapping faults in the kernel (series A's
3,000 + 3,000: 2.4 M page faults, 9 of 55 s). Not the server itself: a long-running process would keep its peak.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

_limiter: object | None = None


def limit_blas_threads(n: int = 1) -> None:
    """Limit every BLAS/LAPACK library loaded by numpy and scipy to ``n`` threads, process-wide (idempotent)."""
    global _limiter
    import numpy  # noqa: F401  (load numpy's OpenBLAS so that the limit reaches it)
    import scipy.linalg  # noqa: F401  (and scipy's, a separate copy)
    from threadpoolctl import threadpool_limits

    _limiter = threadpool_limits(limits=n, user_api="blas")


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity where the system tells it): ``cockpit diagnose``'s default
    ``--threads``."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def blas_threads(n: int) -> Iterator[None]:
    """Within the block, BLAS/LAPACK on ``n`` threads (then the process' limit again): for the few products that
    are large enough to gain from them whatever the load (the diagnosis' score test: 9,000 × 1,000 by
    9,000 × 2,000), never around the many small ones."""
    if n <= 1:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=n, user_api="blas"):
        yield


_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4


_kept: bool | None = None


def keep_freed_memory() -> bool:
    """glibc's malloc told to serve large blocks from its heap instead of fresh mappings and to keep what is freed
    (``mallopt(M_MMAP_MAX, 0)``, ``mallopt(M_TRIM_THRESHOLD, 2 GiB)``): the next array of that size reuses
    pages that are already mapped. Memory freed is returned to the system only when the process ends, and the
    peak can grow, as freed holes may not hold a larger block (series A's diagnosis: 1.25 → 1.32 GB): for
    processes that compute and end, not for the server. Returns whether it applied (False without glibc, e.g. musl
    or macOS); idempotent."""
    global _kept
    if _kept is None:
        import ctypes

        try:
            mallopt = ctypes.CDLL(None).mallopt
        except (OSError, AttributeError):
            _kept = False
        else:
            mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
            _kept = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    return _kept
