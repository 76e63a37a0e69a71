"""Step 4, how far: the verdict against the floor, the warning when the added effects raise the held-out RMS,
the hand-off to the remaining-gap breakdown (:mod:`kinematics.breakdown`) and REPORT.json."""

from __future__ import annotations

import numpy as np

from ..breakdown import remaining_breakdown
from ..calibrate import Calibration
from ..effects.geometry import LinkGeometry
from ..measurements import Dataset
from ..model import FlexibleModel
from ..residuals import residuals
from ..robot import Robot
from ..spec import EffectInstance, sort_instances
from ..validation import gross_errors
from .options import AT_FLOOR, DiagnoseOptions

REPORT_KEYS = {
    "noise_floor_mm": "the noise floor: √3 σ per axis, mm",
    "noise_sigma_axis_mm": "the tracker's σ per axis, mm",
    "noise_floor_source": "where the floor comes from (target distances, or `--noise-mm`)",
    "baseline": "the current model calibrated: `model`, `calibration_rms_mm`, `cv_rms_mm`, `cv_range_rms_mm` "
                "(leaving out the ends of each joint's range, of the volume and of time: extrapolation), "
                "`holdout_rms_mm`, `n_parameters`, "
                "`held_parameters` (near-dependent ones held during the search)",
    "data": "`training_poses`, `training_readings`, `holdout_poses`, `holdout_readings`, `holdout_tracker`, "
            "`enough` (whether the training poses are enough for the candidates), `holdout_poses_in_training`, "
            "`file`",
    "sources": "which data each figure comes from (`selection`, `holdout_rms_mm`, `where`, `remaining_breakdown`)",
    "where": "structure in the held-out residuals: `[{factor, what, strength, p_value, log10_p}]`, most "
             "significant first",
    "where_after": "the same after the added effects",
    "candidates": "the refitted candidates of the first step: `effect`, `location`, `options`, `label`, `cv_rms_mm`, "
                  "`holdout_rms_mm`, `p_value`, `log10_p`, `n_parameters`, `n_effective`, `bic`, `score_log10_p`, "
                  "`cv_range_rms_mm` (where a rule compared it: those near the best)",
    "n_candidates": "how many candidates the score test ranked",
    "steps": "the added effects in order: `label`, `cv_rms_mm_before`/`_after`, `cv_range_rms_mm_before`/`_after` "
             "(leave-range-out), `holdout_rms_mm_before`/`_after`, "
             "`p_value`, `log10_p`, `n_parameters`, `n_effective`, `gap_closed`",
    "verdict": "`status` (`none`, `explained`, `partly_explained`, `unexplained`), `remaining_rms_mm`, "
               "`remaining_vs_floor`, `baseline_vs_floor`, `unexplained_where`, `remaining_breakdown`, "
               "`remaining_text`, `warning`",
    "final_model": "the final model's effect labels",
    "rejected_after_fit": "choices rejected once fitted to convergence (both figures)",
    "rejected_implausible": "candidates the training data do not vary enough, and choices whose fit leaves what real "
                            "robots have (`label`, `why`, …)",
    "recommended": "the added effects worth keeping: the steps up to the lowest held-out RMS",
    "final_clamped": "parameters of the final model the data put outside what real robots have, held at their "
                     "range's edge and the rest refitted (`name`, `fitted`, `held`, `unit`), as `calibrate` holds "
                     "a fit",
}
"""REPORT.json of a diagnosis, its top-level keys (the reference's schema)."""


def make_verdict(steps: list[dict], base_hold: float, current_hold: float, floor: float, where_after: list[dict]) -> dict:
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


def recommended(steps: list[dict], base_hold: float) -> list[str]:
    """The labels of the steps worth adding: the first steps up to the one of lowest held-out RMS, none when no step
    lowers it below the baseline's (a model worse than the current one on poses it has not seen is never offered:
    the demo's 33 training poses added five effects, two of them raising the held-out RMS)."""
    best, k_best = base_hold * 1e3, 0
    for k, s in enumerate(steps, 1):
        if s["holdout_rms_mm_after"] < best:
            best, k_best = s["holdout_rms_mm_after"], k
    return [s["label"] for s in steps[:k_best]]


RESIDUALS_PER_PARAMETER = 10
"""Residuals per fitted parameter a diagnosis wants (three a reading) before it can tell effects of a candidate's
size apart from noise."""


def enough_data(model: FlexibleModel, sizes: list[int], train: Dataset) -> dict:
    """Whether the training poses are enough for the candidates: the baseline's parameters plus a typical
    candidate's (the 90th percentile of their sizes) at :data:`RESIDUALS_PER_PARAMETER` each, in poses of this
    data set's readings per pose. ``text`` says so when they are not."""
    p_base = int(model.registry.active.sum())
    p_cand = int(np.percentile(sizes, 90)) if sizes else 0
    per_pose = 3.0 * train.n_obs / max(train.n_poses, 1)
    need = int(np.ceil(RESIDUALS_PER_PARAMETER * (p_base + p_cand) / max(per_pose, 1e-9)))
    out: dict = {"training_poses": train.n_poses, "needed_poses": need, "enough": train.n_poses >= need}
    if not out["enough"]:
        out["text"] = (f"{train.n_poses} training poses: effects of this size ({p_base} parameters of the current "
                       f"model and {p_cand} of a typical candidate) need about {need}; measure more or hold out less")
    return out


def make_report(robot: Robot, spec: str | list[EffectInstance], insts: list[EffectInstance], cal: Calibration,
            sets: tuple[Dataset, Dataset, np.ndarray], noise: tuple[float, float, str], base: tuple[float, float, float],
            wheres: tuple[list[dict], list[dict]],
            ranked_first: list[dict], n_candidates: int, steps: list[dict], verdict: dict, model: FlexibleModel,
            opts: DiagnoseOptions) -> dict:
    """REPORT.json of the diagnosis."""
    train, hold, folds = sets
    sigma, floor, floor_source = noise
    base_cv, base_hold, base_range = base
    where_before, where_after = wheres
    base_train = cal.result.rms
    return {
        "noise_floor_mm": floor * 1e3,
        "noise_sigma_axis_mm": sigma * 1e3,
        "noise_floor_source": floor_source,
        "baseline": {"model": spec if isinstance(spec, str) else "+".join(e.label for e in insts),
                     "calibration_rms_mm": base_train * 1e3, "cv_rms_mm": base_cv * 1e3,
                     "cv_range_rms_mm": base_range * 1e3 if np.isfinite(base_range) else None,
                     "holdout_rms_mm": base_hold * 1e3,
                     "n_parameters": int(cal.model.registry.active.sum())},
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


def step_record(best: dict, cv_before: float, hold_before: float, base_hold: float, floor: float) -> dict:
    return {"effect": best["effect"], "location": best["location"], "options": best["options"],
            "label": best["label"], "cv_rms_mm_before": cv_before * 1e3, "cv_rms_mm_after": best["cv_rms_mm"],
            "holdout_rms_mm_before": hold_before * 1e3, "holdout_rms_mm_after": best["holdout_rms_mm"],
            "p_value": best["p_value"], "log10_p": best["log10_p"], "n_parameters": best["n_parameters"],
            "n_effective": best["n_effective"],
            "gap_closed": float((hold_before - best["holdout_rms_mm"] / 1e3) / max(base_hold - floor, 1e-12))}


def hold_breakdown(model: FlexibleModel, hold: Dataset, sigma: float) -> dict:
    """The remaining held-out error split into noise, repeatability, time/temperature, pose-dependent, other; where
    a pose-dependent part is placed at a joint's angle, the link that carries it (:func:`carrier`)."""
    e = residuals(model, hold, jacobian=False).r.reshape(-1, 3)
    keep = ~gross_errors(np.linalg.norm(e, axis=1))
    data = hold.without_readings(~keep)
    rev = np.array([j.kind == "revolute" for j in model.robot.joints])
    out = remaining_breakdown(data, e[keep], sigma, rev)
    if out["pose_dependent_where"]:
        out["pose_dependent_carrier"] = carrier(model, data, e[keep], out["pose_dependent_where"][0]["factor"])
    return out


CARRIER_MIN = 0.05
"""The least out-of-fold share of the remaining residuals' sum of squares that a link must explain to be named."""


def carrier(model: FlexibleModel, data: Dataset, e: np.ndarray, driver: str, folds: int = 5) -> dict | None:
    """Which link carries a pose-dependent rest that ``driver``'s angle drives (issue 24: a q1 axis tilt turning
    with the q3 angle is q1's, whatever angle moves it). For each revolute joint i with a joint after it, the six
    small motions of the frame that turns with i (the next joint's geometry ΔA: a constant transform from it) with
    coefficients that are Fourier terms of the driver's angle up to order 2 (polynomials of its position for a
    rail), are fitted to the residuals ``e`` (K, 3) of ``data``; the link whose motions explain the largest share
    of their sum of squares out of fold (by pose) carries it: a rest of one link's frame is constant there up to the
    driver's modulation, in another link's frame it also turns with the joints between. ``{"joint", "share",
    "driven_by", "shares"}`` or None (none reaches :data:`CARRIER_MIN`)."""
    robot = model.robot
    names = [j.name for j in robot.joints]
    if driver not in names or data.n_obs < 4 * folds:
        return None
    geo = LinkGeometry.name
    m = model.with_effects(geo)
    reg = m.registry
    links = [(names[k], ix) for k in range(len(names) - 1)
             if robot.joints[k].kind == "revolute" and len(ix := reg.select(geo, names[k + 1]))]
    if not links:
        return None
    act, mask = reg.active.copy(), np.zeros(len(reg.active), dtype=bool)
    mask[np.concatenate([ix for _, ix in links])] = True
    reg.active[:] = mask
    try:
        J = residuals(m, data).J
    finally:
        reg.active[:] = act
    assert J is not None
    cols = np.flatnonzero(mask)  # the Jacobian's columns: the geometry's parameters, in order
    x = data.q[data.obs_pose, names.index(driver)]
    if robot.joints[names.index(driver)].kind == "revolute":
        B = np.column_stack([np.ones_like(x), np.cos(x), np.sin(x), np.cos(2 * x), np.sin(2 * x)])
    else:
        u = (x - x.min()) / max(float(np.ptp(x)), 1e-12) * 2 - 1
        B = np.column_stack([u**k for k in range(5)])
    r = e.reshape(-1)
    fold = np.repeat(data.obs_pose % folds, 3)
    total = float(r @ r)
    shares: dict[str, float] = {}
    for name, ix in links:
        X = (J[:, np.searchsorted(cols, ix)][:, :, None] * np.repeat(B, 3, axis=0)[:, None, :]).reshape(len(r), -1)
        pred = np.zeros_like(r)
        for f in range(folds):
            tr, te = fold != f, fold == f
            coef = np.linalg.lstsq(X[tr], r[tr], rcond=1e-10)[0]
            pred[te] = X[te] @ coef
        shares[name] = max(0.0, 1.0 - float(np.sum((r - pred) ** 2)) / total) if total > 0 else 0.0
    best = max(shares, key=lambda k: shares[k])
    if shares[best] < CARRIER_MIN:
        return None
    return {"joint": best, "share": shares[best], "driven_by": driver, "shares": shares}
