"""The model's own error, and how it grows outside the envelope — measured on the training data alone.

The posterior covariance says how well the data pin the parameters (:mod:`kinematics.prediction`); it says nothing
of an effect the model lacks. That error is measured by a leave-block-out cross-validation over the training poses
(:func:`kinematics.extrapolation.block_folds`: per joint its quarter of lowest and its quarter of highest poses
held back): each fold's refit predicts poses beyond its own envelope, as a calibration predicts a program that
runs where it was not measured. Per held-back reading, the squared error beyond what the noise and the refit's
parameter σ explain, against how far the pose lies outside the refit's envelope along each joint (``d_j``, deg or
mm), is fitted by

    σ_model² = a + Σ_j b_j · d_j²        (a, b_j ≥ 0, per axis, m²; d_j along joint j, in its unit)

— a model error that is constant inside the data and grows in proportion to the distance outside them, at each
joint's own rate (a degree of the base joint is not a millimetre of the rail, nor a degree of the wrist: a rigid
UR10 extrapolates its base joint without loss, a ``seed`` model with that joint's eccentricity does not). The
coefficients are the least squares of the squared errors (their mean: unbiased for the variance), solved exactly
on scaled columns; ``cv_coverage_95`` is the share of the held-back readings inside their 95 % interval. What the
folds cannot say is how the error grows beyond their own distances (a quarter of each range): a rigid calibration
of a flexible cell in a small volume, held out over the whole (up to 1 m of rail and 75° of q3 beyond the
envelope, where the folds reach 0.6 m and 13°), has 93 % of the folds' readings and 67 % of the new poses' inside
their intervals. The prediction's σ is then √(σ_parameters² + σ_model²) (:func:`kinematics.prediction.limits`).
The held-out data of a report play no part in it.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize
import scipy.stats

from .envelope import Envelope, envelope_of
from .errors import FitFailed, NotEnoughData
from .extrapolation import EXTRAPOLATION_FRACTION, block_folds
from .measurements import Dataset
from .model import FlexibleModel
from .prediction import point_sigma
from .residuals import residuals
from .solver import SolveOptions, solve
from .transforms import Array
from .validation import gross_errors

MIN_POSES = 24
"""Fewer training poses than this leave folds too small to say anything: no model error is estimated."""


CHI2_3_95 = float(scipy.stats.chi2.ppf(0.95, 3))
"""χ²₃(0.95) = 7.81: a 3D error inside its 95 % interval when |e|² / σ² (σ per axis) stays below it."""


def distance_out(envelope: Envelope, model: FlexibleModel, q: Array) -> Array:
    """(N,) how far each pose lies outside ``envelope``: the largest of its joints' distances (deg or mm)."""
    return joint_distances(envelope, model, q).max(axis=1, initial=0.0)


def joint_distances(envelope: Envelope, model: FlexibleModel, q: Array) -> Array:
    """(N, dof) how far each pose lies outside ``envelope`` along each joint (deg or mm; 0 inside)."""
    found = envelope.outside(model.robot, q, None, context=())  # no TCP or tool axis given: the joints alone
    names = model.robot.joint_names
    out = np.zeros((len(found), len(names)))
    for i, o in enumerate(found):
        for name, d, _ in o:
            out[i, names.index(name)] = d
    return out


def estimate(model: FlexibleModel, train: Dataset, sigma_noise: float,
             fraction: float = EXTRAPOLATION_FRACTION) -> dict | None:
    """``{"a_mm2", "b_mm2_per_unit2", "b_joint_mm2_per_unit2", "folds", "readings", "cv_block_rms_mm",
    "cv_coverage_95", "fraction", "method"}`` for PARAMS.json's ``model_error`` (display: mm² per axis,
    per deg² or mm² of distance; ``b_joint_mm2_per_unit2`` per joint, ``b_mm2_per_unit2`` the largest of them;
    ``cv_block_rms_mm`` the RMS 3D error of the held-back readings, gross errors left out; ``cv_coverage_95`` the
    share of them inside their 95 % interval), or None with too few poses. ``model`` is the
    calibrated model; each fold is refitted from its values on the other poses (robust solver, the model's
    priors)."""
    if train.n_poses < MIN_POSES:
        return None
    d_all, ex_all, sq_all, base_all = [], [], [], []
    for f in block_folds(train.q, fraction):
        rest_idx = np.setdiff1d(np.arange(train.n_poses), f)
        rest, held = train.subset(rest_idx), train.subset(f)
        m = model.with_effects([])
        try:
            solve(m, rest, SolveOptions(sigma_ref=sigma_noise))
        except (np.linalg.LinAlgError, ValueError):
            continue
        e = residuals(m, held, jacobian=False).r.reshape(-1, 3)
        e3 = np.linalg.norm(e, axis=1)
        keep = ~gross_errors(e3)
        sig = point_sigma(m, held.q, held.context(), "tracker")
        s_par = np.zeros(held.n_obs) if sig is None else sig[held.obs_pose, held.obs_target]
        d = joint_distances(envelope_of(model.robot, rest), model, held.q)[held.obs_pose]
        d_all.append(d[keep])
        ex_all.append(e3[keep] ** 2 / 3.0 - s_par[keep] ** 2 - sigma_noise**2)
        sq_all.append(e3[keep] ** 2)
        base_all.append(s_par[keep] ** 2 + sigma_noise**2)
    if not d_all:
        return None
    d, ex = np.concatenate(d_all), np.concatenate(ex_all)
    a, b = fit_growth(d, ex)
    e2, base = np.concatenate(sq_all), np.concatenate(base_all)
    covered = float(np.mean(e2 / CHI2_3_95 <= base + a + d**2 @ b))
    b = _unseen(model, d, b)
    names = model.robot.joint_names
    return {"a_mm2": a * 1e6, "b_mm2_per_unit2": float(b.max(initial=0.0)) * 1e6,
            "b_joint_mm2_per_unit2": {n: float(v) * 1e6 for n, v in zip(names, b, strict=True)},
            "folds": len(d_all), "readings": int(len(d)), "cv_coverage_95": covered,
            "cv_block_rms_mm": float(np.sqrt(np.mean(np.concatenate(sq_all)))) * 1e3, "fraction": fraction,
            "method": "leave-block-out over the training poses: sigma_model^2 = a + sum_j b_j d_j^2, d_j the "
                      "distance outside the refit's envelope along joint j"}


def fit_growth(d: Array, ex: Array) -> tuple[float, Array]:
    """(a, b (dof,)) ≥ 0 of the least squares ``ex ≈ a + d² @ b`` — exactly, by bounded-variable least squares on
    columns and values scaled to order one: a rail's mm² and a wrist's deg² differ by orders of magnitude, and
    squared errors in m² are ~1e-9 (an iterative solver stops at its start there). ``d`` (n, dof) the readings'
    distances outside, ``ex`` (n,) their excess variance per axis [m²]."""
    X = np.column_stack([np.ones(len(d)), d**2])
    cs = np.where(X.max(axis=0) > 0, X.max(axis=0), 1.0)
    sc = float(np.abs(ex).mean()) or 1.0
    x = scipy.optimize.lsq_linear(X / cs, ex / sc, bounds=(0.0, np.inf), method="bvls").x * sc / cs
    return float(x[0]), x[1:]


def _unseen(model: FlexibleModel, d: Array, b: Array) -> Array:
    """``b`` with each joint the folds never took outside (a joint held at one value) given the largest coefficient
    of the joints of its unit: no held-back reading says how fast the error grows there, and none may say it does
    not."""
    rot = np.array([j.kind == "revolute" for j in model.robot.joints])
    unseen = ~(d > 0).any(axis=0)
    out = b.copy()
    for kind in (True, False):
        seen = (rot == kind) & ~unseen
        out[(rot == kind) & unseen] = b[seen].max(initial=0.0) if seen.any() else b.max(initial=0.0)
    return out


def attach(model: FlexibleModel, train: Dataset, sigma_noise: float) -> dict | None:
    """Measure ``model``'s own error on its training data (:func:`estimate`) and keep it on the model (PARAMS.json
    ``model_error``); what it returns. Run where a calibration is written for use, not inside the fits of a
    cross-validation (each fold would refit its folds again)."""
    model.model_error = estimate(model, train, sigma_noise)
    return model.model_error


def model_sigma(rec: dict | None, envelope: Envelope | None, model: FlexibleModel, q: Array) -> Array | None:
    """(N,) σ_model per axis [m] of each pose from a ``model_error`` record; None without one. A record with
    per-joint coefficients (``b_joint_mm2_per_unit2``) grows with each joint's distance outside; an older one
    (``b_mm2_per_unit2`` alone) with the largest."""
    if rec is None or envelope is None:
        return None
    per_joint = rec.get("b_joint_mm2_per_unit2")
    if isinstance(per_joint, dict):
        b = np.array([float(per_joint.get(n, rec["b_mm2_per_unit2"])) for n in model.robot.joint_names])
        var = rec["a_mm2"] + joint_distances(envelope, model, q) ** 2 @ b
    else:
        var = rec["a_mm2"] + rec["b_mm2_per_unit2"] * distance_out(envelope, model, q) ** 2
    return np.sqrt(np.maximum(var, 0.0)) * 1e-3


WORSE_THAN_RIGID = 1.05
"""A model whose leave-block-out RMS over its own training poses exceeds rigid's by this factor is said to
extrapolate worse than rigid (:func:`against_rigid`): 5 %, beyond the folds' scatter between models that
extrapolate alike (UR10 series C, calibrated as ``cockpit calibrate`` does: rigid 0.5077, rigid + joint
compliance 0.5072, ``seed`` 0.5520, rigid + encoder eccentricity 0.5535 mm)."""


def against_rigid(model: FlexibleModel, train: Dataset, own: dict | None, pin: bool = True,
                  rigid_cv: float | None = None) -> dict | None:
    """``model``'s leave-block-out RMS (``own``: its :func:`estimate`) against that of ``rigid`` calibrated on the
    same training poses and measured the same way — whether the richer model extrapolates worse than the plain
    geometry on the data it was given (REPORT.json ``against_rigid``: ``cv_block_rms_mm``,
    ``rigid_cv_block_rms_mm``, ``ratio``, ``worse``, ``text`` when worse). None for a model of rigid effects only,
    or without a model error. Rigid is calibrated as the model was (``pin``: :func:`kinematics.calibrate.calibrate`)
    unless its figure is given (``rigid_cv``: measured already on these poses).
    Series C of the UR10 (shoulder_pan over 128°): ``seed`` fitted with every effect 1.09× rigid's, and on series D
    (another day, the joint over 404°) it predicts 1.52 mm where rigid predicts 0.80 — what
    :func:`kinematics.guard.calibrate_for_use` acts on."""
    from .calibrate import RIGID_EFFECTS, calibrate  # calibrate's module does not import this one

    if own is None or "cv_block_rms_mm" not in own or all(e.effect in RIGID_EFFECTS for e in model.effects):
        return None
    if rigid_cv is None:
        try:
            rigid = calibrate(FlexibleModel(model.robot, "rigid"), train, None, pin=pin)
        except (FitFailed, NotEnoughData):  # no rigid fit to compare with: nothing to say
            return None
        found = estimate(rigid.model, train, rigid.result.sigma_hat)
        rigid_cv = None if found is None else found["cv_block_rms_mm"]
    if rigid_cv is None or not rigid_cv > 0:
        return None
    ratio = own["cv_block_rms_mm"] / rigid_cv
    out: dict = {"cv_block_rms_mm": own["cv_block_rms_mm"], "rigid_cv_block_rms_mm": rigid_cv,
                 "ratio": ratio, "worse": bool(ratio > WORSE_THAN_RIGID)}
    if out["worse"]:
        out["text"] = (f"this model extrapolates worse than rigid on its own training data: leave-block-out RMS "
                       f"{own['cv_block_rms_mm']:.4f} mm against rigid's {rigid_cv:.4f} mm "
                       f"({ratio:.2f}×; each quarter of the poses at one end of a joint's range predicted from the "
                       "rest) — outside the training ranges expect it to predict worse than rigid; measure over "
                       "the ranges the programs use, or calibrate rigid")
    return out
