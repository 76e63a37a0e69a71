"""Identifiability: which active parameters the data can tell apart, before solving.

The Jacobian's columns are scaled to unit norm (so units do not matter) and ordered by a physical priority
(tracker frame, joint offsets, rail and link geometry, target offsets, then flexibility and maps); a QR
factorisation then gives, for each column, the part of it that the columns before it cannot explain. A column
whose part falls below ``tol`` is a combination of earlier ones: it is named with the parameters it cannot be
told apart from (the largest coefficients of that combination) and fixed at its current value. The report carries the
condition number of what stays, and — after a solve — σ and the strongest correlations.
"""

from __future__ import annotations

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
    dependent: list[Dependency]
    condition: float
    """Condition number of the scaled Jacobian of the kept columns."""
    unobservable: list[str] = field(default_factory=list)
    """Parameters whose column is zero (the data does not see them at all)."""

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


def analyse(J: Array, names: list[str], tol: float = RANK_TOL) -> Identifiability:
    """Rank analysis of the Jacobian ``J`` (m, p) whose columns belong to ``names``.

    Columns are taken in order of :data:`PRIORITY` (then as given); a column whose part orthogonal to the
    columns kept before it is below ``tol`` (unit-norm columns) is dependent and named with its aliases.
    """
    norms = np.linalg.norm(J, axis=0)
    zero = norms <= 1e-300
    order = sorted(range(len(names)), key=lambda i: (_priority(names[i]), i))
    if not order:
        return Identifiability(np.array([], dtype=int), [], 1.0, [])
    # the unit-norm columns in priority order, one copy in the layout LAPACK works in
    Js = np.asfortranarray(J[:, order])
    Js /= np.where(zero, 1.0, norms)[order]
    # R of the economic QR, (min(m, p), p), straight from LAPACK (scipy's mode="r" returns and triangulates an
    # (m, p) R, which costs more than the factorisation itself here)
    qr, _tau, _work, info = scipy.linalg.lapack.dgeqrf(Js, overwrite_a=True)
    if info != 0:
        raise np.linalg.LinAlgError(f"QR failed (LAPACK info {info})")
    R = np.triu(qr[: min(Js.shape)])
    d = np.abs(np.diag(R))
    # a column beyond the number of rows (more columns than rows) is dependent
    kept = [col for pos, col in enumerate(order) if not zero[col] and pos < len(d) and d[pos] > tol]
    dep = [(pos, col) for pos, col in enumerate(order) if not zero[col] and not (pos < len(d) and d[pos] > tol)]
    # Js[:, order] = Q R: a column is Q R[:, pos], so its combination of the kept columns comes from R alone (one
    # small least-squares problem for all dependent columns at once, no second pass over the rows)
    kpos = np.array([order.index(k) for k in kept], dtype=int)
    Rk = R[:, kpos]
    dependent: list[Dependency] = []
    if dep and len(kept):
        Qk, Rkk = scipy.linalg.qr(Rk, mode="economic", check_finite=False)  # small: (p, k)
        coefs = scipy.linalg.solve_triangular(Rkk, Qk.T @ R[:, [pos for pos, _ in dep]], check_finite=False)
        for j, (_, col) in enumerate(dep):
            coef = coefs[:, j]
            top = np.argsort(-np.abs(coef))[:4]
            dependent.append(Dependency(names[col], [(names[kept[i]], float(coef[i])) for i in top
                                                     if abs(coef[i]) > 1e-3]))
    elif dep:
        dependent = [Dependency(names[col], []) for _, col in dep]
    keep = np.array(sorted(kept), dtype=int)
    s = scipy.linalg.svdvals(Rk, check_finite=False) if len(kept) else np.array([1.0])  # the singular values of Js[:, kept]
    return Identifiability(keep, dependent, float(s[0] / s[-1]), [names[i] for i in np.flatnonzero(zero)])


def correlations(cov: Array, names: list[str], top: int = 10) -> list[dict]:
    """The ``top`` strongest parameter correlations of a covariance matrix."""
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    C = cov / np.outer(sd, sd)
    iu = np.triu_indices(len(names), 1)
    vals = C[iu]
    order = np.argsort(-np.abs(vals))[:top]
    return [{"a": names[iu[0][k]], "b": names[iu[1][k]], "correlation": round(float(vals[k]), 4)} for k in order]


def fix_dependent(reg: Registry, ident: Identifiability) -> list[str]:
    """Deactivate the dependent and unobservable parameters of the registry's active set; returns their names."""
    act = reg.active_indices
    drop = np.setdiff1d(np.arange(len(act)), ident.keep)
    reg.active[act[drop]] = False
    return [reg.params[i].name for i in act[drop]]
