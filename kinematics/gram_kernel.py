"""The compiled Gram matrices of :mod:`kinematics.crossval` (numba): JᵀWJ per fold of a dense, mostly-zero Jacobian.

A fine table's Jacobian (a thousand knots, two of each joint non-zero per pose, beside two dozen dense columns of
the link geometry) is stored dense by the chain kernel. scipy forms JᵀJ of it by converting it to CSR and
multiplying sparse by sparse, which spends most of its time on the dense columns' products and on the conversions
(series A's diagnosis: 131 normal matrices, 15 s). This kernel reads each row once, gathers its non-zeros and adds
their outer product into the row's fold — the CSR arrays fall out of the same pass. Imported on first use, cached
on disk like :mod:`kinematics.tape_kernel`.
"""

from __future__ import annotations

import numba
import numpy as np

TILE = 64
"""Side of the blocks in which the upper triangle is mirrored (cache-friendly transposition)."""


@numba.njit(cache=True, nogil=True)
def fold_grams(J, r, w, fold, k, density):  # pragma: no cover - compiled; exercised through crossval.fold_grams
    """Per fold f < k of the rows (``fold`` (R,)): Σ w_i J_iᵀJ_i (k, n, n), Σ w_i J_iᵀ r_i (k, n), Σ w_i r_i²
    (k,), and J as CSR (data, indices, indptr). ``J`` (R, n) C-contiguous, ``r`` and ``w`` (R,). When J has
    ``density`` · R · n non-zeros or more, nothing is formed (G of shape (0, 0, 0)): BLAS does better."""
    R, n = J.shape
    indptr = np.zeros(R + 1, dtype=np.int64)
    nnz = 0
    for i in range(R):
        for j in range(n):
            if J[i, j] != 0.0:
                nnz += 1
        indptr[i + 1] = nnz
    if nnz >= density * R * n:
        return np.zeros((0, 0, 0)), np.zeros((0, 0)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int32), indptr
    indices = np.empty(nnz, dtype=np.int32)
    data = np.empty(nnz)
    G = np.zeros((k, n, n))
    h = np.zeros((k, n))
    rr = np.zeros(k)
    for i in range(R):
        s = indptr[i]
        m = 0
        for j in range(n):
            v = J[i, j]
            if v != 0.0:
                indices[s + m] = j
                data[s + m] = v
                m += 1
        f = fold[i]
        wi = w[i]
        ri = r[i]
        for a in range(m):
            ja = indices[s + a]
            va = wi * data[s + a]
            h[f, ja] += va * ri
            for b in range(a, m):
                G[f, ja, indices[s + b]] += va * data[s + b]
        rr[f] += wi * ri * ri
    for f in range(k):  # the lower triangle from the upper, tile by tile
        for a0 in range(0, n, TILE):
            a1 = min(a0 + TILE, n)
            for b0 in range(a0, n, TILE):
                b1 = min(b0 + TILE, n)
                for a in range(a0, a1):
                    for b in range(max(b0, a + 1), b1):
                        G[f, b, a] = G[f, a, b]
    return G, h, rr, data, indices, indptr
