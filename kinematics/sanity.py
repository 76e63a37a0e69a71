"""Sanity checks around a fit: enough data before it, a plausible result after it, and the likely cause when not.

Before the solve, :func:`check_enough_data` refuses (:class:`NotEnoughData`) data that cannot determine the
model: fewer than 3 readings (a tracker frame needs three points), every pose alike, or no more residuals
(3 per reading: x, y, z) than the model has identifiable parameters. That count comes from the model's Jacobian
on a rich set of random poses inside the limits (the data's targets and conditions): what any data set has to
pin down, whatever its poses. Parameters with a prior or in a penalty are not counted (the prior determines them).

After the solve, :func:`check_fit` makes a fit whose training RMS is not finite or above :data:`ABSURD_RMS_MM`,
or that stopped at its iteration limit while still improving, a failure (:class:`FitFailed`) whose message
carries the causes :func:`hints` finds in the data: joint columns in radians, x, y, z in metres (or another
unit), every pose alike, joint values outside their limits. The CLI exits 3 on it, the server marks the job
failed with the message.
"""

from __future__ import annotations

import numpy as np

from .errors import FitFailed, NotEnoughData
from .identifiability import analyse
from .measurements import Dataset
from .model import FlexibleModel
from .robot import Robot
from .solver import SolveResult

ABSURD_RMS_MM = 10.0
"""A calibrated fit's training RMS [mm] above this is absurd for any robot the cockpit knows (tracker noise is
~0.02 mm, an uncalibrated industrial robot is off by ~1–5 mm, a fit leaves ≲ 1 mm)."""
STALL_WINDOW = 10
STALL_FRACTION = 0.01
"""A fit that stops at its iteration limit fails when its cost still fell by more than this fraction over its
last :data:`STALL_WINDOW` iterations (one that has levelled off is kept, with a warning)."""
STRUCTURE_POSES = 60
"""Random poses (at least) for the identifiable-parameter count."""


def _where(data: Dataset) -> str:
    return "" if data.source == "<memory>" else f"{data.source}: "


def distinct_poses(data: Dataset) -> int:
    """Number of different joint configurations in the data."""
    return len(np.unique(np.round(data.q, 12), axis=0)) if data.n_poses else 0


def identifiable_count(model: FlexibleModel, data: Dataset) -> int:
    """How many of the model's active parameters (without a prior) rich data with ``data``'s targets and
    conditions can identify."""
    reg = model.registry
    act = reg.active_indices
    if not len(act):
        return 0
    free = ~np.isfinite(reg.prior_sigma[act])
    for pen in reg.penalties:
        free &= ~np.isin(act, pen.indices)
    if not free.any():
        return 0
    robot = model.robot
    targets = np.unique(data.obs_target)
    n = max(STRUCTURE_POSES, 2 * int(np.ceil(len(act) / (3 * max(len(targets), 1)))) + 10)
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.lower, robot.upper, size=(n, robot.dof))
    ctx = data.context(np.arange(n) % max(data.n_poses, 1)) if data.n_poses else None
    pred = model.predict(q, ctx, frame="tracker", jacobian=True)
    assert pred.J is not None
    J = pred.J[:, targets].reshape(-1, len(act))[:, free]
    names = [reg.params[i].name for i in act[free]]
    return len(analyse(J, names).keep)


def check_readings(data: Dataset) -> None:
    """Raise :class:`NotEnoughData` when ``data`` cannot fit any model: fewer than 3 readings, or one configuration
    (cheap: no model needed, so the server can refuse such data before it starts a job)."""
    w = _where(data)
    if data.n_obs < 3:
        raise NotEnoughData(f"{w}{data.n_obs} reading{'s' if data.n_obs != 1 else ''}: a calibration needs at "
                            "least 3 (three points fix the tracker frame), and more poses than the model has "
                            "parameters to spread over")
    if data.n_poses > 1 and distinct_poses(data) == 1:
        zero = " (all zero)" if not np.any(data.q) else ""
        raise NotEnoughData(f"{w}every pose has the same joint values{zero}: the robot never moved, so nothing "
                            "about its geometry can be told from the data (are the joint columns filled in?)")


def check_enough_data(model: FlexibleModel, data: Dataset) -> None:
    """Raise :class:`NotEnoughData` when ``data`` cannot determine ``model``'s active parameters."""
    check_readings(data)
    w = _where(data)
    n_id = identifiable_count(model, data)
    rows = 3 * data.n_obs
    if rows <= n_id:
        per_pose = data.n_obs / data.n_poses
        need = int(np.ceil((n_id + 1) / (3 * per_pose)))
        raise NotEnoughData(
            f"{w}the model has {n_id} identifiable parameters and each reading gives 3 residuals (x, y, z): a fit "
            f"needs more residuals than parameters: it needs at least {need} poses with {per_pose:.3g} readings each "
            f"(several times that for a good fit); the data has {data.n_poses} poses ({data.n_obs} readings, "
            f"{rows} residuals). Measure more poses, or fit a smaller model (e.g. rigid)")


def hints(robot: Robot, data: Dataset) -> list[str]:
    """Likely causes of a bad fit that the data shows: units, poses alike, joints outside their limits."""
    out: list[str] = []
    if not data.n_poses:
        return out
    q_file = robot.to_file(data.q)
    rev = [k for k, j in enumerate(robot.joints) if j.kind == "revolute"]
    if rev and data.n_poses >= 3:
        vals = np.abs(q_file[:, rev])
        if vals.max() <= 2 * np.pi * 1.01 and np.ptp(q_file[:, rev], axis=0).max() > 0.05:
            out.append("joint values look like radians: the file's columns are degrees")
    if data.n_poses > 1 and distinct_poses(data) == 1:
        out.append("every pose has the same joint values" + (" (all zero)" if not np.any(data.q) else ""))
    elif data.n_obs >= 3:
        # the spread of the measured points against the spread the nominal robot predicts for these poses
        pred = FlexibleModel(robot, []).predict(data.q, data.context(), frame="world").points
        p = pred[data.obs_pose, data.obs_target]
        span_pred = float(np.linalg.norm(np.ptp(p, axis=0)))
        span_meas = float(np.linalg.norm(np.ptp(data.xyz, axis=0)))
        if span_pred > 0.05:
            ratio = span_meas / span_pred
            if 3e-4 < ratio < 3e-3:
                out.append("x, y, z look like metres: the file's columns are mm")
            elif not 0.5 < ratio < 2.0:
                out.append(f"the measured points span {span_meas * 1e3:.4g} mm but the robot's predicted points "
                           f"for these poses span {span_pred * 1e3:.4g} mm: are x, y, z in mm, and is the file "
                           f"of {robot.name}?")
    lo, hi = robot.lower, robot.upper
    outside = int(np.sum((data.q < lo - 1e-9) | (data.q > hi + 1e-9)))
    if outside > max(1, data.q.size // 20):
        out.append(f"{outside} joint values are outside the joint limits: are the joint columns in the "
                   "robot's order and units (revolute deg, prismatic mm)?")
    return out


def check_fit(robot: Robot, data: Dataset, result: SolveResult, report: dict | None = None) -> None:
    """Raise :class:`FitFailed` (with the hints) when a fit's training RMS is absurd, or it stopped at its
    iteration limit with the cost still falling by more than :data:`STALL_FRACTION` over its last
    :data:`STALL_WINDOW` iterations (a fit that stops there having levelled off is kept, with a warning).
    ``report`` gets ``status`` (``ok`` / ``failed``) and ``warnings``; when failed, ``failure`` and ``hints``."""
    problems, warnings = fit_problems(robot, result)
    if report is not None:
        report["status"] = "failed" if problems else "ok"
        report["warnings"] = warnings
    if not problems:
        return
    found = hints(robot, data)
    msg = f"the fit failed: {_where(data)}{'; '.join(problems)}. " + (
        "Likely cause: " + "; ".join(found) if found else
        "Check that the file is of this robot, its joint columns in order and in deg / mm, x, y, z in mm; or fit "
        "a smaller model")
    if report is not None:
        report["failure"] = msg
        report["hints"] = found
    raise FitFailed(msg, report, found)


def fit_problems(robot: Robot, result: SolveResult) -> tuple[list[str], list[str]]:
    """What :func:`check_fit` finds in a fit: the problems that fail it and the warnings that keep it."""
    rms_mm = result.rms * 1e3
    problems: list[str] = []
    warnings: list[str] = []
    if not np.isfinite(rms_mm):
        problems.append("the training RMS is not finite")
    elif rms_mm > ABSURD_RMS_MM:
        problems.append(f"training RMS {rms_mm:.4g} mm is absurd for {robot.name} (a fit leaves ≲ 1 mm; the "
                        f"limit is {ABSURD_RMS_MM:g} mm)")
    if not result.converged:
        costs = [c for _, c, _ in result.history]
        falling = (costs[-STALL_WINDOW - 1] - costs[-1]) / max(costs[-1], 1e-300) if len(costs) > STALL_WINDOW \
            else np.inf
        what = f"the solver stopped after {result.iterations} iterations without converging"
        if falling > STALL_FRACTION:
            problems.append(what + (f" (the cost still fell {falling * 100:.2g} % over its last {STALL_WINDOW} "
                                    "iterations)" if np.isfinite(falling) else ""))
        else:
            warnings.append(what + f"; the cost had levelled off (< {STALL_FRACTION * 100:g} % over its last "
                            f"{STALL_WINDOW} iterations), so the fit is kept")
    return problems, warnings
