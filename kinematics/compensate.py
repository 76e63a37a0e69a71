"""Run-time use of a calibration: compensated forward and inverse kinematics, and URDF export.

Compensated IK finds the joint commands that put the *real* TCP (the calibrated model, every effect including
deflection under the current payload) at a target pose ``T_world_tcp``: it is seeded from nominal IK and
corrected by Newton steps on the calibrated model, batched over targets. Joints named in ``hold`` (the rail
on a redundant robot) keep their given values.

Errors: position ``p_target − p``; orientation ``log(R_target Rᵀ)`` (world axis-angle).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .model import Context, FlexibleModel
from .robot import Robot
from .transforms import Array, make_T, rot_axis


@dataclass
class IKResult:
    q: Array
    """(N, dof) joint values [rad, m]."""
    pos_err: Array
    """(N,) remaining TCP position error [m]."""
    rot_err: Array
    """(N,) remaining orientation error [rad]."""
    within_limits: np.ndarray
    converged: np.ndarray
    iterations: int


def _log_rot(R: Array) -> Array:
    """Axis-angle vectors (N, 3) of rotations (N, 3, 3)."""
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    th = np.arccos(c)
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    s = np.sin(th)
    f = np.where(s > 1e-9, th / np.maximum(2 * s, 1e-300), 0.5)
    return v * f[:, None]


def tcp_error(model: FlexibleModel, q: Array, T_target: Array, ctx: Context | None = None,
              joint_jacobian: bool = False, frame: str = "world") -> tuple[Array, Array | None]:
    """Stacked 6-D TCP error (N, 6) [m, rad] in ``frame`` (world or tracker), and the joint Jacobian."""
    pred = model.predict(q, ctx, frame=frame, joint_jacobian=joint_jacobian)
    e = np.concatenate([T_target[:, :3, 3] - pred.points[:, -1],
                        _log_rot(T_target[:, :3, :3] @ np.swapaxes(pred.R_tcp, -1, -2))], axis=1)
    return e, pred.Jq


def solve_ik(model: FlexibleModel, T_target: Array, q_seed: Array, hold: list[str] | None = None,
             ctx: Context | None = None, tol_pos: float = 1e-8, tol_rot: float = 1e-8, max_iter: int = 60,
             damping: float = 1e-6, frame: str = "world") -> IKResult:
    """Newton / damped least squares on ``model`` from ``q_seed`` (N, dof) to targets ``T_target`` (N, 4, 4)
    given in ``frame``."""
    robot = model.robot
    q = np.array(q_seed, dtype=float, copy=True)
    held = np.array([j.name in (hold or []) for j in robot.joints])
    free = np.flatnonzero(~held)
    n = len(q)
    e = np.zeros((n, 6))
    todo = np.arange(n)  # poses still iterating: only those are evaluated again
    it = 0
    while it < max_iter:
        it += 1
        sub_ctx = _sub_context(ctx, todo)
        e_t, Jq = tcp_error(model, q[todo], T_target[todo], sub_ctx, joint_jacobian=True, frame=frame)
        e[todo] = e_t
        open_ = (np.linalg.norm(e_t[:, :3], axis=1) > tol_pos) | (np.linalg.norm(e_t[:, 3:], axis=1) > tol_rot)
        todo, e_t = todo[open_], e_t[open_]
        if not len(todo):
            break
        assert Jq is not None
        J = Jq[open_][:, :, free]
        JT = np.swapaxes(J, -1, -2)
        # Levenberg–Marquardt damping that fades as the error does (robust near singular poses)
        mu = damping + np.sum(e_t**2, axis=1)
        A = JT @ J + mu[:, None, None] * np.eye(len(free))
        step = np.linalg.solve(A, (JT @ e_t[..., None]))[..., 0]
        # keep steps moderate far from the solution
        big = np.abs(step).max(axis=1, keepdims=True)
        step = step * np.minimum(1.0, 0.5 / np.maximum(big, 1e-300))
        q[np.ix_(todo, free)] += step
    if len(todo):
        e[todo], _ = tcp_error(model, q[todo], T_target[todo], _sub_context(ctx, todo), frame=frame)
    pe = np.linalg.norm(e[:, :3], axis=1)
    re = np.linalg.norm(e[:, 3:], axis=1)
    lim = np.all((q >= robot.lower - 1e-9) & (q <= robot.upper + 1e-9), axis=1)
    return IKResult(q, pe, re, lim, (pe <= tol_pos) & (re <= tol_rot), it)


def _sub_context(ctx: Context | None, idx: np.ndarray) -> Context | None:
    if ctx is None:
        return None
    def pick(a: Array | None) -> Array | None:
        return None if a is None else np.asarray(a)[idx]
    return Context(time_s=pick(ctx.time_s), temp_c=pick(ctx.temp_c), payload_kg=pick(ctx.payload_kg))


def wrap_to_limits(robot: Robot, q: Array) -> Array:
    """Revolute joints shifted by whole turns into their limits where that is possible."""
    q = q.copy()
    for k, j in enumerate(robot.joints):
        if j.kind != "revolute":
            continue
        for shift in (-2 * np.pi, 2 * np.pi):
            cand = q[:, k] + shift
            fix = ((q[:, k] < j.lower) | (q[:, k] > j.upper)) & (cand >= j.lower) & (cand <= j.upper)
            q[fix, k] = cand[fix]
    return q


def seed_configurations(robot: Robot, T_target: Array, rng: np.random.Generator, n_random: int = 6) -> list[Array]:
    """Starting points for nominal IK: a heuristic one facing the target, then random ones inside the limits."""
    n = len(T_target)
    mid = 0.5 * (robot.lower + robot.upper)
    heur = np.broadcast_to(np.where(np.isfinite(mid), mid, 0.0), (n, robot.dof)).copy()
    names = robot.joint_names
    for k, j in enumerate(robot.joints):
        if j.kind == "prismatic" and j.axis[0] == 1.0 and k == 0:
            heur[:, k] = np.clip(T_target[:, 0, 3] - robot.T_world_base[0, 3], j.lower, j.upper)
    rev = [k for k, j in enumerate(robot.joints) if j.kind == "revolute"]
    if rev:
        k1 = rev[0]
        base_x = heur[:, 0] if robot.joints[0].kind == "prismatic" else 0.0
        heur[:, k1] = np.arctan2(T_target[:, 1, 3], T_target[:, 0, 3] - base_x)
        for k in rev[1:]:
            heur[:, k] = np.clip(0.0, robot.joints[k].lower, robot.joints[k].upper)
        if "q5" in names:  # wrist bent a little: away from the q4/q6 singularity
            heur[:, names.index("q5")] = np.radians(30.0)
    seeds = [heur]
    for _ in range(n_random):
        s = rng.uniform(robot.lower, robot.upper, size=(n, robot.dof))
        s[:, ~np.array([j.kind == "revolute" for j in robot.joints])] = heur[:, ~np.array(
            [j.kind == "revolute" for j in robot.joints])]
        seeds.append(s)
    return seeds


def nominal_ik(robot: Robot, T_target: Array, q_seed: Array | None = None, hold: list[str] | None = None,
               rng: np.random.Generator | None = None, n_random: int = 12) -> IKResult:
    """IK of the nominal robot, multi-start, preferring converged solutions inside the limits."""
    rng = rng or np.random.default_rng(0)
    nominal = FlexibleModel(robot, [])
    seeds = [q_seed] if q_seed is not None else []
    seeds += seed_configurations(robot, T_target, rng, n_random)
    if q_seed is not None and hold:
        held = [k for k, j in enumerate(robot.joints) if j.name in hold]
        for s in seeds[1:]:
            s[:, held] = q_seed[:, held]
    best: IKResult | None = None
    for s in seeds:
        if best is None:
            idx = np.arange(len(T_target))
        else:
            idx = np.flatnonzero(~(best.converged & best.within_limits))
            if not len(idx):
                break
        res = solve_ik(nominal, T_target[idx], s[idx], hold, tol_pos=1e-7, tol_rot=1e-7, max_iter=80, damping=1e-6)
        res.q[:] = wrap_to_limits(robot, res.q)
        res.within_limits[:] = np.all((res.q >= robot.lower - 1e-9) & (res.q <= robot.upper + 1e-9), axis=1)
        if best is None:
            best = res
            continue
        take = res.converged & res.within_limits
        t = idx[take]
        best.q[t] = res.q[take]
        best.pos_err[t], best.rot_err[t] = res.pos_err[take], res.rot_err[take]
        best.converged[t], best.within_limits[t] = True, True
    assert best is not None
    return best


def compensated_ik(model: FlexibleModel, T_target: Array, q_seed: Array | None = None, hold: list[str] | None = None,
                   ctx: Context | None = None, tol: float = 1e-7, frame: str = "world") -> IKResult:
    """Joint commands putting the calibrated model's TCP at ``T_target`` (N, 4, 4): nominal IK, then Newton.

    ``frame="tracker"``: targets in the tracker (cell measurement) frame, the frame the calibration is tied to;
    the nominal IK seed then works in the world frame the calibrated tracker frame implies.
    """
    T_seed = tracker_placement(model)[None] @ T_target if frame == "tracker" else T_target
    nom = nominal_ik(model.robot, T_seed, q_seed, hold)
    return solve_ik(model, T_target, nom.q, hold, ctx, tol_pos=tol, tol_rot=tol, frame=frame)


def tracker_placement(model: FlexibleModel) -> Array:
    """``T_world_tracker`` (4, 4) of the model's tracker frame (drift at t = 0)."""
    from .transforms import pose_to_T

    r = model.robot
    T_tw = np.linalg.inv(r.T_world_tracker)
    if model.has("tracker_frame"):
        reg = model.registry
        it = reg.select("tracker_frame", "-")
        T_tw = T_tw @ pose_to_T(reg.values[it[:3]], reg.values[it[3:]])
    return np.asarray(np.linalg.inv(T_tw), dtype=float)


# ---------------------------------------------------------------------------------------------- URDF export
NOT_IN_URDF = ("tracker_frame", "tracker_drift", "smr_offset", "encoder_eccentricity", "joint_harmonic",
               "joint_error_map", "joint_compliance", "link_compliance", "payload", "thermal_expansion",
               "rail_straightness", "rail_local_anomaly")


def _urdf_rpy(R: Array) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1, 1)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def _rpy_matrix(rpy: Array) -> Array:
    r, p, y = rpy
    return rot_axis(np.array([0, 0, 1.0]), np.array(y)) @ rot_axis(np.array([0, 1.0, 0]), np.array(p)) @ rot_axis(
        np.array([1.0, 0, 0]), np.array(r))


def correction(model: FlexibleModel, k: int) -> Array:
    """The geometric correction C (4, 4) of chain joint ``k`` in its own frame: ΔA · joint offset."""
    j = model.robot.joints[k]
    reg = model.registry
    geo = "rail_geometry" if j.kind == "prismatic" else "link_geometry"
    C = np.eye(4)
    if model.has(geo, j.name):
        v = reg.values[reg.select(geo, j.name)]
        ax = np.eye(3)
        for c in range(3):
            C[:3, 3] += C[:3, :3] @ ax[c] * v[c]
        for c in range(3):
            C[:3, :3] = C[:3, :3] @ rot_axis(ax[c], np.array(v[3 + c]))
    if model.has("joint_offset", j.name):
        off = float(reg.values[reg.index(f"joint_offset.{j.name}.offset")])
        if j.kind == "revolute":
            C = C @ make_T(rot_axis(j.axis, np.array(off)), np.zeros(3))
        else:
            C = C @ make_T(np.eye(3), j.axis * off)
    return C


def export_urdf(model: FlexibleModel, path: str | Path) -> list[str]:
    """Write the robot's URDF with the geometric part (ΔA, joint offsets) folded into the joint origins.

    Returns the effects a URDF cannot carry that are non-zero in the model (stated in a comment in the file).
    """
    robot = model.robot
    tree = ET.parse(robot.urdf_path)
    root = tree.getroot()
    joints = {el.get("name"): el for el in root.iter("joint")}
    for k, j in enumerate(robot.joints):
        el = joints[j.name]
        org = el.find("origin")
        if org is None:
            org = ET.SubElement(el, "origin")
        xyz = np.array([float(v) for v in (org.get("xyz") or "0 0 0").split()])
        rpy = np.array([float(v) for v in (org.get("rpy") or "0 0 0").split()])
        T = make_T(_rpy_matrix(rpy), xyz) @ correction(model, k)
        org.set("xyz", " ".join(f"{v:.9g}" for v in T[:3, 3]))
        org.set("rpy", " ".join(f"{v:.12g}" for v in _urdf_rpy(T[:3, :3])))
    reg = model.registry
    missing = sorted({p.effect for i, p in enumerate(reg.params)
                      if p.effect in NOT_IN_URDF and p.effect not in ("tracker_frame", "smr_offset", "payload")
                      and abs(reg.values[i]) > 0})
    note = ("Calibrated by the accurate-robot cockpit: link/rail geometry and joint offsets are folded into the "
            "joint origins. A URDF cannot carry: the tracker frame, target (SMR) and TCP offsets, the payload, "
            + (", ".join(missing) if missing else "(no other effect is non-zero)")
            + "; use PARAMS.json with the cockpit's compensated kinematics for those.")
    root.insert(0, ET.Comment(" " + note + " "))
    tree.write(str(path), encoding="unicode", xml_declaration=True)
    return missing
