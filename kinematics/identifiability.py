"""Identifiability: which active parameters the data can tell apart, before solving.

The Jacobian's columns are scaled to unit norm (so units do not matter) and ordered by a physical priority
(tracker frame, joint offsets, rail and link geometry, target offsets, then flexibility and maps); each column is
kept when its part beyond the columns kept before it is above ``tol``, else it is a combination of them: it is named
with the parameters it cannot be told apart from (the largest coefficients of that combination) and fixed at its
current value. Zero columns (parameters the data do not see) are named apart. The split comes from the normal
matrix JᵀJ the solver forms anyway, proven on J itself (:func:`analyse_normal`), or, when that proof fails, from a
QR factorisation (:func:`analyse_qr`). The report carries the condition number of what stays, and — after a
solve — σ and the strongest correlations.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from .effects import REGISTRY
from .params import Registry
from .transforms import Array

RANK_TOL = 1e-7
"""Relative pivot below which a scaled column counts as dependent."""


@dataclass
class Dependency:
    """A parameter that the data cannot tell apart from others."""

    name: str
    aliases: list[tuple[str, float]]
    """The parameters it is (nearly) a combination of, with their coefficients in scaled units."""

    def to_json(self) -> dict:
        return {"parameter": self.name, "depends_on": [{"parameter": n, "coefficient": round(c, 6)}
                                                        for n, c in self.aliases]}


@dataclass
class Identifiability:
    """Result of :func:`analyse`."""

    keep: np.ndarray
    """Indices (into the active columns) of the identifiable parameters."""
    _dependent: list[Dependency] | Callable[[], list[Dependency]] = field(repr=False)
    """The dependent parameters, or what works them out when first asked for (:attr:`dependent`)."""
    factor: Array = field(repr=False)
    """What the condition number comes from: R of the kept scaled columns, or their normal matrix (``squared``)."""
    unobservable: list[str] = field(default_factory=list)
    """Parameters whose column is zero (the data does not see them at all)."""
    squared: bool = False

    @property
    def dependent(self) -> list[Dependency]:
        """The parameters the data cannot tell apart from others, each with its aliases (worked out when first
        asked for: a solve needs only which columns stay)."""
        if callable(self._dependent):
            self._dependent = self._dependent()
        return self._dependent

    @functools.cached_property
    def condition(self) -> float:
        """Condition number of the scaled Jacobian of the kept columns (worked out when first asked for)."""
        if not len(self.keep):
            return 1.0
        if self.squared:
            lam = scipy.linalg.eigvalsh(self.factor, check_finite=False)
            return float(np.sqrt(lam[-1] / lam[0]))
        s = scipy.linalg.svdvals(self.factor, check_finite=False)
        return float(s[0] / s[-1])

    def to_json(self) -> dict:
        return {"condition_number": self.condition, "n_identifiable": int(len(self.keep)),
                "dependent": [d.to_json() for d in self.dependent], "unobservable": self.unobservable}


PRIORITY = tuple(e.name for e in sorted((e for e in REGISTRY if e.keep_first is not None),
                                         key=lambda e: e.keep_first or 0))
"""Effects kept first when parameters cannot be told apart (the rest — flexibility, maps — come after).

Link geometry comes before the target offsets: a shift common to every SMR is read as an error of the last
links, which carries the TCP along (the end effector's nests are known relative to its TCP from its own
metrology), and only what the links cannot explain is put on the nests."""


def _priority(name: str) -> int:
    effect = name.split(".", 1)[0]
    return PRIORITY.index(effect) if effect in PRIORITY else len(PRIORITY)


GRAM_SHIFT = 1e-12
"""Shift of the scaled normal matrix's diagonal in the first, screening factorisation of :func:`analyse`: far
above the normal matrix's rounding (~1e-14 for unit columns), far below the squared part of a kept column."""


def analyse(J: Array, names: list[str], tol: float = RANK_TOL, gram: Array | None = None) -> Identifiability:
    """Rank analysis of the Jacobian ``J`` (m, p) whose columns belong to ``names``.

    Columns are taken in order of :data:`PRIORITY` (then as given); a column whose part orthogonal to the
    columns kept before it is below ``tol`` (unit-norm columns) is dependent and named with its aliases.
    ``gram``: ``JᵀJ`` when the caller has it already (the solver's normal matrix).

    Two ways to the same answer: the normal matrix (:func:`analyse_normal`, cheap) proposes the split into kept
    and dependent columns and proves it against ``J`` itself; when it cannot prove it (parts near ``tol``, a
    badly conditioned kept set), a QR factorisation of the scaled columns decides (:func:`analyse_qr`).
    """
    got = analyse_normal(J, names, tol, gram)
    return got if got is not None else analyse_qr(J, names, tol)


@functools.lru_cache(maxsize=64)
def _priority_order(names: tuple[str, ...]) -> tuple[int, ...]:
    return tuple(sorted(range(len(names)), key=lambda i: (_priority(names[i]), i)))


def _order(names: list[str], zero: np.ndarray) -> list[int]:
    """The columns in priority order, zero columns left out."""
    z = zero.tolist()
    return [i for i in _priority_order(tuple(names)) if not z[i]]


def _zero_columns(J: Array, sq: Array) -> np.ndarray:
    """Which columns are zero, from their squared norms ``sq`` (a norm too small to square is taken from J)."""
    zero = sq <= 1e-280
    if zero.any():
        zero[zero] = np.linalg.norm(J[:, zero], axis=0) <= 1e-300
    return zero


def _dependencies(names: Sequence[str], kept: list[int], dep: list[int], coefs: Array) -> list[Dependency]:
    """Each dependent column with its largest coefficients on the kept ones (``coefs`` (len(kept), len(dep)))."""
    if not kept:
        return [Dependency(names[col], []) for col in dep]
    ct = coefs.T  # one row per dependent column
    top = np.argsort(-np.round(np.abs(ct), 9), axis=1, kind="stable")[:, :4]  # ties (symmetric targets) by order
    val = np.take_along_axis(ct, top, axis=1)
    big = np.abs(val) > 1e-3
    kn = [names[i] for i in kept]
    return [Dependency(names[col], [(kn[i], v) for i, v, b in zip(ti, vi, bi, strict=True) if b])
            for col, ti, vi, bi in zip(dep, top.tolist(), val.tolist(), big.tolist(), strict=True)]


def analyse_normal(J: Array, names: list[str], tol: float = RANK_TOL,
                   gram: Array | None = None) -> Identifiability | None:
    """:func:`analyse` from the normal matrix ``JᵀJ``, or None when the result cannot be proven from it.

    A Cholesky factorisation of the scaled normal matrix in priority order, its diagonal shifted by
    :data:`GRAM_SHIFT`, proposes the split: a column whose pivot stays near the shift adds (almost) nothing to
    the columns before it. The normal matrix alone cannot resolve a part as small as ``tol`` (its rounding is
    ~1e-16 of a squared unit column), so the split is then proven on ``J``: every dependent column is rebuilt from
    the kept columns before it to within ``tol`` (its residual, on the rows of ``J``), and the kept columns'
    smallest singular value exceeds ``tol`` (so none of them is within ``tol`` of the ones before it). The
    column-by-column rule of :func:`analyse_qr` then makes the same choice; when either proof fails, None.
    """
    m = J.shape[0]
    G = J.T @ J if gram is None else gram
    sq = G.diagonal().copy()
    zero = _zero_columns(J, sq)
    order = _order(names, zero)
    if not order:
        return None
    o = np.array(order)
    norms = np.sqrt(sq[o])
    Gs = G.take(o, axis=0).take(o, axis=1)
    Gs /= np.outer(norms, norms)
    n = len(o)
    S = Gs.copy()
    S.flat[:: n + 1] += GRAM_SHIFT
    c, info = scipy.linalg.lapack.dpotrf(S, lower=1, clean=1, overwrite_a=1)
    ci, info_i = scipy.linalg.lapack.dtrtri(c, lower=1)
    if info != 0 or info_i != 0:
        return None
    # a pivot is the column's squared part beyond the ones before it plus shift·(1 + |its coefficients|²), and
    # that factor is the pivot times the squared row of the inverse factor: a pivot near it is no part at all
    piv = np.diag(c) ** 2
    is_kept = piv > 4.0 * GRAM_SHIFT * piv * np.einsum("ij,ij->i", ci, ci)
    kp, dp = np.flatnonzero(is_kept), np.flatnonzero(~is_kept)
    if not len(kp):
        return None
    GK = Gs.take(kp, axis=0).take(kp, axis=1)
    L, info = scipy.linalg.lapack.dpotrf(GK, lower=1, clean=1)
    Li, info_i = scipy.linalg.lapack.dtrtri(L, lower=1) if info == 0 else (L, 1)
    # the kept columns' smallest squared singular value is at least 1/tr(GK⁻¹) = 1/|L⁻¹|²; it must clear tol² and
    # the normal matrix's rounding (at most ~(m + n)·ε·n for unit columns)
    inv_tr = float(np.sum(Li * Li)) if info_i == 0 else np.inf
    if 1.0 / inv_tr <= tol**2 + (m + n) * n * np.finfo(float).eps:
        return None
    kept, dep = [order[i] for i in kp.tolist()], [order[i] for i in dp.tolist()]
    coefs: Array | None = np.zeros((len(kp), 0))
    if len(dp):
        # each dependent column against the kept columns before it: the leading block of L is their factor
        before = kp[:, None] < dp[None, :]
        Y = scipy.linalg.lapack.dtrtrs(L, Gs.take(kp, axis=0).take(dp, axis=1), lower=1)[0] * before
        coefs = scipy.linalg.lapack.dtrtrs(L, Y, lower=1, trans=1)[0]
        coefs = _dependent_coefficients(J, L, before, coefs, kept, dep, norms[kp], norms[dp], len(kp) * inv_tr,
                                        tol)
    if coefs is None:
        return None
    aliases = functools.partial(_dependencies, tuple(names), kept, dep, coefs)  # worked out when asked for
    return Identifiability(np.array(sorted(kept), dtype=int), aliases, GK, [names[i] for i in np.flatnonzero(zero)],
                           squared=True)


def _dependent_coefficients(J: Array, L: Array, before: np.ndarray, coefs: Array, kept: list[int], dep: list[int],
                            n_kept: Array, n_dep: Array, cond2: float, tol: float) -> Array | None:
    """The proof for the dependent columns of :func:`analyse_normal`: each rebuilt from its coefficients on the
    kept columns before it to within ``tol`` on the rows of ``J``; the coefficients (refined once from those
    residuals when the bound ``cond2`` on the kept set's squared condition says the normal equations lost digits),
    or None."""
    W = np.zeros((J.shape[1], len(dep)))
    W[kept] = -coefs / n_kept[:, None]
    W[dep, np.arange(len(dep))] = 1.0 / n_dep
    E = J @ W  # the residuals Js_dep − Js_kept · coefs
    if not np.all(np.sqrt(np.einsum("ij,ij->j", E, E)) < tol):  # each column's norm
        return None
    if cond2 > 4e6:  # (ε·cond2 > 1e-9) one step of refinement (semi-normal equations) on the kept columns before each
        g = (J[:, kept].T @ E) / n_kept[:, None]
        y = scipy.linalg.lapack.dtrtrs(L, g, lower=1)[0] * before
        coefs = coefs + scipy.linalg.lapack.dtrtrs(L, y, lower=1, trans=1)[0]
    return coefs


def analyse_qr(J: Array, names: list[str], tol: float = RANK_TOL) -> Identifiability:
    """:func:`analyse` by a QR factorisation of the scaled columns (what decides when the normal matrix cannot
    prove its answer, and the reference it is tested against)."""
    norms = np.linalg.norm(J, axis=0)
    zero = norms <= 1e-300
    order = _order(names, zero)
    unobservable = [names[i] for i in np.flatnonzero(zero)]
    if not order:
        return Identifiability(np.array([], dtype=int), [], np.zeros((0, 0)), unobservable)
    # the unit-norm columns in priority order, one copy in the layout LAPACK works in
    Js = np.asfortranarray(J[:, order])
    Js /= norms[order]
    # R of the economic QR, (min(m, p), p), straight from LAPACK (scipy's mode="r" returns and triangulates an
    # (m, p) R, which costs more than the factorisation itself here); Js = Q R, so R alone holds the geometry of
    # the columns and everything after this works on it
    qr, _tau, _work, info = scipy.linalg.lapack.dgeqrf(Js, overwrite_a=True)
    if info != 0:
        raise np.linalg.LinAlgError(f"QR failed (LAPACK info {info})")
    R = np.triu(qr[: min(Js.shape)])
    d = np.abs(np.diag(R))
    kp, dp, coefs, Rkk = _exact_split(R, [p for p in range(len(d)) if d[p] > tol], tol)
    kept, dep = [order[p] for p in kp], [order[p] for p in dp]
    return Identifiability(np.array(sorted(kept), dtype=int), _dependencies(names, kept, dep, coefs), Rkk,
                           unobservable)  # Rkk: R of Js[:, kept]


def _exact_split(R: Array, kp: list[int], tol: float) -> tuple[list[int], list[int], Array, Array]:
    """The column-by-column split of the columns of ``R`` (n_r, n), from a first guess ``kp`` of the kept ones.

    QR of all the columns gives each its part beyond *every* column before it, dependent ones included: their
    reflectors take up directions (a zero column a whole row), which can hide a column's part. So the split is
    checked against the kept columns alone: a kept column's part beyond the kept ones before it (the diagonal of
    their own QR) and a dependent column's residual from them (its least-squares combination, rebuilt on the
    rows) must be on the right side of ``tol``; the first that is not changes side, until none. Returns the kept
    and dependent positions, the dependent columns' coefficients on the kept ones before them (len(kp), len(dp))
    and R of the kept columns.
    """
    n = R.shape[1]
    for _ in range(n + 1):
        ka = np.array(kp, dtype=int)
        Qk, Rkk = scipy.linalg.qr(R[:, ka], mode="economic", check_finite=False) if len(ka) else \
            (np.zeros((R.shape[0], 0)), np.zeros((0, 0)))
        dk = np.zeros(len(ka))
        dk[: min(Rkk.shape)] = np.abs(np.diag(Rkk))
        low = np.flatnonzero(dk <= tol)
        kk = int(low[0]) if len(low) else len(ka)  # the kept columns before the first wrong one
        stop = int(ka[kk]) if len(low) else n  # decisions from there on rest on a wrong one
        kset = set(kp)
        da = np.array([p for p in range(stop) if p not in kset], dtype=int)
        coefs = np.zeros((len(ka), len(da)))
        wrong = stop
        if len(da):
            res = np.linalg.norm(R[:, da], axis=0)
            if kk:
                Y = (Qk[:, :kk].T @ R[:, da]) * (ka[:kk, None] < da[None, :])  # on the kept ones before each
                coefs[:kk] = scipy.linalg.solve_triangular(Rkk[:kk, :kk], Y, check_finite=False)
                res = np.linalg.norm(R[:, da] - R[:, ka[:kk]] @ coefs[:kk], axis=0)
            bad = np.flatnonzero(res >= tol)
            if len(bad):
                wrong = int(da[bad[0]])
        if wrong == n:
            return kp, da.tolist(), coefs, Rkk
        kp = sorted(kset - {wrong}) if wrong in kset else sorted(kp + [wrong])
    raise np.linalg.LinAlgError("identifiability: the split of the columns did not settle")


@functools.lru_cache(maxsize=16)
def upper_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (i < j) of an n × n matrix, row by row: ``np.triu_indices(n, 1)``, read-only (shared)."""
    iu = np.triu_indices(n, 1)
    for a in iu:
        a.setflags(write=False)
    return iu[0], iu[1]


def correlations(cov: Array, names: list[str], top: int = 10) -> list[dict]:
    """The ``top`` strongest parameter correlations of a covariance matrix (ties in the order of the pairs)."""
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    ia, ib = upper_pairs(len(names))
    vals = cov[ia, ib] / (sd[ia] * sd[ib])
    key = -np.abs(vals)
    if 0 < top < len(key):  # the strongest few, then sorted (a full sort of all P²/2 pairs costs more)
        cand = np.flatnonzero(key <= np.partition(key, top - 1)[top - 1])
        order = cand[np.argsort(key[cand], kind="stable")][:top]
    else:
        order = np.argsort(key, kind="stable")[:top]
    return [{"a": names[ia[k]], "b": names[ib[k]], "correlation": round(float(vals[k]), 4)} for k in order.tolist()]


def fix_dependent(reg: Registry, ident: Identifiability) -> list[str]:
    """Deactivate the dependent and unobservable parameters of the registry's active set; returns their names."""
    act = reg.active_indices
    stay = np.zeros(len(act), dtype=bool)
    stay[ident.keep] = True
    drop = act[~stay]
    reg.active[drop] = False
    return [reg.params[i].name for i in drop.tolist()]


def fix_unidentifiable(reg: Registry, J: Array, sigma: float, tol: float = RANK_TOL,
                       gram: Array | None = None) -> tuple[Identifiability, list[str]]:
    """:func:`analyse` of the registry's active parameters from the Jacobian ``J`` of the residuals (``gram``: its
    ``JᵀJ`` when at hand), their prior rows stacked under it weighted by ``sigma`` [m] (a prior makes a parameter
    determined), then :func:`fix_dependent`: the analysis and the names it deactivated."""
    Ja = J
    if reg.has_prior:
        P = sigma * reg.prior_rows()[1]
        Ja, gram = np.vstack([J, P]), (None if gram is None else gram + P.T @ P)
    ident = analyse(Ja, [reg.params[i].name for i in reg.active_indices.tolist()], tol, gram=gram)
    return ident, fix_dependent(reg, ident)
