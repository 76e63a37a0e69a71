"""Step 2, where: structure in the held-out residuals — joint, link and rail factors read in the directions
they move the targets (score tests of each effect's probe), axes, targets, time, temperature and the octant
of the volume by regression of the residual vectors on the factor."""

from __future__ import annotations

import numpy as np

from ..effects import REGISTRY
from ..measurements import Dataset
from ..model import FlexibleModel
from ..residuals import residuals
from ..transforms import Array
from ..validation import gross_errors
from .candidates import Candidate
from .floor import log10_chi2_sf
from .score import score_candidates


def _fit_factor(e: Array, B: Array, sigma: float) -> tuple[float, float, float]:
    """Fit residuals e (K, 3) on basis B (K, b) (with a constant); returns (strength, -log10 p, ESS [m²])."""
    K = len(e)
    X = np.column_stack([np.ones(K), B])
    X = X[:, np.linalg.norm(X, axis=0) > 0]
    coef, *_ = np.linalg.lstsq(X, e, rcond=None)
    fit = X @ coef
    # the constant alone is not a finding of this factor: measure against the mean-removed residual
    base = np.ones((K, 1)) @ e.mean(axis=0, keepdims=True)
    ess = float(np.sum((fit - base) ** 2))
    tss = float(np.sum(e**2))
    dof = 3 * (X.shape[1] - 1)
    if dof <= 0 or tss <= 0:
        return 0.0, 0.0, 0.0
    stat = ess / sigma**2
    return ess / tss, -log10_chi2_sf(stat, dof), ess


def where(model: FlexibleModel, data: Dataset, sigma: float, exclude: np.ndarray | None = None) -> list[dict]:
    """Ranked findings of structure in the residuals of ``data`` (see the module docstring).

    Joint, link and rail factors are read in the directions they move the targets (a score test of each
    factor's Jacobian columns against the residuals, orthogonal to the model's own columns); axes, targets,
    time, temperature and region by regressing the residual vectors on the factor.
    """
    r = model.robot
    e_all = residuals(model, data, jacobian=False).r.reshape(-1, 3)
    keep = ~gross_errors(np.linalg.norm(e_all, axis=1)) if exclude is None else ~exclude
    e = e_all[keep]
    op, ot = data.obs_pose[keep], data.obs_target[keep]
    out: list[dict] = []

    def record(factor: str, what: str, strength: float, mlogp: float) -> None:
        out.append({"factor": factor, "what": what, "strength": round(float(strength), 4),
                    "p_value": float(10 ** -mlogp) if mlogp < 300 else 0.0, "log10_p": round(-mlogp, 2)})

    def add(factor: str, what: str, B: Array) -> None:
        s, mlogp, _ = _fit_factor(e, B, sigma)
        record(factor, what, s, mlogp)

    K = len(e)
    for a, name in enumerate("xyz"):
        stat = float(np.sum(e[:, a] ** 2) / sigma**2)
        ms = float(np.mean(e[:, a] ** 2))
        record(name, f"residual along tracker {name}", max(0.0, 1 - sigma**2 / ms) if ms > 0 else 0.0,
               -log10_chi2_sf(stat, K))
    names = data.target_names
    for t in np.unique(ot):
        add(names[t], f"offset of target {names[t]}", (ot == t).astype(float)[:, None])
    # Joint and link factors, read in the directions they move the targets: the share of the residual that
    # each factor's Jacobian columns (made orthogonal to the model's own) explain — a score test per factor.
    probes: list[tuple[str, str, Candidate]] = []
    have = {(ef.effect, ef.location) for ef in model.effects}
    for j in r.joints:
        for eff in REGISTRY:
            probe = None if eff.hidden or (eff.name, j.name) in have else eff.probe(j)
            if probe is not None:
                probes.append((j.name, probe[0], Candidate(eff.name, j.name, probe[1])))
    if probes:
        rss = float(np.sum(e**2))
        by_label = {s["candidate"].label: s for s in score_candidates(model, data, [c for _, _, c in probes], sigma)}
        for factor, what, c in probes:
            s = by_label.get(c.label)
            if s is not None:
                record(factor, what, min(s["score"] * sigma**2 / rss, 1.0), -s["log10_p"])
    q = data.q[op]
    for k, j in enumerate(r.joints):
        if j.kind == "prismatic":
            sp = (q[:, k] - j.lower) / max(j.upper - j.lower, 1e-9)
            hats = np.maximum(0, 1 - np.abs(sp[:, None] * 10 - np.arange(11)[None]))
            add(j.name, f"residual against the {j.name} position (rail shape: cubic + 11-knot map)",
                np.column_stack([sp, sp**2, sp**3, hats[:, 1:]]))
    if data.time_s is not None:
        t = data.time_s[op]
        t = (t - t.mean()) / max(t.std(), 1e-9)
        add("time_s", "time since collection start (linear, quadratic)", np.column_stack([t, t**2]))
    if data.temp_c is not None:
        c = data.temp_c[op]
        if np.ptp(c) > 1e-6:
            c = (c - c.mean()) / max(c.std(), 1e-9)
            add("temp_c", "temperature (linear, quadratic)", np.column_stack([c, c**2]))
    tcp = FlexibleModel(r, []).predict(data.q, frame="world").points[op, -1]
    med = np.median(tcp, axis=0)
    octant = ((tcp > med) * np.array([1, 2, 4])).sum(axis=1)
    add("region", "octant of the volume (TCP about its median)",
        np.column_stack([(octant == o).astype(float) for o in range(1, 8)]))
    # most significant first (a χ² that weighs each factor's explained share by its degrees of freedom); the
    # per-axis findings, which restate the size of the gap in each direction, after the factors that locate it
    out.sort(key=lambda f: (f["factor"] in ("x", "y", "z"), f["log10_p"], -f["strength"]))
    return out
