"""One BLAS thread inside the product: our matrices are small (a few thousand rows, ≤ a few hundred columns).

With OpenBLAS's default of one thread per core on a busy 2-core machine, one QR of the ``seed`` solve grows from
3 ms to ~300 ms (threads spin waiting for each other); with one thread it stays at 3 ms whatever the load. Every
entry point (the ``cockpit`` command, the server's job workers, the benches, the tests) calls
:func:`limit_blas_threads` first. ``threadpoolctl`` is used rather than ``OPENBLAS_NUM_THREADS`` because the
environment variable only works if it is set before numpy is imported, which an entry point cannot promise;
numpy and scipy each ship their own OpenBLAS, and both are limited. OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE are
left alone.

The same call keeps freed memory in the process (:func:`keep_freed_memory`): a diagnosis allocates and frees
Jacobians of tens of MB hundreds of times, which glibc maps and unmaps each time, and every new page of every new
mapping faults in the kernel (series A's 3,000 + 3,000: 2.4 M page faults, 9 of 55 s).
"""

from __future__ import annotations

_limiter: object | None = None


def limit_blas_threads(n: int = 1) -> None:
    """Limit every BLAS/LAPACK library loaded by numpy and scipy to ``n`` threads, process-wide (idempotent)."""
    global _limiter
    import numpy  # noqa: F401  (load numpy's OpenBLAS so that the limit reaches it)
    import scipy.linalg  # noqa: F401  (and scipy's, a separate copy)
    from threadpoolctl import threadpool_limits

    _limiter = threadpool_limits(limits=n, user_api="blas")
    keep_freed_memory()


_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4


def keep_freed_memory() -> bool:
    """glibc's malloc told to serve large blocks from its heap instead of fresh mappings and to keep what is freed
    (``mallopt(M_MMAP_MAX, 0)``, ``mallopt(M_TRIM_THRESHOLD, 2 GiB)``): the next array of that size reuses
    pages that are already mapped. The process' peak memory is unchanged; it is returned to the system when the
    process ends. Returns whether it applied (False without glibc, e.g. musl or macOS)."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
