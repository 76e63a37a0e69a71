"""Diagnosis of the sim-to-real gap: where it lies, which unmodelled effect causes it, how far it shrinks.

1. **Gap** — calibrate the current model (what the "sim" believes) and compare its held-out RMS with the noise
   floor. The floor comes from the data where it can: the targets on one rigid end effector keep their mutual
   distances whatever the robot does, so the scatter of each distance about its mean is pure measurement noise
   (σ_axis = σ_distance / √2); the 3D floor is √3 σ_axis. Otherwise the given noise sigma (σ per axis) is used.
2. **Where** — structure in the held-out residuals. Joint, link and rail factors are read in the directions
   they move the targets: each effect's ``where`` probe (eccentricity, harmonics 2–8 and a 9-knot map of each
   revolute joint, the gravity torque and link load of every joint, the rail's straightness and local
   anomalies) is a score test of its Jacobian columns, made orthogonal to the model's, against the residuals.
   Axes, targets, the rail position, time, temperature and the octant of the volume are read by regressing
   the residual vectors on the factor. A finding's strength is the share of the residual sum of squares it
   explains, its significance the χ² of the explained sum against the noise floor.
3. **Which** — every effect of the vocabulary not in the model, at every location, with its size searched
   (harmonic orders 2…60 one by one, error-map knots 5/9/17, each compliance entry, rail maps of 11/21/41 knots)
   is a candidate (each effect says which sizes to try), and so are effects sized from the training data: a fine
   transmission-error table with knots every 5 / 2.5 / 1.5° over the angles the poses cover (where there are
   enough poses per knot), at one joint or at every joint at once. A score (Lagrange-multiplier) test ranks them
   cheaply: the drop of the training residual sum of squares that a linearised refit on the candidate's
   Jacobian columns, made orthogonal to the model's, would give, as a χ² against the floor. The best few are
   fitted (the MAP least squares, from the model's values: one Gauss–Newton step on the model's Jacobian, which
   the candidates share, with only their own columns evaluated; walked to convergence by geodesic-accelerated
   Levenberg–Marquardt when that step is not linear), the weight of a candidate's prior (a table's smoothness)
   chosen by k-fold cross-validation over the training poses (:mod:`kinematics.crossval`); the chosen one is
   walked to convergence and refitted by the solver (robust, identifiability first). One is kept when its
   likelihood-ratio χ² (on its effective parameters) beats a Bonferroni-corrected threshold *and* it lowers the
   cross-validated RMS by ``min_gain``, so noise never "finds" an effect; among those within 2 % of the best,
   the lowest BIC, then the fewest parameters. Repeat until the cross-validated residual sits at the floor or nothing
   significant helps. **Only training poses choose**: the held-out poses are scored for the report, never used
   for a decision, so the reported shrink is what the diagnosis would deliver on new poses.
4. **How far** — held-out RMS before and after each added effect, the share of the gap it closes, and what
   remains against the floor; a significant gap nothing explains is reported ``unexplained`` with where it lies.
   What is left is split (:mod:`kinematics.breakdown`) into the tracker's noise, the robot's repeatability
   (repeated configurations), a time/temperature part, a pose-dependent part outside the vocabulary (bounded by a
   cross-validated regressor on the joint angles, with where it lies) and the rest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.special
import scipy.stats

from .breakdown import describe, remaining_breakdown
from .calibrate import Calibration, calibrate, refit_tracker
from .crossval import System, WeightFit, cv_rms, fit_weights, gram, hat_trace, linearise, pose_folds, sparse, with_weights
from .effects import BY_NAME, REGISTRY
from .identifiability import fix_unidentifiable
from .measurements import Dataset
from .model import FlexibleModel
from .residuals import Residuals, residuals
from .robot import Robot
from .solver import Cancelled, SolveOptions, solve
from .spec import EFFECTS, EffectInstance, locations, make_instance, parse_spec, sort_instances
from .tape import parallel_kernels
from .threads import blas_threads, limit_blas_threads
from .transforms import Array
from .validation import gross_errors

AT_FLOOR = 1.15
"""Held-out RMS within this factor of the noise floor counts as at the floor."""

Progress = Callable[[float, str], None]


class NoNoiseFloor(ValueError):
    """The data cannot give the noise floor (fewer than two independently measured targets per pose) and no
    noise sigma was given."""


NOISE_MM_MAX = 10.0
"""Largest σ per axis a user may give [mm] (``--noise-mm``, ``noise_mm``): the fits refuse a training RMS above
10 mm as absurd."""


@dataclass
class DiagnoseOptions:
    noise_mm: float | None = None
    """σ per axis [mm] when the data cannot give the floor (fewer than two independent targets)."""
    max_steps: int = 6
    refit_top: int = 4
    alpha: float = 1e-3
    """Family-wise false-alarm rate of one step (Bonferroni over the candidates)."""
    min_gain: float = 0.01
    """A kept effect must lower the cross-validated RMS over the training poses by at least this fraction."""
    harmonic_orders: tuple[int, int] = (2, 60)
    map_knots: tuple[int, ...] = (5, 9, 17)
    anomaly_knots: tuple[int, ...] = (11, 21, 41)
    folds: int = 5
    """k of the k-fold cross-validation over training poses that chooses effects and prior weights."""
    cv_seed: int = 0
    data_sized: bool = True
    """Also propose effects sized from the training data (fine transmission tables over the exercised range,
    one joint or every joint at once)."""
    engine: Any = None
    """An executor (:mod:`kinematics.engine`) the candidate refits of a step run on (None: in this process)."""
    threads: int = 1
    """Threads this process computes on: the compiled chain kernel splits the observed rows' Jacobian over them
    (:func:`kinematics.tape.parallel_kernels`) and the score test's large products run on as many BLAS threads
    (:func:`kinematics.threads.blas_threads`). The same results on any number (each pose alone; the products
    to rounding). 1 in the server's job processes (several jobs share the cores); the ``cockpit diagnose``
    command: the CPUs it may run on."""
    holdout_tracker: str = "same"
    """``refit``: the held-out poses were measured from another tracker station (another day): every held-out
    figure is taken after fitting only the tracker frame again on them (the robot's parameters kept)."""


@dataclass
class Candidate:
    effect: str
    location: str
    """A location, or ``*``: the effect at every location at once (a robot-wide effect such as thermal growth)."""
    options: dict[str, str] = field(default_factory=dict)
    spread: tuple[str, ...] = ()
    """For ``*``: the locations it covers."""
    per_location: dict[str, dict[str, str]] = field(default_factory=dict)
    """For ``*``: options that differ by location (a table's range), over ``options``."""

    def options_at(self, loc: str) -> dict[str, str]:
        return {**self.options, **self.per_location.get(loc, {})}

    @property
    def instance(self) -> EffectInstance:
        return make_instance(self.effect, self.location, self.options)

    @property
    def instances(self) -> list[EffectInstance]:
        if self.location == "*":
            return [make_instance(self.effect, loc, self.options_at(loc)) for loc in self.spread]
        return [self.instance]

    @property
    def label(self) -> str:
        if self.location == "*":
            o = ";".join(f"{k}={v}" for k, v in sorted(self.options.items()))
            return f"{self.effect}@*" + (f"({o})" if o else "")
        return self.instance.label


def log10_chi2_sf(x: float, k: int) -> float:
    """log10 of the χ² survival function, finite far into the tail (where the p-value underflows)."""
    v = float(scipy.stats.chi2.logsf(x, k))
    if not np.isfinite(v):
        # tail asymptote of the regularised upper gamma function
        a, z = k / 2.0, x / 2.0
        v = -z + (a - 1) * np.log(z) - float(scipy.special.gammaln(a))
    return v / np.log(10)


# ---------------------------------------------------------------------------------------------- noise floor
def noise_floor(data: Dataset) -> tuple[float | None, int]:
    """σ per axis [m] from the scatter of the targets' mutual distances, and the number of pairs used.

    Pairs whose distance never varies (targets derived from others, like the 6-D files' TX/TY) are skipped."""
    by_pose: dict[int, dict[int, Array]] = {}
    for k in range(data.n_obs):
        by_pose.setdefault(int(data.obs_pose[k]), {})[int(data.obs_target[k])] = data.xyz[k]
    pairs: dict[tuple[int, int], list[float]] = {}
    for obs in by_pose.values():
        ts = sorted(obs)
        for i, a in enumerate(ts):
            for b in ts[i + 1:]:
                pairs.setdefault((a, b), []).append(float(np.linalg.norm(obs[a] - obs[b])))
    num, den, used = 0.0, 0, 0
    for d in pairs.values():
        if len(d) < 5:
            continue
        d_arr = np.asarray(d)
        # a robust spread (MAD): a mis-seated SMR must not inflate the floor
        mad = 1.4826 * np.median(np.abs(d_arr - np.median(d_arr)))
        if mad < 1e-7:
            continue
        keep = np.abs(d_arr - np.median(d_arr)) < 5 * mad
        num += float(np.var(d_arr[keep], ddof=1)) * (int(keep.sum()) - 1)
        den += int(keep.sum()) - 1
        used += 1
    if den < 10:
        return None, used
    return float(np.sqrt(num / den / 2.0)), used


# ---------------------------------------------------------------------------------------------- where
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


# ---------------------------------------------------------------------------------------------- candidates
def candidates(model: FlexibleModel, opts: DiagnoseOptions) -> list[Candidate]:
    """Every effect of the vocabulary not in ``model``, at every location, with its sizes."""
    r = model.robot
    have = {(e.effect, e.location) for e in model.effects}
    out: list[Candidate] = []
    for effect in EFFECTS:
        for loc in locations(r, effect):
            if (effect, loc) not in have:
                out += [Candidate(effect, loc, o) for o in BY_NAME[effect].candidates(r, loc, opts)]
    # robot-wide: an effect at every location at once (thermal growth of every link)
    for effect in (e.name for e in REGISTRY if e.robot_wide and not e.hidden):
        free = tuple(loc for loc in locations(r, effect) if (effect, loc) not in have)
        if len(free) > 1:
            out.append(Candidate(effect, "*", {}, free))
    return out


def data_candidates(model: FlexibleModel, train: Dataset) -> list[Candidate]:
    """Effects sized from the training data (:meth:`Effect.data_candidates`): at each free joint, and for each
    size the effect at every such joint at once (options that differ by joint, like a table's range, per joint)."""
    r = model.robot
    have = {(e.effect, e.location) for e in model.effects}
    out: list[Candidate] = []
    for eff in REGISTRY:
        if eff.hidden:
            continue
        valid = set(locations(r, eff.name))
        per_joint: dict[str, list[dict[str, str]]] = {}
        for k, j in enumerate(r.joints):
            if j.name in valid and (eff.name, j.name) not in have:
                sizes = eff.data_candidates(j, train.q[:, k])
                if sizes:
                    per_joint[j.name] = sizes
                    out += [Candidate(eff.name, j.name, o) for o in sizes]
        if len(per_joint) < 2:
            continue
        for i in range(max(len(v) for v in per_joint.values())):
            at = {loc: v[min(i, len(v) - 1)] for loc, v in per_joint.items()}
            shared = {k: v for k, v in next(iter(at.values())).items() if all(o.get(k) == v for o in at.values())}
            out.append(Candidate(eff.name, "*", shared, tuple(at),
                                 {loc: {k: v for k, v in o.items() if k not in shared} for loc, o in at.items()}))
    return out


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


# ---------------------------------------------------------------------------------------------- diagnose
def _rms(model: FlexibleModel, data: Dataset) -> float:
    e = np.linalg.norm(residuals(model, data, jacobian=False).r.reshape(-1, 3), axis=1)
    e = e[~gross_errors(e)]
    return float(np.sqrt(np.mean(e**2)))


def _rss(model: FlexibleModel, data: Dataset) -> float:
    return _rss_of(residuals(model, data, jacobian=False).r)


def _rss_of(r: Array) -> float:
    """Residual sum of squares [m²] of stacked residuals (K·3,), gross errors left out."""
    e = r.reshape(-1, 3)
    return float(np.sum(e[~gross_errors(np.linalg.norm(e, axis=1))] ** 2))


@dataclass
class Diagnosis:
    report: dict
    model: FlexibleModel
    """The final model: the baseline plus the added effects, calibrated."""
    baseline: FlexibleModel
    """The current model as calibrated at the start."""


def _sigma(train: Dataset, opts: DiagnoseOptions) -> tuple[float, str]:
    """σ per axis [m] of a reading and where it comes from."""
    sigma, n_pairs = noise_floor(train)
    source = f"target distances ({n_pairs} pairs)"
    if opts.noise_mm is not None:
        sigma, source = opts.noise_mm / 1000.0, "given noise sigma"
    if sigma is None:
        raise NoNoiseFloor("the noise floor cannot be estimated from these data (fewer than two independently "
                           "measured targets per pose): give the noise sigma (σ per axis of a reading, mm)")
    return sigma, source


def _penalty_weights(robot: Robot, insts: list[EffectInstance], m: FlexibleModel) -> dict[str, float]:
    """Name → weight of the penalties the instances declare (as placed in ``m``)."""
    return {p.name: p.weight for inst in insts for p in inst.kind.penalties(robot, inst, m.indices(inst))}


DAMPING = (1e-6, 1e-4, 1e-2, 1.0)
"""Marquardt's λ (on diag of the normal matrix) a candidate's step tries in turn until it lowers the objective."""
LINEAR_TOL = 1e-3
"""A candidate's fit has converged when the training RSS a step reaches is within this fraction of the RSS its
linearisation promised — the model is linear over the step, so that linearisation's figures describe the model
reached — and a step from there promises less than this fraction of the objective (:func:`_promises_more`)."""


@dataclass
class _Base:
    """The step's calibrated model linearised once at its values: what every candidate's fit starts from."""

    model: FlexibleModel
    res: Residuals
    """Its training residuals and Jacobian (active columns)."""
    rss: float
    """Its training residual sum of squares [m²] (gross errors left out)."""
    k: float
    """Its effective number of parameters."""
    promise: float = 0.0
    """The decrease of the MAP objective [m²] a Gauss–Newton step from it promises (:func:`_promise`): ~0 at a
    fit; what a walk that stopped on a curved valley leaves."""


def _linearise(model: FlexibleModel, train: Dataset, sigma: float) -> _Base:
    res = residuals(model, train)
    assert res.J is not None
    return _Base(model, res, _rss_of(res.r), _effective(model, res.J, sigma), _promise(model, train, sigma, res))


def _promise(m: FlexibleModel, train: Dataset, sigma: float, res: Residuals) -> float:
    """gᵀA⁻¹g of the MAP objective at ``m`` (residuals and Jacobian ``res``): what a Gauss–Newton step promises."""
    s = linearise(m, train, np.zeros(train.n_poses, dtype=int), sigma, res, rows=False)
    return -float(s.g @ s.step(s.A, s.g)) if s.n else 0.0


def _start(base: _Base, m: FlexibleModel, train: Dataset) -> Residuals:
    """``m`` (the base with a candidate's effects, its new parameters at their start values) linearised at its
    values: the base's Jacobian columns as they are, only the new parameters' columns evaluated. When the new
    effects move the targets at their start (the residuals differ from the base's), the full evaluation."""
    reg, breg = m.registry, base.model.registry
    act = reg.active.copy()
    old = np.array([p.name in breg for p in reg.params], dtype=bool)
    reg.active[:] = act & ~old
    try:
        own = residuals(m, train)
    finally:
        reg.active[:] = act
    assert own.J is not None and base.res.J is not None
    if not np.allclose(own.r, base.res.r, rtol=0.0, atol=1e-12):
        return residuals(m, train)
    col = np.cumsum(act) - 1
    bcol = np.cumsum(breg.active) - 1
    shared = np.flatnonzero(act & old)
    J = np.empty((len(own.r), int(act.sum())))
    J[:, col[act & ~old]] = own.J
    J[:, col[shared]] = base.res.J[:, bcol[[breg.index(reg.params[i].name) for i in shared]]]
    return Residuals(base.res.r, J)


def _prior_alternatives(m: FlexibleModel, c: Candidate) -> tuple[list[Candidate], list[dict[str, float]]]:
    """The candidate at each prior weight its effect offers (:attr:`Effect.prior_grid`), with the penalty weights
    each sets; the candidate alone (its own weights) when there is none."""
    eff = BY_NAME[c.effect]
    if eff.prior_grid is None:
        return [c], [{}]
    key, grid = eff.prior_grid
    alts = [replace(c, options={**c.options, key: v},
                    per_location={loc: {**o, key: v} for loc, o in c.per_location.items()}) for v in grid]
    return alts, [_penalty_weights(m.robot, a.instances, m) for a in alts]


def _set_weights(m: FlexibleModel, weights: dict[str, float]) -> None:
    for pen in m.registry.penalties:
        pen.weight = weights.get(pen.name, pen.weight)


def _objective(m: FlexibleModel, r: Array, sigma: float) -> float:
    """The MAP least-squares objective at ``m``'s values whose residuals are ``r``: RSS + σ² |prior rows|²."""
    pr = m.registry.prior_rows()[0]
    return _rss_of(r) + sigma**2 * float(pr @ pr)


def _fit_candidate(base: _Base, c: Candidate, train: Dataset, sigma: float, folds: np.ndarray
                   ) -> tuple[FlexibleModel, Candidate, WeightFit, float]:
    """One candidate fitted from the base model's values on the MAP least squares (its prior's penalties in it),
    the prior weight chosen by k-fold cross-validation over the training poses
    (:func:`kinematics.crossval.fit_weights`). First one Gauss–Newton step from the base's linearisation, which
    reuses the base's Jacobian (:func:`_start`: only the candidate's own columns are evaluated); a step that would
    raise the objective is damped (Marquardt, :data:`DAMPING`). When the undamped step reaches the RSS it promised
    (:data:`LINEAR_TOL`) and a Gauss–Newton step from there promises no more (:func:`_promises_more`: the candidate
    enters linearly), that is its fit. Otherwise (a large table, a missing rigid transform: far from
    linear from the base; an all-joint table on series D's 316 poses, linear along its first step and 30 % of the
    RSS short of its fit) the fit is walked to convergence (:func:`_accelerated_fit`) and the weight chosen again
    there, until it stays. Returns the fitted model (the candidate's effects at the
    chosen weight), the candidate, the figures of the last linearisation and the training RSS at the model's
    values. Module level: what an executor's workers run."""
    limit_blas_threads()
    m = base.model.with_effects(c.instances)
    alts, weights = _prior_alternatives(m, c)
    own = {p.name: p.weight for p in m.registry.penalties if p.name in weights[0]}
    res = _start(base, m, train)
    sys_ = linearise(m, train, folds, sigma, res)
    fits = fit_weights(m, train, folds, sigma, weights, system=sys_)
    b = int(np.argmin([f.cv_rms for f in fits]))
    A, g = with_weights(m, sys_, sigma, weights[b])
    _set_weights(m, weights[b])
    rss = _damped_step(m, train, sigma, sys_, (A, g), res)
    here = residuals(m, train) if rss is not None else None  # the linear step's end: checked, walked on from
    if here is not None and _promises_more(base, m, train, sigma, here):
        rss = None  # linear along its step, yet not the fit (the Jacobian turns there): walked on, weights again
    for _ in range(3):
        if rss is not None:
            break
        _accelerated_fit(m, train, sigma, here if here is not None else residuals(m, train))
        here = None
        res = residuals(m, train)
        fits = fit_weights(m, train, folds, sigma, weights, res)
        b_new = int(np.argmin([f.cv_rms for f in fits]))
        if b_new == b:
            rss = _rss_of(res.r)
        b = b_new
        _set_weights(m, weights[b])
    if rss is None:
        rss = _rss(m, train)
    if weights[b] != own:  # the model with the chosen weight's effects (its options in the labels)
        m = m.with_effects(alts[b].instances)
        _set_weights(m, weights[b])
    return m, alts[b], fits[b], rss


def _promises_more(base: _Base, m: FlexibleModel, train: Dataset, sigma: float, res: Residuals) -> bool:
    """Whether ``m`` (a candidate after its linear step) is short of its fit: the decrease a Gauss–Newton step from
    its own linearisation promises (:func:`_promise`), beyond what one from the base promised, exceeds
    :data:`LINEAR_TOL` of the objective — the tolerance of the linearity test, 20 times below the least gain a step
    must bring. Along a curved valley of near-dependent parameters the step is linear and still stops short
    (series D's all-joint table: by 30 % of the RSS); the walk's damped steps would crawl there, the promise does
    not. The base's own promise (a walk stops on such a valley when its steps gain less than :data:`WALK_TOL`) is
    not the candidate's to make up. ``res``: the residuals and Jacobian at ``m``'s values."""
    return _promise(m, train, sigma, res) - base.promise > LINEAR_TOL * _objective(m, res.r, sigma)


def _damped_step(m: FlexibleModel, train: Dataset, sigma: float, sys_: System, normal: tuple[Array, Array],
                 res: Residuals) -> float | None:
    """One Gauss–Newton step of ``m`` on its linearisation ``sys_`` (normal matrix and gradient ``normal``),
    damped as far as needed to lower the objective. The training RSS reached when the step was linear (or no step
    helps: the values are the fit); None when it was not, or had to be damped (``m`` moved there: the fit is to be
    walked on — a damped step can be linear too, but it stops short of the linearisation's minimum: on series D
    the all-joint table's damped step reached 3.98e-5 m², the walk goes on to 2.83e-5)."""
    reg = m.registry
    x0, f0 = reg.get_active(), _objective(m, res.r, sigma)
    for lam in DAMPING:
        d = sys_.step(*normal, lam)
        reg.set_active(x0 + d)
        r1 = residuals(m, train, jacobian=False).r
        if _objective(m, r1, sigma) <= f0:
            if lam != DAMPING[0]:
                return None
            # linear: on the system's rows, the RSS it promised (on the rows beyond 6 robust σ at the new values
            # the RSS is lower: the better a candidate, the more readings it leaves out as gross errors)
            same = float(np.sum((r1 if sys_.keep is None else r1[sys_.keep]) ** 2))
            return _rss_of(r1) if abs(same - sys_.rss(d)) <= LINEAR_TOL * same else None
    reg.set_active(x0)
    return _rss_of(res.r)


def _record(s: dict, m2: FlexibleModel, c: Candidate, fit: WeightFit, rss1: float, base: _Base, train: Dataset,
            hold: Callable[[FlexibleModel], float], sigma: float) -> dict:
    """What a fitted candidate gives: its likelihood ratio against the base (effective parameters), BIC, the
    cross-validated RMS over the training poses (what the choice uses) and, for the report only, the held-out RMS."""
    k = max(fit.n_effective - base.k, 1.0)
    mlogp = -log10_chi2_sf(max(base.rss - rss1, 0.0) / sigma**2, max(int(round(k)), 1))
    n_res = 3 * train.n_obs
    bic = n_res * np.log(max(rss1, 1e-300) / n_res) + k * np.log(n_res)
    reg = m2.registry
    n_par = int(sum(reg.active[reg.select(c.effect, inst.location)].sum() for inst in c.instances))
    return {"bic": float(bic), "effect": c.effect, "location": c.location, "options": c.options,
            "label": c.label, "score_log10_p": round(s["log10_p"], 2), "log10_p": round(-mlogp, 2),
            "p_value": float(10 ** -mlogp), "cv_rms_mm": fit.cv_rms * 1e3,
            "holdout_rms_mm": hold(m2) * 1e3, "n_parameters": n_par, "n_effective": round(k, 1),
            "rss_over_noise": float(rss1 / max((n_res - fit.n_effective) * sigma**2, 1e-300)),
            "_model": m2, "_candidate": c, "_score": s}


def _refit_best(base: _Base, train: Dataset, hold: Callable[[FlexibleModel], float], scored: list[dict],
                sigma: float, opts: DiagnoseOptions, folds: np.ndarray,
                should_stop: Callable[[], bool] | None) -> list[dict]:
    """Fit the best-scored candidates (one per effect and location, at most ``refit_top``), each with its prior
    weight chosen by cross-validation (:func:`_fit_candidate`) — on ``opts.engine`` when one is given (they are
    independent); their cross-validated RMS over the training poses is what the choice uses. The held-out RMS is
    computed for the report only."""
    picked: list[dict] = []
    seen: set[tuple[str, str]] = set()
    for s in scored:
        c = s["candidate"]
        if (c.effect, c.location) not in seen and len(picked) < opts.refit_top:
            seen.add((c.effect, c.location))
            picked.append(s)
    if should_stop and should_stop():
        raise Cancelled("diagnosis cancelled")
    items = [(base, s["candidate"], train, sigma, folds) for s in picked]
    if opts.engine is None:
        fits = [_fit_candidate(*it) for it in items]
    else:
        got = dict(opts.engine.map_unordered(_fit_candidate, items))
        fits = [got[i] for i in range(len(items))]
    return [_record(s, *fit, base, train, hold, sigma) for s, fit in zip(picked, fits, strict=True)]


WALK_STEPS = 60
"""Cap on the accelerated Levenberg–Marquardt steps of the chosen candidate's fit."""
WALK_TOL = 1e-6
"""The chosen candidate's fit has converged when a step lowers the objective by less than this fraction."""


def _chol(A: Array) -> Callable[[Array], Array]:
    """A solver of the symmetric positive (semi-)definite system A x = b, A scaled to unit diagonal first."""
    scale = np.sqrt(np.maximum(np.diag(A), 1e-300))
    As = A / scale[:, None] / scale[None, :]
    As[np.diag_indices_from(As)] += 1e-10
    try:
        cf = scipy.linalg.cho_factor(As, check_finite=False)
        return lambda b: np.asarray(scipy.linalg.cho_solve(cf, b / scale, check_finite=False)) / scale
    except (np.linalg.LinAlgError, ValueError):
        return lambda b: np.asarray(np.linalg.lstsq(As, b / scale, rcond=1e-12)[0]) / scale


def _accelerated_fit(m: FlexibleModel, train: Dataset, sigma: float, res: Residuals) -> None:
    """``m`` fitted in place (the MAP least squares of :func:`_fit_candidate`) from its values, whose residuals
    and Jacobian are ``res``, by Levenberg–Marquardt with geodesic acceleration (Transtrum, Machta & Sethna,
    Phys. Rev. E 83, 036701, 2011): the step v of the damped normal equations plus half the second-order
    correction a = −(A + λD)⁻¹ Jᵀ r_vv, r_vv the residuals' second directional derivative along v (one evaluation
    without Jacobian at x + h v), kept while |a| ≤ |v| · 3/8 (D-norms). A curved valley of near-dependent
    parameters — a table whose mean and slope trade against joint offsets and link geometry — is then followed
    in a dozen steps, where plain damping crawls it in fifty."""
    reg, lam, h = m.registry, 1e-6, 0.1
    whole = np.zeros(train.n_poses, dtype=int)
    for _ in range(WALK_STEPS):
        keep = np.repeat(~gross_errors(np.linalg.norm(res.r.reshape(-1, 3), axis=1)), 3)
        assert res.J is not None
        J, r = (res.J, res.r) if keep.all() else (res.J[keep], res.r[keep])
        lin = linearise(m, train, whole, sigma, res, rows=False)
        x0, f0, dn = reg.get_active(), _objective(m, res.r, sigma), np.sqrt(np.diag(lin.A))
        for _inner in range(20):
            solve_ = _chol(lin.A + lam * np.diag(np.diag(lin.A)))
            v = -solve_(lin.g)
            reg.set_active(x0 + h * v)
            r_vv = (2.0 / h) * ((residuals(m, train, jacobian=False).r[keep] - r) / h - J @ v)
            a = -solve_(J.T @ r_vv)
            reg.set_active(x0 + v + 0.5 * a)
            r1 = residuals(m, train, jacobian=False).r
            f1 = _objective(m, r1, sigma)
            if f1 < f0 and 2.0 * np.linalg.norm(a * dn) <= 0.75 * np.linalg.norm(v * dn):
                lam = max(lam / 3.0, 1e-15)
                break
            reg.set_active(x0)
            lam *= 4.0
        else:
            return
        if f0 - f1 < WALK_TOL * f1:
            return
        res = residuals(m, train)


def _settled(model: FlexibleModel, train: Dataset, sigma: float) -> FlexibleModel:
    """A copy of ``model`` fitted on the candidates' objective (:func:`_accelerated_fit`: the MAP least squares,
    gross errors left out) from its values — the base every candidate of a step is fitted from. The step's model
    comes from the solver (robust: Huber weights, outliers flagged), whose optimum is not that objective's: from
    it, every candidate's first step would also move every parameter of the model to the other optimum (a
    1,000-knot table: far from linear, so each candidate walked; and the likelihood ratio credited each candidate
    with that move). From the settled model a candidate's step moves what it adds. The first step's (later steps
    start from the chosen candidate's least-squares fit, kept by :func:`_solve_chosen`)."""
    out = model.with_effects([])
    _accelerated_fit(out, train, sigma, residuals(out, train))
    return out


def _solve_chosen(t: dict, base: _Base, train: Dataset, hold: Callable[[FlexibleModel], float], sigma: float,
                  folds: np.ndarray, should_stop: Callable[[], bool] | None) -> dict:
    """The chosen candidate's model walked on from its fit to convergence (:func:`_accelerated_fit`: a fit that
    stopped after one linear step may sit in a curved valley of near-dependent parameters) and fitted by the solver
    from there (robust, identifiability first), its figures again at that fit: the model the next step starts from
    and the report describes. ``_settled`` in the record: a copy of the walked model, at the candidates' optimum
    (what :func:`_settled` would walk the solver's model back to), for the next step's candidates — None when the
    solver fixed parameters the copy has free."""
    m2 = t["_model"]
    _accelerated_fit(m2, train, sigma, residuals(m2, train))
    walked = m2.with_effects([])
    fixed = solve(m2, train, SolveOptions(sigma_ref=sigma, damping=1e-12), should_stop=should_stop).fixed
    fit = fit_weights(m2, train, folds, sigma, [{}])[0]
    out = _record(t["_score"], m2, t["_candidate"], fit, _rss(m2, train), base, train, hold, sigma)
    out["_settled"] = None if fixed else walked
    return out


def _effective(model: FlexibleModel, J: Array, sigma: float) -> float:
    """Effective number of fitted parameters (the active count, less what priors pin: trace of the hat matrix)
    from the model's Jacobian ``J``."""
    reg = model.registry
    n_act = int(reg.active.sum())
    if not reg.has_prior:
        return float(n_act)
    _, G = reg.prior_rows()
    D = gram(sparse(J)) / sigma**2
    return hat_trace(D + gram(sparse(G)), D)


def _choose(ok: list[dict]) -> dict:
    """Of the candidates within 2 % of the best cross-validated RMS, the lowest BIC on the training data (fit
    against effective parameters); BIC differences below 2 are no evidence (Kass & Raftery): among those the
    fewest parameters, then the earlier effect of the vocabulary (offsets and geometry before flexibility and
    maps) — a stand-in with more parameters is not bought with an insignificant gain."""
    lowest = min(t["cv_rms_mm"] for t in ok)
    near = [t for t in ok if t["cv_rms_mm"] <= lowest * 1.02]
    min_bic = min(t["bic"] for t in near)
    near = [t for t in near if t["bic"] <= min_bic + 2.0]
    return min(near, key=lambda t: (t["n_parameters"], EFFECTS.index(t["effect"]), t["bic"]))


def _verdict(steps: list[dict], base_hold: float, current_hold: float, floor: float, where_after: list[dict]) -> dict:
    if not steps:
        status = "none" if base_hold <= AT_FLOOR * floor else "unexplained"
    else:
        status = "explained" if current_hold <= AT_FLOOR * floor else "partly_explained"
    verdict = {"status": status, "remaining_rms_mm": current_hold * 1e3, "remaining_vs_floor": current_hold / floor,
               "baseline_vs_floor": base_hold / floor}
    if status in ("unexplained", "partly_explained"):
        verdict["unexplained_where"] = [f for f in where_after if f["log10_p"] < -6 and f["strength"] > 0.02][:5]
    if steps and current_hold > base_hold:
        verdict["warning"] = (f"the added effects raise the held-out RMS ({base_hold * 1e3:.4f} → "
                              f"{current_hold * 1e3:.4f} mm): what the training poses chose does not carry over to "
                              "the held-out poses (too few training poses, or the held-out set measured on another "
                              "day or outside the training poses' joint ranges); use the current model")
    return verdict


def diagnose(robot: Robot, train: Dataset, hold: Dataset, spec: str | list[EffectInstance],
             opts: DiagnoseOptions | None = None, progress: Progress | None = None,
             should_stop: Callable[[], bool] | None = None) -> Diagnosis:
    """Diagnose the gap between ``spec`` (the current model) and the measurements (see the module docstring).

    Effects and prior weights are chosen on ``train`` alone (score tests, likelihood ratios and k-fold
    cross-validation over its poses); ``hold`` is only scored, for the report."""
    opts = opts or DiagnoseOptions()
    with parallel_kernels(opts.threads):
        return _diagnose(robot, train, hold, spec, opts, progress, should_stop)


def _diagnose(robot: Robot, train: Dataset, hold: Dataset, spec: str | list[EffectInstance], opts: DiagnoseOptions,
              progress: Progress | None, should_stop: Callable[[], bool] | None) -> Diagnosis:
    def say(frac: float, msg: str) -> None:
        if progress:
            progress(frac, msg)

    sigma, floor_source = _sigma(train, opts)
    floor = float(np.sqrt(3) * sigma)
    insts = parse_spec(robot, spec) if isinstance(spec, str) else list(spec)
    if opts.holdout_tracker not in ("same", "refit"):
        raise ValueError(f"holdout_tracker must be 'same' or 'refit', got {opts.holdout_tracker!r}")

    def seen_by_hold(m: FlexibleModel) -> FlexibleModel:
        return refit_tracker(m, hold) if opts.holdout_tracker == "refit" else m

    def hold_rms(m: FlexibleModel) -> float:
        return _rms(seen_by_hold(m), hold)

    say(0.02, "calibrating the current model")
    cal = calibrate(FlexibleModel(robot, insts), train, None, should_stop=should_stop)
    folds = pose_folds(train, opts.folds, opts.cv_seed)
    base_hold, base_cv = hold_rms(cal.model), cv_rms(cal.model, train, folds, sigma)
    model, held = _hold_near_dependent(cal.model, train, sigma)
    say(0.15, "looking for structure in the held-out residuals")
    where_before = where(seen_by_hold(model), hold, sigma)
    cands = candidates(model, opts) + (data_candidates(model, train) if opts.data_sized else [])
    n_candidates = len(cands)
    model, steps, ranked_first, current_hold, rejected = _search(model, train, hold_rms, cands, sigma, floor, opts,
                                                                 folds, (base_cv, base_hold), say, should_stop)
    say(0.93, "final residual structure and what is left")
    final_hold = seen_by_hold(model)
    where_after = where(final_hold, hold, sigma)
    verdict = _verdict(steps, base_hold, current_hold, floor, where_after)
    verdict["remaining_breakdown"] = _breakdown(final_hold, hold, sigma)
    verdict["remaining_text"] = describe(verdict["remaining_breakdown"])
    report = _report(robot, spec, insts, cal, (train, hold, folds), (sigma, floor, floor_source),
                     (base_cv, base_hold), (where_before, where_after), ranked_first, n_candidates, steps, verdict,
                     model, opts)
    report["baseline"]["held_parameters"] = held
    report["rejected_after_fit"] = rejected
    say(1.0, "done")
    return Diagnosis(report, model, cal.model)


NEAR_TOL = 1e-3
"""A calibrated parameter whose Jacobian column lies within this share of its norm in the span of the columns kept
before it (identifiability order, priors counted) is held at its value during the search (:func:`_hold_near_dependent`)."""


def _hold_near_dependent(model: FlexibleModel, train: Dataset, sigma: float) -> tuple[FlexibleModel, list[str]]:
    """The calibrated model for the search, with its near-dependent parameters held at their calibrated values, and
    their names. The data determine such a parameter only through the model's curvature — on the UR10 the T-Mac
    point sits 5.5 mm from the wrist_3 axis, so the wrist_3 offset and the point's tangential offset move it alike to
    first order, and they are told apart only by the point's radial shift (1 − cos) — so linearised steps cannot
    move it reliably: the candidates' fits and the solver crawl along that curved valley (60–100 steps without
    converging) and every candidate then looks better by what the crawl gained. Held, the steps are linear again.
    The same rank analysis as the solver's identifiability (:func:`kinematics.identifiability.analyse`), at
    :data:`NEAR_TOL` instead of the solver's exact-dependence tolerance."""
    out = model.with_effects([])
    reg = out.registry
    if not reg.active.any():
        return out, []
    J = residuals(out, train).J
    assert J is not None
    return out, fix_unidentifiable(reg, J, sigma, NEAR_TOL)[1]


def _search(model: FlexibleModel, train: Dataset, hold_rms: Callable[[FlexibleModel], float], cands: list[Candidate],
            sigma: float, floor: float, opts: DiagnoseOptions, folds: np.ndarray, base: tuple[float, float],
            say: Progress, should_stop: Callable[[], bool] | None
            ) -> tuple[FlexibleModel, list[dict], list[dict], float, list[dict]]:
    """The forward search: add the best significant candidate until the cross-validated RMS sits at the floor or
    nothing significant helps. Returns the final model, the steps, the first step's refitted candidates, the
    held-out RMS of the final model and the candidates rejected once fitted to convergence (:func:`_confirm`)."""
    base_cv, base_hold = base
    current_cv, current_hold = base
    steps: list[dict] = []
    ranked_first: list[dict] = []
    rejected_all: list[dict] = []
    threshold = np.log10(opts.alpha / max(len(cands), 1))
    settled: FlexibleModel | None = None
    for step in range(opts.max_steps):
        if should_stop and should_stop():
            break
        say(0.2 + 0.7 * step / opts.max_steps, f"step {step + 1}: scoring {len(cands)} candidates")
        lin = _linearise(settled or _settled(model, train, sigma), train, sigma)
        scored = score_candidates(lin.model, train, cands, sigma, lin.res, opts.threads)
        tried = _refit_best(lin, train, hold_rms, scored, sigma, opts, folds, should_stop)
        ranked_first = tried if step == 0 else ranked_first
        bar = (threshold, current_cv * (1 - opts.min_gain))
        best, rejected = _confirm([t for t in tried if _passes(t, bar)], tried, bar,
                                  partial(_solve_chosen, base=lin, train=train, hold=hold_rms, sigma=sigma,
                                          folds=folds, should_stop=should_stop))
        rejected_all += [{"step": step + 1, **r} for r in rejected]
        if best is None:
            break
        steps.append(_step_record(best, current_cv, current_hold, base_hold, floor))
        model, settled = best["_model"], best["_settled"]
        current_hold, current_cv = best["holdout_rms_mm"] / 1e3, best["cv_rms_mm"] / 1e3
        added = {(i.effect, i.location) for i in best["_candidate"].instances}
        cands = [c for c in cands if (c.effect, c.location) not in added and not (
            c.location == "*" and any((c.effect, loc) in added for loc in c.spread))]
        if current_cv <= AT_FLOOR * floor:
            break
    return model, steps, ranked_first, current_hold, rejected_all


def _passes(t: dict, bar: tuple[float, float]) -> bool:
    """Whether a fitted candidate passes a step's test: significant (log10 p below ``bar[0]``) and a cross-validated
    RMS below ``bar[1]`` [m] (the current one less the least gain a step must bring)."""
    return bool(t["log10_p"] < bar[0] and t["cv_rms_mm"] / 1e3 < bar[1])


def _confirm(ok: list[dict], tried: list[dict], bar: tuple[float, float],
             solve_: Callable[[dict], dict]) -> tuple[dict | None, list[dict]]:
    """The step's candidate: the choice (:func:`_choose`) among those that passed at their linear fit, fitted to
    convergence (``solve_``) and tested again there — a large table can pass from its linear start and fail once
    fitted: the linearised cross-validation cannot see a fit that interpolates its data (each fold's residuals
    are ~0 already, so leaving a fold out moves nothing: TIAGo's 37 postures, a 246-parameter torso map,
    cross-validated 0.0001 mm at its linear fit and 24 mm refitted); then the next choice.
    Returns it (None: none passed) and the rejected ones; ``tried`` gets the fitted figures."""
    rejected: list[dict] = []
    while ok:
        pick = _choose(ok)
        solved = solve_(pick)
        tried[:] = [solved if t["label"] == solved["label"] else t for t in tried]
        if _passes(solved, bar):
            return solved, rejected
        rejected.append(_rejected_record(pick, solved))
        ok = [t for t in ok if t is not pick]
    return None, rejected


def _rejected_record(pick: dict, solved: dict) -> dict:
    """A chosen candidate that passed the test at its linear fit but not once fitted to convergence (REPORT.json
    ``rejected_after_fit``): both cross-validated RMS and p-values."""
    return {"label": solved["label"], "cv_rms_mm_linear": pick["cv_rms_mm"], "cv_rms_mm_fitted": solved["cv_rms_mm"],
            "log10_p_linear": pick["log10_p"], "log10_p_fitted": solved["log10_p"],
            "rss_over_noise_linear": pick["rss_over_noise"], "rss_over_noise_fitted": solved["rss_over_noise"]}


def _report(robot: Robot, spec: str | list[EffectInstance], insts: list[EffectInstance], cal: Calibration,
            sets: tuple[Dataset, Dataset, np.ndarray], noise: tuple[float, float, str], base: tuple[float, float],
            wheres: tuple[list[dict], list[dict]],
            ranked_first: list[dict], n_candidates: int, steps: list[dict], verdict: dict, model: FlexibleModel,
            opts: DiagnoseOptions) -> dict:
    """REPORT.json of the diagnosis."""
    train, hold, folds = sets
    sigma, floor, floor_source = noise
    base_cv, base_hold = base
    where_before, where_after = wheres
    base_train = cal.result.rms
    return {
        "noise_floor_mm": floor * 1e3,
        "noise_sigma_axis_mm": sigma * 1e3,
        "noise_floor_source": floor_source,
        "baseline": {"model": spec if isinstance(spec, str) else "+".join(e.label for e in insts),
                     "calibration_rms_mm": base_train * 1e3, "cv_rms_mm": base_cv * 1e3,
                     "holdout_rms_mm": base_hold * 1e3, "n_parameters": int(cal.model.registry.active.sum())},
        "data": {"training_poses": train.n_poses, "training_readings": train.n_obs, "holdout_poses": hold.n_poses,
                 "holdout_readings": hold.n_obs, "holdout_tracker": opts.holdout_tracker},
        "sources": {
            "selection": f"training poses only: score tests, likelihood-ratio tests and {len(np.unique(folds))}-fold "
                         "cross-validation over training poses (cv_rms_mm) choose the effects and prior weights",
            "holdout_rms_mm": "held-out poses, never used for a choice: the reported figures"
                              + ("; their tracker frame (only) fitted again on them before each figure "
                                 "(--holdout-tracker refit)" if opts.holdout_tracker == "refit" else ""),
            "where": "held-out residuals", "remaining_breakdown": "held-out residuals of the final model"},
        "where": where_before,
        "where_after": where_after,
        "candidates": [{k: v for k, v in t.items() if not k.startswith("_")} for t in ranked_first],
        "n_candidates": n_candidates,
        "steps": steps,
        "verdict": verdict,
        "final_model": [e.label for e in sort_instances(robot, model.effects)],
    }


def _step_record(best: dict, cv_before: float, hold_before: float, base_hold: float, floor: float) -> dict:
    return {"effect": best["effect"], "location": best["location"], "options": best["options"],
            "label": best["label"], "cv_rms_mm_before": cv_before * 1e3, "cv_rms_mm_after": best["cv_rms_mm"],
            "holdout_rms_mm_before": hold_before * 1e3, "holdout_rms_mm_after": best["holdout_rms_mm"],
            "p_value": best["p_value"], "log10_p": best["log10_p"], "n_parameters": best["n_parameters"],
            "n_effective": best["n_effective"],
            "gap_closed": float((hold_before - best["holdout_rms_mm"] / 1e3) / max(base_hold - floor, 1e-12))}


def _breakdown(model: FlexibleModel, hold: Dataset, sigma: float) -> dict:
    """The remaining held-out error split into noise, repeatability, time/temperature, pose-dependent, other."""
    e = residuals(model, hold, jacobian=False).r.reshape(-1, 3)
    keep = ~gross_errors(np.linalg.norm(e, axis=1))
    data = hold.without_readings(~keep)
    rev = np.array([j.kind == "revolute" for j in model.robot.joints])
    return remaining_breakdown(data, e[keep], sigma, rev)
