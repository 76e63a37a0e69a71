"""The candidates' fits: each from the step's model linearised once (:class:`Base`), its prior weight chosen
by k-fold cross-validation, the linear step checked and walked on where it is not (the numerics are the
solver's, :mod:`kinematics.solver`), the figures a fit gives (likelihood ratio, BIC, cross-validated and
held-out RMS), the chosen one refitted by the solver, and the near-dependent parameters held for the search."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from ..crossval import (
    WeightFit,
    cholesky_solver,
    fit_weights,
    fold_grams,
    gram,
    hat_trace,
    linearise,
    sparse,
    with_weights,
)
from ..effects import BY_NAME
from ..identifiability import fix_unidentifiable
from ..measurements import Dataset
from ..model import FlexibleModel
from ..residuals import Residuals, residuals
from ..robot import Robot
from ..solver import LINEAR_TOL, Cancelled, SolveOptions, geodesic_fit, ladder_step, map_objective, solve
from ..spec import EffectInstance
from ..threads import limit_blas_threads
from ..transforms import Array
from ..validation import rss_of
from .candidates import Candidate
from .floor import log10_chi2_sf, rss_at
from .options import DiagnoseOptions


def _penalty_weights(robot: Robot, insts: list[EffectInstance], m: FlexibleModel) -> dict[str, float]:
    """Name → weight of the penalties the instances declare (as placed in ``m``)."""
    return {p.name: p.weight for inst in insts for p in inst.kind.penalties(robot, inst, m.indices(inst))}


@dataclass
class Base:
    """The step's calibrated model linearised once at its values: what every candidate's fit starts from."""

    model: FlexibleModel
    res: Residuals
    """Its training residuals and Jacobian (active columns)."""
    rss: float
    """Its training residual sum of squares [m²] (gross errors left out)."""
    k: float
    """Its effective number of parameters."""
    promise: float = 0.0
    """The decrease of the MAP objective [m²] a Gauss–Newton step from it promises (:func:`gn_promise`): ~0 at a
    fit; what a walk that stopped on a curved valley leaves."""


def linearise_base(model: FlexibleModel, train: Dataset, sigma: float) -> Base:
    res = residuals(model, train)
    assert res.J is not None
    return Base(model, res, rss_of(res.r), _effective(model, res.J, sigma), gn_promise(model, train, sigma, res))


def gn_promise(m: FlexibleModel, train: Dataset, sigma: float, res: Residuals) -> float:
    """gᵀA⁻¹g of the MAP objective at ``m`` (residuals and Jacobian ``res``): what a Gauss–Newton step promises."""
    s = linearise(m, train, np.zeros(train.n_poses, dtype=int), sigma, res, rows=False)
    return -float(s.g @ s.step(s.A, s.g)) if s.n else 0.0


def start_linearised(base: Base, m: FlexibleModel, train: Dataset) -> Residuals:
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


def fit_candidate(base: Base, c: Candidate, train: Dataset, sigma: float, folds: np.ndarray
                   ) -> tuple[FlexibleModel, Candidate, WeightFit, float]:
    """One candidate fitted from the base model's values on the MAP least squares (its prior's penalties in it),
    the prior weight chosen by k-fold cross-validation over the training poses
    (:func:`kinematics.crossval.fit_weights`). First one Gauss–Newton step from the base's linearisation, which
    reuses the base's Jacobian (:func:`start_linearised`: only the candidate's own columns are evaluated); a step that would
    raise the objective is damped (Marquardt, :data:`DAMPING`). When the undamped step reaches the RSS it promised
    (:data:`LINEAR_TOL`) and a Gauss–Newton step from there promises no more (:func:`_promises_more`: the candidate
    enters linearly), that is its fit. Otherwise (a large table, a missing rigid transform: far from
    linear from the base; an all-joint table on series D's 316 poses, linear along its first step and 30 % of the
    RSS short of its fit) the fit is walked to convergence (:func:`geodesic_fit`) and the weight chosen again
    there, until it stays. Returns the fitted model (the candidate's effects at the
    chosen weight), the candidate, the figures of the last linearisation and the training RSS at the model's
    values. Module level: what an executor's workers run."""
    limit_blas_threads()
    m = base.model.with_effects(c.instances)
    alts, weights = _prior_alternatives(m, c)
    own = {p.name: p.weight for p in m.registry.penalties if p.name in weights[0]}
    res = start_linearised(base, m, train)
    sys_ = linearise(m, train, folds, sigma, res)
    fits = fit_weights(m, train, folds, sigma, weights, system=sys_)
    b = int(np.argmin([f.cv_rms for f in fits]))
    A, g = with_weights(m, sys_, sigma, weights[b])
    _set_weights(m, weights[b])
    rss = ladder_step(m, train, sigma, sys_, (A, g), res)
    here = residuals(m, train) if rss is not None else None  # the linear step's end: checked, walked on from
    if here is not None and _promises_more(base, m, train, sigma, here):
        rss = None  # linear along its step, yet not the fit (the Jacobian turns there): walked on, weights again
    for _ in range(3):
        if rss is not None:
            break
        geodesic_fit(m, train, sigma, here if here is not None else residuals(m, train))
        here = None
        res = residuals(m, train)
        fits = fit_weights(m, train, folds, sigma, weights, res)
        b_new = int(np.argmin([f.cv_rms for f in fits]))
        if b_new == b:
            rss = rss_of(res.r)
        b = b_new
        _set_weights(m, weights[b])
    if rss is None:
        rss = rss_at(m, train)
    if weights[b] != own:  # the model with the chosen weight's effects (its options in the labels)
        m = m.with_effects(alts[b].instances)
        _set_weights(m, weights[b])
    return m, alts[b], fits[b], rss


def _promises_more(base: Base, m: FlexibleModel, train: Dataset, sigma: float, res: Residuals) -> bool:
    """Whether ``m`` (a candidate after its linear step) is short of its fit: the decrease a Gauss–Newton step from
    its own linearisation promises (:func:`gn_promise`), beyond what one from the base promised, exceeds
    :data:`LINEAR_TOL` of the objective — the tolerance of the linearity test, 20 times below the least gain a step
    must bring. Along a curved valley of near-dependent parameters the step is linear and still stops short
    (series D's all-joint table: by 30 % of the RSS); the walk's damped steps would crawl there, the promise does
    not. The base's own promise (a walk stops on such a valley when its steps gain less than :data:`WALK_TOL`) is
    not the candidate's to make up. ``res``: the residuals and Jacobian at ``m``'s values."""
    return gn_promise(m, train, sigma, res) - base.promise > LINEAR_TOL * map_objective(m, res.r, sigma)


def fit_record(s: dict, m2: FlexibleModel, c: Candidate, fit: WeightFit, rss1: float, base: Base, train: Dataset,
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
            "_model": m2, "_candidate": c, "_score": s, "_range": partial(range_cv, m2, train, sigma)}


def range_of(t: dict) -> float | None:
    """A fitted candidate's leave-range-out cross-validated RMS [mm] (:func:`range_cv`; None: a fold only it
    determines), computed when first asked (the rules ask it of the candidates near the best and of the chosen one:
    the others' would cost a factorisation per fold for nothing) and kept in the record (``cv_range_rms_mm``)."""
    if "cv_range_rms_mm" not in t and "_range" in t:
        rcv = t.pop("_range")()
        t["cv_range_rms_mm"] = rcv * 1e3 if np.isfinite(rcv) else None
    return t.get("cv_range_rms_mm")


def refit_best(base: Base, train: Dataset, hold: Callable[[FlexibleModel], float], scored: list[dict],
                sigma: float, opts: DiagnoseOptions, folds: np.ndarray,
                should_stop: Callable[[], bool] | None, skip: frozenset[tuple[str, str]] = frozenset(),
                count: int | None = None) -> list[dict]:
    """Fit the best-scored candidates (one per effect and location, at most ``count``, default ``refit_top``; none
    of the effects and locations in ``skip``: those fitted already), each with its prior weight chosen by
    cross-validation (:func:`fit_candidate`) — on ``opts.engine`` when one is given (they are independent); their
    cross-validated RMS over the training poses is what the choice uses. The held-out RMS is computed for the
    report only."""
    picked: list[dict] = []
    seen: set[tuple[str, str]] = set(skip)
    for s in scored:
        c = s["candidate"]
        if (c.effect, c.location) not in seen and len(picked) < (opts.refit_top if count is None else count):
            seen.add((c.effect, c.location))
            picked.append(s)
    if not picked:
        return []
    if should_stop and should_stop():
        raise Cancelled("diagnosis cancelled")
    items = [(base, s["candidate"], train, sigma, folds) for s in picked]
    if opts.engine is None:
        fits = [fit_candidate(*it) for it in items]
    else:
        share = getattr(opts.engine, "share", None)  # base and train once per step, not with every candidate
        b, t = share(base, train) if share else (base, train)
        got = dict(opts.engine.map_unordered(fit_candidate, [(b, s["candidate"], t, sigma, folds) for s in picked]))
        fits = [got[i] for i in range(len(items))]
    return [fit_record(s, *fit, base, train, hold, sigma) for s, fit in zip(picked, fits, strict=True)]


def settle(model: FlexibleModel, train: Dataset, sigma: float) -> FlexibleModel:
    """A copy of ``model`` fitted on the candidates' objective (:func:`geodesic_fit`: the MAP least squares,
    gross errors left out) from its values — the base every candidate of a step is fitted from. The step's model
    comes from the solver (robust: Huber weights, outliers flagged), whose optimum is not that objective's: from
    it, every candidate's first step would also move every parameter of the model to the other optimum (a
    1,000-knot table: far from linear, so each candidate walked; and the likelihood ratio credited each candidate
    with that move). From the settled model a candidate's step moves what it adds. The first step's (later steps
    start from the chosen candidate's least-squares fit, kept by :func:`solve_chosen`)."""
    out = model.with_effects([])
    geodesic_fit(out, train, sigma, residuals(out, train))
    return out


def solve_chosen(t: dict, base: Base, train: Dataset, hold: Callable[[FlexibleModel], float], sigma: float,
                  folds: np.ndarray, should_stop: Callable[[], bool] | None) -> dict:
    """The chosen candidate's model walked on from its fit to convergence (:func:`geodesic_fit`: a fit that
    stopped after one linear step may sit in a curved valley of near-dependent parameters) and fitted by the solver
    from there (robust, identifiability first), its figures again at that fit: the model the next step starts from
    and the report describes. ``_settled`` in the record: a copy of the walked model, at the candidates' optimum
    (what :func:`settle` would walk the solver's model back to), for the next step's candidates — None when the
    solver fixed parameters the copy has free."""
    m2 = t["_model"]
    geodesic_fit(m2, train, sigma, residuals(m2, train))
    walked = m2.with_effects([])
    fixed = solve(m2, train, SolveOptions(sigma_ref=sigma, damping=1e-12), should_stop=should_stop).fixed
    fit = fit_weights(m2, train, folds, sigma, [{}])[0]
    out = fit_record(t["_score"], m2, t["_candidate"], fit, rss_at(m2, train), base, train, hold, sigma)
    range_of(out)  # at this fit: the model is walked on no more
    out["_settled"] = None if fixed else walked
    return out


def range_cv(m: FlexibleModel, train: Dataset, sigma: float, res: Residuals | None = None) -> float:
    """Leave-range-out cross-validated RMS 3D error [m] of ``m`` at its fit (issue 21 #4): each fold is a quarter
    of the training poses at one end of one joint's range, of one axis of the measured volume, of the collection's
    time or of its temperature (:func:`kinematics.extrapolation.range_cv_folds`), refitted
    without it from one linearisation (the priors as in the fit) and predicted there — extrapolation by tens of
    degrees, as programs over the whole cell do, where the k-fold CV interpolates. ``res``: the residuals and
    Jacobian at ``m``'s values, when at hand."""
    from ..extrapolation import range_cv_folds

    res = residuals(m, train) if res is None else res
    assert res.J is not None
    s = linearise(m, train, np.zeros(train.n_poses, dtype=int), sigma, res, rows=False)
    keep = s.keep if s.keep is not None else np.ones(len(res.r), dtype=bool)
    J, r = res.J[keep], res.r[keep]
    pose = np.repeat(train.obs_pose, 3)[keep]
    sq, n = 0.0, 0
    with np.errstate(over="ignore", invalid="ignore"):
        for f in range_cv_folds(train):
            rows = np.flatnonzero(np.isin(pose, f))
            if not len(rows) or not s.n:
                continue
            Jf, rf = J[rows], r[rows]  # the fold's normal equations by the sparse kernel where J is a table's
            (Af, gf, _), = fold_grams(Jf, rf, np.zeros(len(rows), dtype=np.int64), 1)[0]
            d = -cholesky_solver(s.A - Af)(s.g - gf)
            e = rf + Jf @ d
            sq, n = sq + float(e @ e), n + len(rf)
    rms = float(np.sqrt(3.0 * sq / n)) if n and np.isfinite(sq) else float("inf")
    return rms if rms < 1.0 else float("inf")  # inf: a fold only it determines (an undetermined solve, ≥ 1 m)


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


NEAR_TOL = 1e-3
"""A calibrated parameter whose Jacobian column lies within this share of its norm in the span of the columns kept
before it (identifiability order, priors counted) is held at its value during the search (:func:`hold_near_dependent`)."""


def hold_near_dependent(model: FlexibleModel, train: Dataset, sigma: float) -> tuple[FlexibleModel, list[str]]:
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
