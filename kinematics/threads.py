"""One BLAS thread inside the product: our matrices are small (a few thousand rows, ≤ a few hundred columns).

With OpenBLAS's default of one thread per core on a busy 2-core machine, one QR of the ``seed`` solve grows from
3 ms to ~300 ms (threads spin waiting for each other); with one thread it stays at 3 ms whatever the load. Every
entry point (the ``cockpit`` command, the server's job workers, the benches, the tests) calls
:func:`limit_blas_threads` first. ``threadpoolctl`` is used rather than ``OPENBLAS_NUM_THREADS`` because the
environment variable only works if it is set before numpy is imported, which an entry point cannot promise;
numpy and scipy each ship their own OpenBLAS, and both are limited. OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE are
left alone.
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
