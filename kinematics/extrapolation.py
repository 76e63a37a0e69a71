"""Extrapolation: how a calibration fares outside the joint ranges of its training poses, and what to fit so that
it extrapolates — chosen on the training poses alone.

- :func:`posture_groups` splits held-out poses into repeated / new inside the training joint ranges / out of range.
- :func:`range_folds` are "leave-range-out" folds: for each joint, its ``n_end`` lowest and its ``n_end`` highest
  training poses (each fold lies outside that joint's range over the poses it is fitted on), and :func:`cv_rms`
  the error of refits without each fold on it: a cross-validation that measures extrapolation.
- :func:`coverage` compares, parameter by parameter, how well the training poses determine the model with how
  well poses spread over the joint LIMITS would (random configurations, no measurement needed): the pivot of the
  prioritised, column-scaled QR (:mod:`kinematics.identifiability`) on each. The pivot is the part of a
  parameter's effect that the parameters before it cannot mimic; its ratio (training / limits) is scale- and
  count-free. A small ratio flags a parameter the training poses pin far worse than the robot's range would: its
  fitted value is set by a narrow corner of the workspace and extrapolates badly.
- :func:`restrict` fixes (at their current values) the parameters that are dependent over the joint limits and,
  optionally, the geometric ones of coverage ratio below a threshold; :func:`choose` picks among candidate models
  by :func:`cv_rms`.
- :func:`extrapolate` (``cockpit calibrate --extrapolation auto``) chooses among every family here (none, priors
  towards nominal, coverage ratios) by a leave-block-out CV (:func:`block_folds`: a quarter of the poses at each
  end of each joint's range held back, so each fold extrapolates by tens of degrees, as the use over the joint
  limits does); :func:`range_cv_folds` adds to them the volume's and time's ends (:func:`context_folds`) for the
  diagnosis' leave-range-out CV.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .calibrate import calibrate
from .effects.geometry import LinkGeometry, RailGeometry
from .effects.joint_offset import JointOffset
from .errors import FitFailed, NotEnoughData
from .identifiability import RANK_TOL, _priority
from .measurements import Dataset
from .model import FlexibleModel
from .registration import register
from .residuals import residuals
from .robot import Robot
from .spec import EffectInstance
from .transforms import Array

GEOMETRIC = (LinkGeometry.name, RailGeometry.name, JointOffset.name)
"""The effects :func:`restrict` may fix for poor coverage (the robot's geometry; not the tracker frame or targets)."""
COVERAGE_RATIOS = (0.0, 0.03, 0.1, 0.2, 0.3, 0.5, 0.7)
"""The coverage ratios :func:`fix_uncovered` chooses from with ``auto`` (0: only the dependent are fixed)."""
N_END = 3
"""Poses each leave-range-out fold of :func:`fix_uncovered` holds back: the N_END lowest or highest of one joint."""


def posture_groups(robot: Robot, train_q: Array, hold_q: Array, tol: float = 0.0,
                   repeat: float = np.radians(0.5)) -> dict[str, np.ndarray]:
    """Held-out poses by kind: ``repeated`` (every joint within ``repeat`` [rad or m] of one training pose), ``new
    in range`` (inside the training joint ranges widened by ``tol`` [rad; mm-scaled: tol·1e-3 m for prismatic
    joints]), ``out of range`` (the rest: extrapolation). Masks (H,) bool."""
    lo, hi = train_q.min(axis=0), train_q.max(axis=0)
    d = np.abs(hold_q[:, None, :] - train_q[None, :, :]).max(axis=2).min(axis=1)
    repeated = d < repeat
    tols = np.where([j.kind == "revolute" for j in robot.joints], tol, np.degrees(tol) * 1e-3)
    inside = np.all((hold_q >= lo - tols - 1e-9) & (hold_q <= hi + tols + 1e-9), axis=1)
    return {"repeated": repeated, "new in range": ~repeated & inside, "out of range": ~repeated & ~inside}


def range_folds(q: Array, n_end: int = 3) -> list[np.ndarray]:
    """Leave-range-out folds over poses ``q`` (P, dof): per joint, its ``n_end`` lowest and highest poses."""
    folds = []
    for k in range(q.shape[1]):
        order = np.argsort(q[:, k], kind="stable")
        folds += [np.sort(order[:n_end]), np.sort(order[-n_end:])]
    return folds


Make = Callable[[Dataset], FlexibleModel]
"""A candidate: builds the model to calibrate from the training poses it will be fitted on."""


def cv_rms(make: Make, data: Dataset, folds: list[np.ndarray],
           score: Callable[[Dataset], Dataset] | None = None) -> float:
    """RMS 3D error [m] over the readings of every fold, each predicted by ``make(rest)`` calibrated on the other
    poses ``rest`` (``score`` may keep only some readings of a fold, e.g. one target)."""
    sq, n = 0.0, 0
    for f in folds:
        rest = data.subset(np.setdiff1d(np.arange(data.n_poses), f))
        model = make(rest)
        calibrate(model, rest, None)
        held = data.subset(f) if score is None else score(data.subset(f))
        e2 = np.sum(residuals(model, held, jacobian=False).r.reshape(-1, 3) ** 2, axis=1)
        sq, n = sq + float(e2.sum()), n + len(e2)
    return float(np.sqrt(sq / n)) if n else float("nan")


def choose(candidates: dict[str, Make], data: Dataset, folds: list[np.ndarray],
           score: Callable[[Dataset], Dataset] | None = None) -> tuple[str, dict[str, float]]:
    """The candidate of lowest :func:`cv_rms`, and every candidate's CV RMS [m] (first wins ties)."""
    scores = {label: cv_rms(make, data, folds, score) for label, make in candidates.items()}
    return min(scores, key=lambda k: scores[k]), scores


def limit_poses(robot: Robot, like: Dataset, n: int = 500, seed: int = 0) -> Dataset:
    """``n`` random configurations inside the joint limits observing the targets ``like`` observes (no
    measurement: the positions are zero, only the Jacobian is used)."""
    q = np.random.default_rng(seed).uniform(robot.lower, robot.upper, size=(n, robot.dof))
    targets = np.unique(like.obs_target)
    obs_pose = np.repeat(np.arange(n), len(targets))
    obs_target = np.tile(targets, n)
    return Dataset(like.robot, like.joint_names, [f"limits-{i}" for i in range(n)], q, like.target_names,
                   obs_pose, obs_target, np.zeros((len(obs_pose), 3)))


def pivots(model: FlexibleModel, data: Dataset) -> dict[str, float]:
    """Per active parameter, the pivot |R_ii| of the prioritised QR of the column-scaled Jacobian on ``data``
    (1: independent of the parameters before it; ~0: a combination of them)."""
    reg = model.registry
    J = residuals(model, data).J
    assert J is not None
    names = [reg.params[i].name for i in reg.active_indices]
    order = sorted(range(len(names)), key=lambda i: (_priority(names[i]), i))
    norms = np.linalg.norm(J[:, order], axis=0)
    Js = J[:, order] / np.where(norms > 1e-300, norms, 1.0)
    d = np.abs(np.diag(scipy.linalg.qr(Js, mode="r", check_finite=False)[0]))
    return {names[c]: float(d[k]) if k < len(d) and norms[k] > 1e-300 else 0.0 for k, c in enumerate(order)}


@dataclass
class Coverage:
    """Per active parameter: pivot on the training poses, pivot over the joint limits, their ratio."""

    train: dict[str, float]
    limits: dict[str, float]

    def ratio(self, name: str) -> float:
        lim = self.limits[name]
        return self.train[name] / lim if lim > RANK_TOL else float("nan")

    def dependent(self) -> list[str]:
        """Parameters no pose inside the joint limits can tell from the ones before them."""
        return [n for n, v in self.limits.items() if v <= RANK_TOL]

    def uncovered(self, ratio: float, effects: tuple[str, ...] = GEOMETRIC) -> list[str]:
        """Identifiable parameters of ``effects`` whose coverage ratio is below ``ratio``."""
        return [n for n in self.limits if n.split(".", 1)[0] in effects and self.limits[n] > RANK_TOL
                and self.ratio(n) < ratio]

    def to_json(self, top: int = 8) -> list[dict]:
        """The ``top`` identifiable parameters of lowest coverage ratio."""
        names = sorted((n for n in self.limits if self.limits[n] > RANK_TOL), key=self.ratio)[:top]
        return [{"parameter": n, "pivot_training": self.train[n], "pivot_limits": self.limits[n],
                 "ratio": self.ratio(n)} for n in names]


def coverage(model: FlexibleModel, data: Dataset, n: int = 500, seed: int = 0) -> Coverage:
    """How well ``data``'s poses determine each active parameter of ``model`` (at its current values) compared
    with ``n`` random configurations over the joint limits (same targets)."""
    return Coverage(pivots(model, data), pivots(model, limit_poses(model.robot, data, n, seed)))


def restrict(model: FlexibleModel, cov: Coverage, ratio: float | None = None,
             effects: tuple[str, ...] = GEOMETRIC) -> list[str]:
    """Fix the parameters of ``model`` dependent over the joint limits and (``ratio``) the uncovered ones of
    ``effects``; returns the names fixed."""
    names = cov.dependent() + ([] if ratio is None else cov.uncovered(ratio, effects))
    reg = model.registry
    for name in names:
        reg.active[reg.index(name)] = False
    return names


def covered(robot: Robot, spec: str | list[EffectInstance], data: Dataset, ratio: float | None) -> FlexibleModel:
    """``spec`` registered on ``data`` (tracker frame and unknown targets), then :func:`restrict`-ed by the coverage
    of ``data``'s poses (``ratio`` None: only the parameters dependent over the joint limits are fixed)."""
    model = FlexibleModel(robot, spec)
    register(model, data)
    restrict(model, coverage(model, data), ratio)
    return model


def geometric_prior(model: FlexibleModel, length: float, angle: float,
                    effects: tuple[str, ...] = (LinkGeometry.name, JointOffset.name)) -> FlexibleModel:
    """A prior towards nominal of σ ``length`` [m] / ``angle`` [rad] on every parameter of ``effects``."""
    for i, p in enumerate(model.registry.params):
        if p.effect in effects:
            model.registry.set_prior(p.name, angle if model.decls[i].rotation else length)
    return model


def _covered_make(model: FlexibleModel, ratio: float) -> Make:
    return lambda d: covered(model.robot, model.effects, d, ratio)


def fix_uncovered(model: FlexibleModel, data: Dataset, ratio: float | str) -> dict:
    """``cockpit calibrate --coverage``: fix ``model``'s geometric parameters of coverage ratio below ``ratio`` on
    the training poses ``data`` (and what is dependent over the joint limits), at their nominal values; ``auto``
    chooses the ratio among :data:`COVERAGE_RATIOS` by the leave-range-out CV of :func:`choose` (refits of fresh
    models of the same effects; coverage recomputed on each fold's own poses). ``model`` is registered on
    ``data``. Returns the report's ``coverage`` entry."""
    scores = None
    if ratio == "auto":
        folds = range_folds(data.q, N_END)
        try:
            best, scores = choose({f"{r:g}": _covered_make(model, r) for r in COVERAGE_RATIOS}, data, folds)
        except NotEnoughData as exc:
            n = data.n_poses
            raise NotEnoughData(f"coverage 'auto' refits the model without each fold of its leave-range-out "
                                f"cross-validation ({N_END} poses), on {n - N_END} of the {n} training poses: too few "
                                f"({exc}); give a ratio (--coverage R) or measure more poses") from None
        ratio = float(best)
    ratio = float(ratio)
    if not ratio >= 0:
        raise ValueError(f"coverage ratio must be >= 0 or 'auto', got {ratio}")
    register(model, data)
    cov = coverage(model, data)
    fixed = restrict(model, cov, ratio)
    return {"ratio": ratio, "cv_rms_mm": None if scores is None else {k: v * 1e3 for k, v in scores.items()},
            "fixed": fixed, "uncovered": cov.uncovered(ratio), "lowest": cov.to_json()}


EXTRAPOLATION_FRACTION = 0.25
"""The share of the training poses each leave-block-out fold of :func:`block_folds` holds back at one end of one
joint's range: a quarter, so the fold's fit spans the middle of that joint's range and its held-back poses lie
tens of degrees beyond it (as a calibration used over the joint limits extrapolates), while the fit keeps 3/4 of
the poses."""
PRIOR_MM = (0.3, 1.0, 3.0, 10.0)
PRIOR_DEG = (0.03, 0.1, 0.3, 1.0)
"""The prior σ (lengths [mm] × angles [deg], towards nominal) among the candidates of :func:`extrapolation_candidates`."""


def block_folds(q: Array, fraction: float = EXTRAPOLATION_FRACTION) -> list[np.ndarray]:
    """Leave-block-out folds over poses ``q`` (P, dof): per joint, its ⌊fraction·P⌋ lowest and its ⌊fraction·P⌋
    highest poses (:func:`range_folds` with large blocks: each fold's fit has that joint's range shrunk from one end
    by the block's width)."""
    if not 0 < fraction < 0.5:
        raise ValueError(f"block fraction must be in (0, 0.5), got {fraction}")
    return range_folds(q, max(1, int(fraction * len(q))))


CONTEXT_SPAN = {"time_s": 60.0, "temp_c": 0.2}
"""The least span over the training poses [s, °C] for which :func:`context_folds` leaves out the ends of the
collection's time or of the air temperature (below it, there is no later hour or warmer day to extrapolate to)."""
SAME_FOLD = 0.8
"""A fold of :func:`context_folds` sharing more than this share of its poses with an earlier fold is dropped: it
would score the same extrapolation twice (a thermal drift that follows the clock; a volume axis that follows the
rail or the base joint)."""


def context_folds(data: Dataset, fraction: float = EXTRAPOLATION_FRACTION,
                  after: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """Leave-range-out folds beyond the joints' (issue 21 #4: ranges of the volume and of time): per axis of the
    measured volume (each pose's mean measured point, tracker frame) its ⌊fraction·P⌋ lowest and highest poses, the
    first and the last ⌊fraction·P⌋ of the collection (``time_s``) and the coolest and warmest (``temp_c``) where
    they span :data:`CONTEXT_SPAN` — each fold's fit never sees that part of the cell, that hour or that
    temperature. Folds that repeat one of ``after`` or of each other (:data:`SAME_FOLD`) are left out."""
    n_end = max(1, int(fraction * data.n_poses))
    cnt = np.bincount(data.obs_pose, minlength=data.n_poses)
    seen = cnt > 0
    centre = np.stack([np.bincount(data.obs_pose, data.xyz[:, a], minlength=data.n_poses) / np.maximum(cnt, 1)
                       for a in range(3)], axis=1)
    columns = [centre[:, a] for a in range(3)]
    for key, span in CONTEXT_SPAN.items():
        v = getattr(data, key)
        if v is not None and np.ptp(v) >= span:
            columns.append(np.asarray(v, dtype=float))
    out: list[np.ndarray] = []
    prior = list(after or [])
    for col in columns:
        order = np.flatnonzero(seen)[np.argsort(col[seen], kind="stable")]
        if len(order) < 4 * n_end:
            continue
        for f in (np.sort(order[:n_end]), np.sort(order[-n_end:])):
            if all(len(np.intersect1d(f, g)) <= SAME_FOLD * len(f) for g in prior + out):
                out.append(f)
    return out


def range_cv_folds(data: Dataset, fraction: float = EXTRAPOLATION_FRACTION) -> list[np.ndarray]:
    """The folds of the diagnosis' leave-range-out cross-validation: each joint's (:func:`block_folds`), then
    the volume's and time's that they do not repeat (:func:`context_folds`)."""
    joints = block_folds(data.q, fraction)
    return joints + context_folds(data, fraction, joints)


def fold_reach(q: Array, folds: list[np.ndarray]) -> np.ndarray:
    """Per fold of :func:`range_folds` (joint k = i // 2; low end, then high end), how far its farthest pose lies
    beyond the range of the other poses on that joint [rad or m] (0 where they overlap)."""
    out = np.zeros(len(folds))
    for i, f in enumerate(folds):
        k, rest = i // 2, np.setdiff1d(np.arange(len(q)), f)
        out[i] = q[rest, k].min() - q[f, k].min() if i % 2 == 0 else q[f, k].max() - q[rest, k].max()
    return np.maximum(out, 0.0)


@dataclass(frozen=True)
class Candidate:
    """A model of the same effects: as specified, with a prior towards nominal (σ length [m], angle [rad]) on the
    geometry, or with the geometric parameters of coverage ratio below ``ratio`` fixed."""

    label: str
    prior: tuple[float, float] | None = None
    ratio: float | None = None

    def apply(self, model: FlexibleModel, data: Dataset) -> list[str]:
        """Make ``model`` this candidate for the training poses ``data`` (in place); the names fixed."""
        if self.prior is not None:
            geometric_prior(model, *self.prior)
        if self.ratio is None:
            return []
        register(model, data)
        return restrict(model, coverage(model, data), self.ratio)

    def make(self, model: FlexibleModel) -> Make:
        """A fresh model of ``model``'s robot and effects made this candidate, for each fold's poses."""
        def build(d: Dataset) -> FlexibleModel:
            m = FlexibleModel(model.robot, model.effects)
            self.apply(m, d)
            return m
        return build


def extrapolation_candidates() -> list[Candidate]:
    """``none``, every prior of :data:`PRIOR_MM` × :data:`PRIOR_DEG`, every coverage ratio of
    :data:`COVERAGE_RATIOS` (the model families of this module, in that order: the first wins ties)."""
    out = [Candidate("none")]
    out += [Candidate(f"prior {mm:g} mm, {dg:g}°", prior=(mm * 1e-3, float(np.radians(dg))))
            for mm in PRIOR_MM for dg in PRIOR_DEG]
    return out + [Candidate(f"coverage {r:g}", ratio=r) for r in COVERAGE_RATIOS]


def _reach_json(robot: Robot, reach: np.ndarray, n_poses: int) -> list[dict]:
    out = []
    for i, r in enumerate(reach):
        joint = robot.joints[i // 2]
        rev = joint.kind == "revolute"
        out.append({"joint": joint.name, "end": "high" if i % 2 else "low", "poses": n_poses,
                    "beyond": float(np.degrees(r) if rev else r * 1e3), "unit": "deg" if rev else "mm"})
    return out


def _block_scores(cands: list[Candidate], model: FlexibleModel, data: Dataset, folds: list[np.ndarray],
                  score: Callable[[Dataset], Dataset] | None) -> tuple[dict[str, float | None], dict[str, str]]:
    """Each candidate's leave-block-out CV RMS [m] (None where the refit of some fold failed: that candidate has no
    CV figure and cannot be chosen), and why each such refit failed (:class:`FitFailed`, e.g. a fold's fit that did
    not converge). Too few poses for the folds (:class:`NotEnoughData`) is raised."""
    scores: dict[str, float | None] = {}
    failed: dict[str, str] = {}
    for c in cands:
        try:
            scores[c.label] = cv_rms(c.make(model), data, folds, score)
        except FitFailed as exc:
            scores[c.label], failed[c.label] = None, str(exc)
    return scores, failed


def extrapolate(model: FlexibleModel, data: Dataset, fraction: float = EXTRAPOLATION_FRACTION,
                score: Callable[[Dataset], Dataset] | None = None, cands: list[Candidate] | None = None) -> dict:
    """``cockpit calibrate --extrapolation auto``: choose, among :func:`extrapolation_candidates`, the model of
    lowest RMS on the held-back poses of the leave-block-out folds (:func:`block_folds`: each fold extrapolates
    beyond the joint range its refit saw), on the training poses ``data`` alone; make ``model`` that candidate (in
    place; registered on ``data`` when the candidate fixes by coverage). Returns the report's ``extrapolation``
    entry (``cv_rms_mm`` per candidate, null where a fold's refit failed, ``failed`` why; ``chosen`` the argmin).
    ``cands``: another candidate list (a smoke run)."""
    folds = block_folds(data.q, fraction)
    n_fold = len(folds[0])
    cands = extrapolation_candidates() if cands is None else cands
    try:
        scores, failed = _block_scores(cands, model, data, folds, score)
    except NotEnoughData as exc:
        n = data.n_poses
        raise NotEnoughData(f"extrapolation 'auto' refits the model without each fold of its leave-block-out "
                            f"cross-validation ({n_fold} poses), on {n - n_fold} of the {n} training poses: too few "
                            f"({exc}); measure more poses") from None
    scored = {k: v for k, v in scores.items() if v is not None}
    if not scored:
        label, why = next(iter(failed.items()))
        raise FitFailed(f"extrapolation 'auto': a refit of its leave-block-out cross-validation ({n_fold} poses held "
                        f"back of {data.n_poses}) failed for every candidate, e.g. {label}: {why}")
    best = min(scored, key=scored.__getitem__)
    chosen = next(c for c in cands if c.label == best)
    fixed = chosen.apply(model, data)
    return {"procedure": "leave-block-out", "fraction": fraction, "folds": len(folds), "fold_poses": n_fold,
            "fold_reach": _reach_json(model.robot, fold_reach(data.q, folds), n_fold),
            "cv_rms_mm": {k: None if v is None else v * 1e3 for k, v in scores.items()}, "failed": failed,
            "chosen": best, "prior_sigma": None if chosen.prior is None else
            {"length_mm": chosen.prior[0] * 1e3, "angle_deg": float(np.degrees(chosen.prior[1]))},
            "coverage_ratio": chosen.ratio, "fixed": fixed}
