"""Rigid registration: the tracker frame (and roughly known target positions) before any calibration.

Alternates two closed-form steps on the nominal (or current) model:
1. Kabsch: ``T_tracker_world`` from predicted world points to measured tracker points;
2. targets: each target's flange position as the mean of the measurements pulled back through the pose
   (least squares for a point fixed in the flange), for targets marked unknown.
The model's ``tracker_frame`` (and ``smr_offset``) parameters are set so that the chain reproduces the result.
"""

from __future__ import annotations

import numpy as np

from .effects.smr_offset import SmrOffset
from .effects.tracker import TrackerFrame
from .errors import NotEnoughData
from .measurements import Dataset
from .model import FlexibleModel
from .transforms import kabsch, xyz_from_rot


def register(model: FlexibleModel, data: Dataset, iterations: int = 50, solve_targets: bool | None = None) -> float:
    """Set the tracker frame (and unknown targets) of ``model`` from ``data``; returns the RMS residual [m]."""
    r = model.robot
    reg = model.registry
    if not model.has(TrackerFrame.name):
        raise ValueError("registration needs the tracker_frame effect in the model")
    if data.n_obs < 3:
        raise NotEnoughData(f"{data.source}: registration of the tracker frame needs at least 3 readings (three "
                            f"points fix a frame); the data has {data.n_obs}")
    unknown = [m for m, t in enumerate(r.targets) if (not t.known if solve_targets is None else solve_targets)
               and model.has(SmrOffset.name, t.name)]
    it = reg.select(TrackerFrame.name, "-")
    base = reg.values.copy()
    base[it] = 0.0
    ctx = data.context()
    rms = np.inf
    for _ in range(iterations if unknown else 1):
        pred = model.predict(data.q, ctx, frame="world", values=base)
        pw = pred.points[data.obs_pose, data.obs_target]
        T_tw = kabsch(data.xyz, pw)  # p_tracker = T_tw p_world
        resid = data.xyz - (pw @ T_tw[:3, :3].T + T_tw[:3, 3])
        new_rms = float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))
        if unknown:
            # Flange frames of the poses (target-independent): from the chain with zero target offsets.
            Rf, pf = _flange(model, data, base)
            p_world_meas = (data.xyz - T_tw[:3, 3]) @ T_tw[:3, :3]  # T_tw^-1 p
            for m in unknown:
                sel = data.obs_target == m
                if not np.any(sel):
                    continue
                k = data.obs_pose[sel]
                local = np.einsum("nji,nj->ni", Rf[k], p_world_meas[sel] - pf[k])
                nominal = r.targets[m].p_flange
                ix = [reg.index(f"smr_offset.{r.targets[m].name}.{c}") for c in "xyz"]
                base[ix] = local.mean(axis=0) - nominal
        if abs(rms - new_rms) < 1e-9:
            rms = new_rms
            break
        rms = new_rms
    # Tracker parameters: T_tracker_world = inv(T_world_tracker_nominal) · ΔT  →  ΔT = T_world_tracker_nom · T_tw
    dT = r.T_world_tracker @ T_tw
    reg.values[:] = base
    reg.values[it[:3]] = dT[:3, 3]
    reg.values[it[3:]] = xyz_from_rot(dT[:3, :3])
    return rms


def _flange(model: FlexibleModel, data: Dataset, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flange rotation (P, 3, 3) and origin (P, 3) in the world, from the TCP prediction."""
    pred = model.predict(data.q, data.context(), frame="world", values=values)
    R_ft = model.robot.T_flange_tcp
    R_f = pred.R_tcp @ R_ft[:3, :3].T
    p_f = pred.points[:, -1] - np.einsum("nij,j->ni", R_f, R_ft[:3, 3])
    return R_f, p_f
