"""Cross-validation over training poses: the error a fitted model would make on poses it was not fitted to.

The diagnosis chooses effects and prior weights with it, so that the held-out set only reports. k-fold by pose
(every reading of a pose, and every revisit of one configuration, in one fold), linearised at the fitted model:
with the normal matrix ``A = JᵀWJ + σ_ref² GᵀG`` and gradient ``g = JᵀWr + σ_ref² Gᵀp`` of the whole training
set (W the reading weights, G and p the registry's prior rows), the fit without fold f is one Gauss–Newton step
from the fitted parameters,

    δ_f = −(A − J_fᵀ W_f J_f)⁻¹ (g − J_fᵀ W_f r_f),

and the fold's predicted residuals are ``r_f + J_f δ_f``. Near a converged fit (the diagnosis' case: a few new
parameters on a calibrated model) this is the refit of every fold to first order, at the cost of one Jacobian
and k small solves — and the same Jacobian serves every prior weight tried (:func:`cv_rms_weights`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse

from .measurements import Dataset
from .model import FlexibleModel
from .residuals import Residuals, residuals
from .transforms import Array
from .validation import gross_errors


def pose_folds(data: Dataset, k: int = 5, seed: int = 0) -> np.ndarray:
    """(P,) fold of each pose: configurations (poses with the same joint values, to 1e-9) dealt at random."""
    _, group = np.unique(np.round(data.q, 9), axis=0, return_inverse=True)
    group = np.asarray(group).reshape(-1)
    n_groups = int(group.max()) + 1 if len(group) else 0
    k = max(2, min(k, n_groups))
    return (np.random.default_rng(seed).permutation(n_groups) % k)[group]


@dataclass
class System:
    """The linearised least-squares problem at a model's values (:func:`linearise`): what the cross-validation,
    the whole-data step and the effective parameters of any prior weights are computed from."""

    r: Array
    """(R,) residuals of the kept readings."""
    fold_gram: list[tuple[Array, Array, float]]
    """Per fold: (J_fᵀJ_f, J_fᵀr_f, |r_f|²) of its rows."""
    JtJ: Array
    Jtr: Array
    A: Array
    """The normal matrix with the model's own priors: JᵀJ + σ_ref² GᵀG."""
    g: Array
    """The gradient with them: Jᵀr + σ_ref² Gᵀp."""
    fold_rows: list[tuple[Any, Array]] = field(default_factory=list)
    """Per fold: (J_f, r_f), its rows (J_f sparse when J is): the out-of-fold errors are computed on them."""
    keep: np.ndarray | None = None
    """(3K,) which rows of the residuals are in the system (the gross errors at the model's values left out):
    the rows on which :meth:`rss` promises."""

    @property
    def n(self) -> int:
        return len(self.g)

    def rss(self, d: Array) -> float:
        """Residual sum of squares of the kept readings after the step ``d``, as the linearisation promises."""
        return float(self.r @ self.r + 2.0 * d @ self.Jtr + d @ self.JtJ @ d)

    def step(self, A: Array, g: Array, damping: float = 0.0) -> Array:
        """The Gauss–Newton step of the system (A, g); ``damping`` λ: Marquardt's, (A + λ diag A) δ = −g."""
        return -_solve(A + damping * np.diag(np.diag(A)), g) if self.n else np.zeros(0)


def linearise(model: FlexibleModel, data: Dataset, folds: np.ndarray, sigma_ref: float,
              res: Residuals | None = None, rows: bool = True) -> System:
    """The system at the model's values (``res``: its residuals and Jacobian, when at hand). Gross errors (beyond
    6 robust σ) are left out; each fold's Gram matrix is formed once, the whole matrix is their sum. ``rows``:
    also each fold's rows (:attr:`System.fold_rows`, what the out-of-fold errors are computed on; not needed for
    a step of the whole-data fit)."""
    res = residuals(model, data) if res is None else res
    assert res.J is not None
    e3 = np.linalg.norm(res.r.reshape(-1, 3), axis=1)
    keep = np.repeat(~gross_errors(e3), 3)
    J, r = (res.J, res.r) if keep.all() else (res.J[keep], res.r[keep])
    fold = np.repeat(folds[data.obs_pose], 3)[keep]
    labels, fold = np.unique(fold, return_inverse=True)
    grams, Js = fold_grams(J, r, fold.reshape(-1), len(labels))
    fold_rows = [(Js[at], r[at]) for at in (np.flatnonzero(fold == f) for f in range(len(labels)))] if rows else []
    n = J.shape[1]
    JtJ = np.sum([G for G, _, _ in grams], axis=0) if grams else np.zeros((n, n))
    Jtr = np.sum([h for _, h, _ in grams], axis=0) if grams else np.zeros(n)
    A, g = JtJ.copy(), Jtr.copy()
    pr, G = model.registry.prior_rows()
    if len(pr):
        A = A + sigma_ref**2 * gram(sparse(G))
        g = g + sigma_ref**2 * (G.T @ pr)
    return System(r, grams, JtJ, Jtr, A, g, fold_rows, keep)


SPARSE_DENSITY = 0.2
"""A matrix with fewer non-zero entries than this share (a fine table's Jacobian: two knots of each joint per
pose; a smoothness prior's rows) is multiplied as a sparse one."""


def sparse(M: Array) -> Any:
    """``M`` as a sparse (CSR) matrix when it is large and mostly zeros, else as it is."""
    if M.size > 100_000 and np.count_nonzero(M) < SPARSE_DENSITY * M.size:
        return _csr(M)
    return M


def _csr(M: Array) -> Any:
    """``scipy.sparse.csr_matrix(M)`` for a dense 2-D ``M``, from one boolean mask (three times as fast: scipy
    goes through ``M.nonzero()`` and a COO matrix)."""
    mask = M != 0
    cols = np.flatnonzero(mask) % max(M.shape[1], 1)
    indptr = np.zeros(M.shape[0] + 1, dtype=np.int64)
    np.cumsum(mask.sum(axis=1), out=indptr[1:])
    return scipy.sparse.csr_matrix((M[mask], cols, indptr), shape=M.shape)


def gram(M: Any) -> Array:
    """MᵀM as a dense array (``M`` dense, or sparse from :func:`sparse`)."""
    P = M.T @ M
    return np.asarray(P.toarray() if scipy.sparse.issparse(P) else P)


def fold_grams(J: Array, r: Array, fold: np.ndarray, k: int, w: Array | None = None
               ) -> tuple[list[tuple[Array, Array, float]], Any]:
    """Per fold f < k of the rows of the dense ``J`` (``fold`` (R,) of each row; ``w`` (R,) row weights, default
    1): (J_fᵀW_fJ_f, J_fᵀW_f r_f, r_fᵀW_f r_f); and J as it is best multiplied (:func:`sparse`). A large,
    mostly-zero J (a fine table's) goes through the compiled kernel (:mod:`kinematics.gram_kernel`: one pass over
    its rows, the CSR matrix from the same pass), any other through BLAS or scipy.sparse."""
    from .tape import numba_enabled

    if J.size > 100_000 and numba_enabled() and k * J.shape[1] ** 2 <= 2**27:
        from .gram_kernel import fold_grams as kernel

        ww = np.ones(len(r)) if w is None else np.ascontiguousarray(w, dtype=float)
        G, h, rr, data, indices, indptr = kernel(np.ascontiguousarray(J, dtype=float),
                                                 np.ascontiguousarray(r, dtype=float), ww,
                                                 np.ascontiguousarray(fold, dtype=np.int64), k, SPARSE_DENSITY)
        if G.shape[0]:  # else not mostly zeros: BLAS below
            Js = scipy.sparse.csr_matrix((data, indices, indptr), shape=J.shape)
            return [(G[f], h[f], float(rr[f])) for f in range(k)], Js
    Js = sparse(J)
    out = []
    for f in range(k):
        rows = np.flatnonzero(fold == f)
        Jf, rf = Js[rows], r[rows]
        if w is None:
            out.append((gram(Jf), np.asarray(Jf.T @ rf).reshape(-1), float(rf @ rf)))
            continue
        sw = np.sqrt(w[rows])
        Jw = Jf.multiply(sw[:, None]).tocsr() if scipy.sparse.issparse(Jf) else Jf * sw[:, None]
        out.append((gram(Jw), np.asarray(Jf.T @ (rf * w[rows])).reshape(-1), float(rf @ (rf * w[rows]))))
    return out, Js


def normal_of(J: Array, r: Array, w: Array | None = None) -> tuple[Array, Array]:
    """(JᵀWJ, JᵀWr) of the dense ``J`` (``w`` (R,) row weights, default 1), by :func:`fold_grams`."""
    (D, g, _), = fold_grams(J, r, np.zeros(len(r), dtype=np.int64), 1, w)[0]
    return D, g


def _unit(A: Array) -> tuple[Array, Array]:
    """``A`` scaled to unit diagonal, with :data:`RIDGE` on it, and the scale: what every solve here factors."""
    scale = np.sqrt(np.maximum(np.diag(A), 1e-300))
    As = A / scale[:, None] / scale[None, :]
    As[np.diag_indices_from(As)] += RIDGE
    return scale, As


def _trace_of(inv: Array, Ds: Array) -> float:
    """tr(inv · Ds) from dpotri's upper triangle of the inverse and the symmetric ``Ds``: Σ (inv ∘ Ds)."""
    return float(2.0 * np.sum(np.triu(inv) * Ds) - np.sum(np.diag(inv) * np.diag(Ds)))


def cholesky_solver(A: Array) -> Callable[[Array], Array]:
    """A solver of the symmetric positive (semi-)definite system A x = b, factored once: ``A`` scaled to unit
    diagonal with :data:`RIDGE` (:func:`_unit`), Cholesky (LAPACK potrf + potrs: the bits of
    solve(assume_a="pos"), without its condition estimate); least squares where the factor fails. The one
    Cholesky of the cross-validation, the linearised steps and the walks of :mod:`kinematics.solver`."""
    scale, As = _unit(A)
    try:
        cf = scipy.linalg.cho_factor(As)  # As kept for the fallback below
    except (np.linalg.LinAlgError, ValueError):
        return lambda b: np.asarray(np.linalg.lstsq(As, b / scale, rcond=1e-12)[0], dtype=float) / scale
    return lambda b: np.asarray(scipy.linalg.cho_solve(cf, b / scale, check_finite=False), dtype=float) / scale


def _solve(A: Array, b: Array) -> Array:
    return cholesky_solver(A)(b)


RIDGE = 1e-10
"""Ridge on the normal matrix scaled to unit diagonal: directions neither the data nor the priors determine
(exactly dependent parameters) take no step and count for no effective parameter."""


def hat_trace(A: Array, D: Array) -> float:
    """tr(A⁻¹ D): the effective number of parameters of a fit with normal matrix ``A`` = D + σ²GᵀG (D = JᵀJ), A
    scaled to unit diagonal with :data:`RIDGE` — dependent parameters, not fixed, then count for nothing instead
    of for the noise of a singular solve."""
    scale, As = _unit(A)
    Ds = D / scale[:, None] / scale[None, :]
    c, info = scipy.linalg.lapack.dpotrf(As, lower=0, clean=0)
    if info == 0:  # tr(A⁻¹D) = Σ (A⁻¹ ∘ D): the inverse from the Cholesky factor, a third of solving for D
        inv, info = scipy.linalg.lapack.dpotri(c, lower=0, overwrite_c=1)
    if info == 0:  # its upper triangle holds the inverse; Ds is symmetric
        return _trace_of(inv, Ds)
    w, V = np.linalg.eigh(As)
    ok = w > RIDGE * max(float(w.max()), 1e-300)
    return float(np.sum((V[:, ok].T @ Ds @ V[:, ok]).diagonal() / w[ok]))


def _cv_ms(s: System, A: Array, g: Array) -> float:
    """Mean square 3D error of the out-of-fold predictions (per reading: 3 rows): each fold's residuals after the
    step fitted without it, |r_f + J_f δ_f|², on the fold's rows (not expanded as |r_f|² + 2 δᵀJ_fᵀr_f +
    δᵀJ_fᵀJ_f δ from its Gram matrix, whose terms cancel when δ is large)."""
    sq = 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for (Gf, hf, _rrf), (Jf, rf) in zip(s.fold_gram, s.fold_rows, strict=True):
            d = -_solve(A - Gf, g - hf)
            e = rf + np.asarray(Jf @ d).reshape(-1)
            sq += float(e @ e)
    # a fold whose parameters only it determines predicts nothing: its error is huge or not finite (inf)
    return 3.0 * sq / max(len(s.r), 1) if np.isfinite(sq) else float("inf")


def cv_rms(model: FlexibleModel, data: Dataset, folds: np.ndarray, sigma_ref: float) -> float:
    """Cross-validated RMS 3D error [m] of ``model``, fitted to ``data``, over the pose folds ``folds`` (P,).

    ``sigma_ref`` [m] weighs the registry's priors as the solver did. Gross errors (beyond 6 robust σ) are left
    out, as in the held-out statistics."""
    s = linearise(model, data, folds, sigma_ref)
    if not s.n:
        return float(np.sqrt(3.0 * np.mean(s.r**2))) if len(s.r) else float("nan")
    return float(np.sqrt(_cv_ms(s, s.A, s.g)))


@dataclass
class WeightFit:
    """What one set of prior weights gives at the fitted model (linearised, from one Jacobian)."""

    cv_rms: float
    """Cross-validated RMS 3D error [m]."""
    step: Array
    """(P_active,) the Gauss–Newton step of the whole-data fit at these weights [SI]."""
    rss: float
    """Training residual sum of squares after that step [m²] (gross errors left out)."""
    n_effective: float
    """Effective number of parameters at these weights (trace of the hat matrix)."""


def fit_weights(model: FlexibleModel, data: Dataset, folds: np.ndarray, sigma_ref: float,
                weights: list[dict[str, float]], res: Residuals | None = None,
                system: System | None = None) -> list[WeightFit]:
    """For each set of penalty weights (name → weight; ``{}``: the model's own): the cross-validated RMS, the
    whole-data step to the fit at those weights, its residual sum of squares and effective parameters — all from
    one Jacobian at the model's current (fitted) values (``res``: the residuals and Jacobian there, ``system``:
    their :func:`linearise`, when at hand)."""
    s = linearise(model, data, folds, sigma_ref, res) if system is None else system
    out = []
    for w in weights:
        A, g = with_weights(model, s, sigma_ref, w)
        d, k = _step_and_hat_trace(A, g, s.JtJ) if s.n else (np.zeros(0), 0.0)
        cv = float(np.sqrt(_cv_ms(s, A, g))) if s.n else float(np.sqrt(3.0 * np.mean(s.r**2)))
        out.append(WeightFit(cv, d, s.rss(d), k))
    return out


def _step_and_hat_trace(A: Array, g: Array, D: Array) -> tuple[Array, float]:
    """The Gauss–Newton step −A⁻¹g and tr(A⁻¹D) from one Cholesky factor of A (scaled to unit diagonal, with
    :data:`RIDGE`): the bits of :meth:`System.step` and :func:`hat_trace`, which factor it each. Either of those
    where the factor fails (A not positive definite, not finite)."""
    scale, As = _unit(A)
    if not np.isfinite(As).all():
        return -_solve(A, g), hat_trace(A, D)
    c, info = scipy.linalg.lapack.dpotrf(As, lower=0, clean=0)
    if info != 0:
        return -_solve(A, g), hat_trace(A, D)
    x, info = scipy.linalg.lapack.dpotrs(c, g / scale, lower=0)
    d = -np.asarray(x, dtype=float) / scale
    inv, info = scipy.linalg.lapack.dpotri(c, lower=0, overwrite_c=1)
    if info != 0:
        return d, hat_trace(A, D)
    return d, _trace_of(inv, D / scale[:, None] / scale[None, :])


def cv_rms_weights(model: FlexibleModel, data: Dataset, folds: np.ndarray, sigma_ref: float,
                   weights: list[dict[str, float]]) -> list[float]:
    """Cross-validated RMS [m] of ``model`` for each set of penalty weights (penalty name → weight).

    One Jacobian at the fitted values serves every set: the problem being linear there, each fold's fit with other
    weights is one Gauss–Newton step from the same point, with those weights in A and g.
    """
    s = linearise(model, data, folds, sigma_ref)
    return [float(np.sqrt(_cv_ms(s, *with_weights(model, s, sigma_ref, w)))) for w in weights]


def with_weights(model: FlexibleModel, s: System, sigma_ref: float, weights: dict[str, float]) -> tuple[Array, Array]:
    """A and g of the system with the named penalties at the given weights instead of their own."""
    reg = model.registry
    A, g = s.A.copy(), s.g.copy()
    col = np.full(len(reg), -1)
    col[reg.active] = np.arange(int(reg.active.sum()))
    for pen in reg.penalties:
        a = reg.active[pen.indices]
        if pen.name not in weights or not a.any():
            continue
        c = col[pen.indices[a]]
        L = pen.L[:, a]
        res = pen.L @ reg.values[pen.indices] - pen.target
        dw = (weights[pen.name] - pen.weight) * sigma_ref**2
        A[np.ix_(c, c)] += dw * (L.T @ L)
        g[c] += dw * (L.T @ res)
    return A, g
