"""Accuracy statistics of a model on measurements (usually held-out poses the solver never saw).

- SMR (target) error: 3D RMS, max and 3σ, per axis x/y/z. ``3σ`` of the 3D error is ``3 · √(Σ|e|² / 3K)``, three
  times the pooled per-axis σ; per axis it is ``3 · RMS(e_axis)``.
- TCP error and orientation error from the target triad: in every pose with three or more targets measured, the
  rigid transform that carries the predicted targets onto the measured ones is the pose error of the end
  effector; applied to the predicted TCP it gives the TCP position error, its angle the orientation error.
- Gross errors (beyond 6 robust σ and 0.1 mm) are listed and left out of the statistics; ``all_targets`` keeps them.
- The seed's "combined accuracy of two TCPs 150 mm apart": the same for the TCP and a second TCP 150 mm from it
  along the tool's x axis, the worse of the two per pose; ``named_tcps``: the same for every named TCP of the cell.
"""

from __future__ import annotations

import numpy as np

from .measurements import Dataset
from .model import FlexibleModel
from .transforms import Array, kabsch, rotation_angle

SECOND_TCP_M = 0.150


def _stats(e: Array) -> dict:
    """Statistics [mm] of errors (K, 3) [m]."""
    if len(e) == 0:
        return {"n": 0}
    n3 = np.linalg.norm(e, axis=1)
    ax = np.sqrt(np.mean(e**2, axis=0))
    return {
        "n": int(len(e)),
        "rms_mm": float(np.sqrt(np.mean(n3**2)) * 1e3),
        "max_mm": float(n3.max() * 1e3),
        "three_sigma_mm": float(3 * np.sqrt(np.mean(n3**2) / 3) * 1e3),
        "per_axis_rms_mm": {k: float(v * 1e3) for k, v in zip("xyz", ax, strict=True)},
        "per_axis_three_sigma_mm": {k: float(3 * v * 1e3) for k, v in zip("xyz", ax, strict=True)},
    }


OUTLIER_K = 6.0
OUTLIER_FLOOR_M = 1e-4


def gross_errors(e3: Array) -> np.ndarray:
    """Readings whose 3D error exceeds 6 robust σ (and 0.1 mm): mis-seated SMRs, broken beams."""
    if len(e3) < 5:
        return np.zeros(len(e3), dtype=bool)
    s = np.median(e3) / 1.5382
    return e3 > max(OUTLIER_K * s * 1.5382, OUTLIER_FLOOR_M)


def evaluate(model: FlexibleModel, data: Dataset, exclude_outliers: bool = True) -> dict:
    """Accuracy of ``model`` on ``data``. Gross errors are listed and left out of the statistics
    (``all_targets`` keeps them)."""
    pred = model.predict(data.q, data.context(), frame="tracker")
    p_pred = pred.points[data.obs_pose, data.obs_target]
    e_all = p_pred - data.xyz
    bad = gross_errors(np.linalg.norm(e_all, axis=1)) if exclude_outliers else np.zeros(data.n_obs, dtype=bool)
    keep = ~bad
    e = e_all[keep]
    out = {"targets": _stats(e), "all_targets": _stats(e_all),
           "outliers": [{"pose": data.pose_ids[data.obs_pose[k]], "smr": data.target_names[data.obs_target[k]],
                         "error_mm": float(np.linalg.norm(e_all[k]) * 1e3)} for k in np.flatnonzero(bad)]}
    # End-effector pose error from the triad.
    tcp_err, tcp2_err, rot_err = [], [], []
    x_tool = pred.R_tcp[:, :, 0]
    # every named TCP of the cell, from the flange pose the model predicts
    R_f = pred.R_tcp @ model.robot.T_flange_tcp[:3, :3].T
    p_f = pred.points[:, -1] - np.einsum("nij,j->ni", R_f, model.robot.T_flange_tcp[:3, 3])
    named = {t.name: p_f + np.einsum("nij,j->ni", R_f, t.T_flange_tcp[:3, 3]) for t in model.robot.tcps}
    named_err: dict[str, list] = {n: [] for n in named}
    op, ot = data.obs_pose[keep], data.obs_target[keep]
    meas = data.xyz[keep]
    for k in np.unique(op):
        sel = op == k
        if sel.sum() < 3:
            continue
        T = kabsch(meas[sel], pred.points[k, ot[sel]])
        tcp = pred.points[k, -1]
        tcp2 = tcp + SECOND_TCP_M * x_tool[k]
        e1 = T[:3, :3] @ tcp + T[:3, 3] - tcp
        e2 = T[:3, :3] @ tcp2 + T[:3, 3] - tcp2
        tcp_err.append(e1)
        tcp2_err.append(e1 if np.linalg.norm(e1) >= np.linalg.norm(e2) else e2)
        rot_err.append(float(rotation_angle(T[:3, :3])))
        for n, p in named.items():
            named_err[n].append(T[:3, :3] @ p[k] + T[:3, 3] - p[k])
    out["tcp"] = _stats(np.array(tcp_err).reshape(-1, 3))
    out["named_tcps"] = {n: _stats(np.array(v).reshape(-1, 3)) for n, v in named_err.items()}
    out["two_tcp_150mm"] = _stats(np.array(tcp2_err).reshape(-1, 3))
    if rot_err:
        r = np.degrees(np.array(rot_err))
        out["orientation"] = {"n": len(r), "rms_deg": float(np.sqrt(np.mean(r**2))), "max_deg": float(r.max()),
                              "three_sigma_deg": float(3 * np.sqrt(np.mean(r**2)))}
    else:
        out["orientation"] = {"n": 0}
    return out


def table(rows: dict[str, dict]) -> str:
    """A short text table of evaluations side by side (e.g. nominal vs calibrated)."""
    names = list(rows)
    lines = [f"{'held-out error [mm]':<26}" + "".join(f"{n:>14}" for n in names)]

    def line(label: str, get) -> None:
        vals = []
        for n in names:
            try:
                v = get(rows[n])
                vals.append(f"{v:>14.4f}")
            except (KeyError, TypeError):
                vals.append(f"{'-':>14}")
        lines.append(f"{label:<26}" + "".join(vals))

    line("SMR 3D RMS", lambda r: r["targets"]["rms_mm"])
    line("  with gross errors", lambda r: r["all_targets"]["rms_mm"])
    line("SMR 3D max", lambda r: r["targets"]["max_mm"])
    line("SMR 3D 3σ", lambda r: r["targets"]["three_sigma_mm"])
    for a in "xyz":
        line(f"  {a} 3σ", lambda r, a=a: r["targets"]["per_axis_three_sigma_mm"][a])
    line("TCP 3D RMS (triad)", lambda r: r["tcp"]["rms_mm"])
    line("TCP 3D 3σ (triad)", lambda r: r["tcp"]["three_sigma_mm"])
    line("two TCPs 150 mm, 3σ", lambda r: r["two_tcp_150mm"]["three_sigma_mm"])
    line("orientation RMS [deg]", lambda r: r["orientation"]["rms_deg"])
    line("gross errors left out", lambda r: float(len(r["outliers"])))
    return "\n".join(lines)


def rss_of(r: Array) -> float:
    """Residual sum of squares [m²] of stacked residuals (K·3,), gross errors left out."""
    e = r.reshape(-1, 3)
    return float(np.sum(e[~gross_errors(np.linalg.norm(e, axis=1))] ** 2))
