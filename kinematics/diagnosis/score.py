"""The score (Lagrange-multiplier) test: every candidate ranked from one Jacobian at the fitted model — the
drop of the training RSS a linearised refit on its columns, made orthogonal to the model's, would give, as a χ²
against the floor. Used by \"where\" (probes) and by each step of the search."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg.lapack

from ..effects import BY_NAME
from ..measurements import Dataset
from ..model import FlexibleModel
from ..residuals import Residuals, residuals
from ..spec import EFFECTS, make_instance
from ..threads import blas_threads
from ..transforms import Array
from ..validation import gross_errors
from .candidates import Candidate
from .floor import log10_chi2_sf


def _super_models(model: FlexibleModel, cands: list[Candidate]) -> list[tuple[FlexibleModel, list[Candidate]]]:
    """Group candidates into a few large models whose Jacobian columns hold every candidate's columns."""
    groups: list[dict[tuple[str, str], list[dict[str, str]]]] = []
    members: list[list[Candidate]] = []
    for c in (c for c in cands if c.location != "*"):
        key = (c.effect, c.location)
        merges = BY_NAME[c.effect].merge([c.options]) is not None
        gi = next((gi for gi, g in enumerate(groups) if key not in g or merges), None)
        if gi is None:
            groups.append({})
            members.append([])
            gi = len(groups) - 1
        groups[gi].setdefault(key, []).append(c.options)
        members[gi].append(c)
    for c in (c for c in cands if c.location == "*"):
        # its own super model: the effect at every location it covers
        groups.append({(c.effect, loc): [c.options_at(loc)] for loc in c.spread})
        members.append([c])
    out = []
    for g, mem in zip(groups, members, strict=True):
        insts = []
        for (effect, loc), opts in g.items():
            merged = BY_NAME[effect].merge(opts)
            insts.append(make_instance(effect, loc, merged if merged is not None else opts[0]))
        out.append((model.with_effects(insts), mem))
    return out


def _candidate_columns(sm: FlexibleModel, c: Candidate) -> np.ndarray:
    """Indices (into ``sm``'s registry) of a candidate's parameters: those its own instance declares."""
    reg = sm.registry
    out = []
    for inst in c.instances:
        own = {d.component for d in inst.kind.declare(sm.robot, inst)}
        out += [i for i in reg.select(c.effect, inst.location) if reg.params[i].component in own]
    return np.array(out, dtype=int)


def _projected_drop(X: Array, r: Array) -> tuple[float, int]:
    """|Qᵀr|² over the columns of the QR of ``X`` (unit-norm columns) whose pivot exceeds 1e-6, and their number —
    from the triangular factor of [X r] alone (its last column holds Qᵀr), Q never formed."""
    qr, _tau, _work, info = scipy.linalg.lapack.dgeqrf(np.asfortranarray(np.column_stack([X, r])), overwrite_a=True)
    if info != 0:
        raise np.linalg.LinAlgError(f"QR failed (LAPACK info {info})")
    n = min(qr.shape[0], X.shape[1])
    ok = np.abs(np.diag(qr)[:n]) > 1e-6
    return float(np.sum(qr[:n, X.shape[1]][ok] ** 2)), int(ok.sum())


LARGE_PRODUCT = 5e9
"""Multiply-adds above which a product of the score test runs on the diagnosis' threads (series A's step with a
1,000-knot table: 9,000 × 1,066 × 2,000 = 2·10¹⁰; below, threads cost more than they gain on a shared machine)."""


def score_candidates(model: FlexibleModel, train: Dataset, cands: list[Candidate], sigma: float,
                     res: Residuals | None = None, threads: int = 1) -> list[dict]:
    """Score (Lagrange-multiplier) test of every candidate at the fitted ``model`` (``res``: its residuals and
    Jacobian on ``train``, when at hand); best first. ``threads``: BLAS threads of the projections onto the
    model's columns (a fine table's thousand columns: the step's largest products)."""
    res = residuals(model, train) if res is None else res
    assert res.J is not None
    e3 = np.linalg.norm(res.r.reshape(-1, 3), axis=1)
    w = np.repeat(~gross_errors(e3), 3)
    r = res.r[w]
    Jb = res.J[w]
    Jb = Jb[:, np.linalg.norm(Jb, axis=0) > 0]
    with blas_threads(threads if Jb.shape[0] * Jb.shape[1] ** 2 > LARGE_PRODUCT else 1):
        Q, Rb = np.linalg.qr(Jb / np.linalg.norm(Jb, axis=0)) if Jb.shape[1] else (np.zeros((len(r), 0)), None)
    if Rb is not None:
        Q = Q[:, np.abs(np.diag(Rb)) > 1e-9]
    r_perp = r - Q @ (Q.T @ r)
    out: list[dict[str, Any]] = []
    for sm, mem in _super_models(model, cands):
        reg = sm.registry
        reg.active[:] = False
        new_idx = np.array([i for i, p in enumerate(reg.params) if (p.effect, p.location) not in
                            {(e.effect, e.location) for e in model.effects}], dtype=int)
        reg.active[new_idx] = True
        Jn = residuals(sm, train).J
        assert Jn is not None
        Jn = Jn[w]
        with blas_threads(threads if Q.shape[0] * Q.shape[1] * Jn.shape[1] > LARGE_PRODUCT else 1):
            Jp = Jn - Q @ (Q.T @ Jn)  # every column made orthogonal to the model's once; candidates share them
        pos = {int(i): k for k, i in enumerate(new_idx)}
        for c in mem:
            cols = [pos[int(i)] for i in _candidate_columns(sm, c) if int(i) in pos]
            if not cols:
                continue
            X = Jp[:, cols]
            nrm = np.linalg.norm(X, axis=0)
            X = X[:, nrm > 1e-12 * max(float(np.linalg.norm(Jn[:, cols])), 1e-300)]
            if X.shape[1] == 0:
                continue
            drop, k = _projected_drop(X / np.linalg.norm(X, axis=0), r_perp)
            if k == 0:
                continue
            mlogp = -log10_chi2_sf(drop / sigma**2, k)
            out.append({"candidate": c, "score": drop / sigma**2, "dof": k, "log10_p": -mlogp})
    # exactly equivalent columns score the same: then fewer parameters, then the earlier effect of the vocabulary
    out.sort(key=lambda s: (round(s["log10_p"], 2), s["dof"], EFFECTS.index(s["candidate"].effect)))
    return out
