"""Run-time use of a calibration: compensated forward and inverse kinematics (the URDF export:
:mod:`kinematics.urdf_export`).

Compensated IK finds the joint commands that put the *real* TCP (the calibrated model, every effect including
deflection under the current payload) at a target pose ``T_world_tcp``: it is seeded from nominal IK and
corrected by Newton steps on the calibrated model, batched over targets. Joints named in ``hold`` (the rail
on a redundant robot) keep their given values.

Errors: position ``p_target − p``; orientation ``log(R_target Rᵀ)`` (world axis-angle).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .effects import T_world_tracker
from .effects.smr_offset import SmrOffset
from .model import Context, FlexibleModel
from .robot import Robot
from .transforms import Array

REASONS = ("out of reach", "joint limit", "singularity", "not converged")
"""Why a target is not reached (``IKResult.reason`` starts with one of these; '' when it is reached)."""
L_ROT = 1.0
"""Length [m] that weighs orientation against position in the Newton steps (1 rad ~ 1 m)."""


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
    reason: list[str] = field(default_factory=list)
    """Per target: '' when reached, else why not (one of :data:`REASONS`, then details)."""
    branch: np.ndarray | None = None
    """(N,) index into :data:`kinematics.analytic_ik.BRANCHES` of the solution (−1: numerical or none)."""
    evaluations: int = 0
    """Model evaluations (batched calls of ``predict``) spent."""

    @property
    def reached(self) -> np.ndarray:
        return self.converged & self.within_limits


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


def _held_mask(robot: Robot, hold: list[str] | None) -> np.ndarray:
    names = set(hold or [])
    unknown = names - set(robot.joint_names)
    if unknown:
        raise ValueError(f"hold: {sorted(unknown)} are not joints of {robot.name} ({', '.join(robot.joint_names)})")
    return np.array([j.name in names for j in robot.joints])


def _within(robot: Robot, q: Array) -> np.ndarray:
    return np.all((q >= robot.lower - 1e-9) & (q <= robot.upper + 1e-9), axis=-1)


MAX_ROUNDS = 6
"""Tape builds a :func:`solve_ik` spends at most (the frozen iteration converges in about three)."""


def solve_ik(model: FlexibleModel, T_target: Array, q_seed: Array, hold: list[str] | None = None,
             ctx: Context | None = None, tol_pos: float = 1e-8, tol_rot: float = 1e-8, max_iter: int = 30,
             damping: float = 1e-12, frame: str = "world", clamp: bool = False, l_rot: float = L_ROT) -> IKResult:
    """Damped Gauss–Newton on ``model`` from ``q_seed`` (N, dof) to targets ``T_target`` (N, 4, 4) in ``frame``.

    ``l_rot`` [m] weighs orientation against position (default :data:`L_ROT`; a large one holds the orientation
    and leaves the position error where a target cannot be reached).

    Rounds: the model's tape is built at the current joint values and frozen there
    (:func:`kinematics.tape.freeze`: exact at those values; moving a joint moves only its motion factor), and
    a compiled Levenberg–Marquardt runs per pose on the frozen chain (a step that does not lower the error is
    retried with ×100 damping, up to 10⁴: the pose is then stuck; a step is at most 0.3 rad or m;
    ``clamp``: every step is projected into the joint limits, a joint at a limit the step pushes outward is
    held). The next round rebuilds the tape at the result: its exact error at the start decides — a pose within
    the tolerance there is done, so every accepted pose is checked on a fresh evaluation of the full model.
    The rest goes on from there (the pose dependence the frozen chain leaves out is slow: about three rounds);
    a pose whose frozen iteration stopped short gets that one exact evaluation and stops.
    """
    from .tape import numba_enabled

    if not numba_enabled():
        return _solve_ik_reference(model, T_target, q_seed, hold, ctx, tol_pos, tol_rot, max_iter, damping, frame,
                                   clamp, l_rot)
    robot = model.robot
    q = np.array(q_seed, dtype=float, copy=True)
    T = np.ascontiguousarray(T_target, dtype=float)
    n = len(q)
    pe, re = np.full(n, np.inf), np.full(n, np.inf)
    conv, last = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    todo = np.arange(n)
    iters = evals = 0
    newton = _frozen_newton(robot, hold, tol_pos, tol_rot, damping, clamp, l_rot)
    for rnd in range(MAX_ROUNDS):
        if not len(todo):
            break
        steps = np.where(last[todo] | (rnd == MAX_ROUNDS - 1), 0, max_iter)
        q_new, e0, it = newton(model, q[todo], T[todo], _sub_context(ctx, todo), frame, steps)
        evals, iters = evals + 1, iters + int(np.where(it < 0, -1 - it, it).max())  # (stuck: −1 − iterations)
        pe[todo], re[todo] = np.linalg.norm(e0[:, :3], axis=1), np.linalg.norm(e0[:, 3:], axis=1)
        ok = (pe[todo] <= tol_pos) & (re[todo] <= tol_rot)
        conv[todo] = ok
        go = ~ok & (steps > 0)
        nxt = todo[go]
        q[nxt] = q_new[go, :]
        last[nxt] = it[go] < 0
        todo = nxt
    return IKResult(q, pe, re, _within(robot, q), conv, iters, [""] * n, None, evals)


LINEAR_POSES = 64
"""A round of at most this many poses × (free joints + 1) freezes the chain with its first-order pose dependence
(one build of those poses costs hardly more than one of a single pose): its Newton result is then exact to
second order and the next round only confirms it."""
FD_STEP = 1e-6
"""Joint step [rad | m] of that first-order pose dependence (forward differences)."""


def _frozen_newton(robot: Robot, hold: list[str] | None, tol_pos: float, tol_rot: float, damping: float,
                   clamp: bool, l_rot: float = L_ROT) -> Callable[..., tuple[Array, Array, np.ndarray]]:
    """One round of :func:`solve_ik`: ``(model, q, T, ctx, frame, steps) → (q, exact error at the given q,
    iterations; negative where the frozen iteration got stuck or ran out of steps)``."""
    from . import tape_kernel as tk
    from .tape import chunks_for, freeze, freeze_linear

    free = np.flatnonzero(~_held_mask(robot, hold)).astype(np.int64)
    w = np.array([1.0, 1.0, 1.0, l_rot, l_rot, l_rot])
    lo, hi = np.ascontiguousarray(robot.lower, dtype=float), np.ascontiguousarray(robot.upper, dtype=float)

    def run(model: FlexibleModel, q: Array, T: Array, ctx: Context | None, frame: str,
            steps: np.ndarray) -> tuple[Array, Array, np.ndarray]:
        x = model.registry.values
        if len(q) * (len(free) + 1) <= LINEAR_POSES and steps.any():
            q_all = np.concatenate([q] + [q + FD_STEP * np.eye(robot.dof)[j] for j in free])
            fr = freeze_linear(model.pose_tape(q_all, _tiled(ctx, len(free) + 1), x, frame), x, q, free, FD_STEP)
        else:
            fr = freeze(model.pose_tape(q, ctx, x, frame), x, q)
        args = (fr.SR, fr.St, fr.v0, fr.dSR, fr.dSt, fr.dv, fr.djoint, fr.q0, fr.kind, fr.axis, fr.joint, T, free,
                lo, hi, w, tol_pos, tol_rot, steps.astype(np.int64), damping, clamp)
        c = chunks_for(len(q))
        q_new, e0, _, it, status = tk.newton(*args) if c == 1 else tk.newton_parallel(*args, c)
        return q_new, e0, np.where(status == 0, it, -1 - it)

    return run


def _tiled(ctx: Context | None, k: int) -> Context:
    """The conditions of N poses for the k N poses of k copies of them."""
    if ctx is None:
        return Context()
    def tile(a: Array | None) -> Array | None:
        return None if a is None else np.tile(np.asarray(a, dtype=float), k)
    return Context(time_s=tile(ctx.time_s), temp_c=tile(ctx.temp_c), payload_kg=tile(ctx.payload_kg))


def _solve_ik_reference(model: FlexibleModel, T_target: Array, q_seed: Array, hold: list[str] | None = None,
             ctx: Context | None = None, tol_pos: float = 1e-8, tol_rot: float = 1e-8, max_iter: int = 30,
             damping: float = 1e-12, frame: str = "world", clamp: bool = False, l_rot: float = L_ROT) -> IKResult:
    """:func:`solve_ik` without the compiled kernels (``COCKPIT_NUMBA=0``): every step a full evaluation.

    Each evaluation returns the error and the joint Jacobian together; a step that does not lower the error is
    retried with ×100 damping (Levenberg–Marquardt, up to 10⁴: the pose is then stuck); a step is at most 0.3
    rad or m. Only the poses still open are evaluated again; the loop is batched
    over poses (no per-pose Python). ``clamp``: every step is projected into the joint limits (a redundant arm
    then finds a solution inside them where one exists).
    """
    robot = model.robot
    q = np.array(q_seed, dtype=float, copy=True)
    free = np.flatnonzero(~_held_mask(robot, hold))
    n = len(q)
    w = np.array([1.0, 1.0, 1.0, l_rot, l_rot, l_rot])
    e, Jq = tcp_error(model, q, T_target, ctx, joint_jacobian=True, frame=frame)
    assert Jq is not None
    J = Jq[:, :, free] * w[None, :, None]
    evals = 1
    cost = np.sum((e * w) ** 2, axis=1)
    lam = np.full(n, damping)
    it = 0
    tol_ok = lambda err: (np.linalg.norm(err[:, :3], axis=1) <= tol_pos) & (  # noqa: E731
        np.linalg.norm(err[:, 3:], axis=1) <= tol_rot)
    done = tol_ok(e)
    stuck = np.zeros(n, dtype=bool)
    eye = np.eye(len(free))
    while it < max_iter:
        todo = np.flatnonzero(~done & ~stuck)
        if not len(todo):
            break
        it += 1
        Jt = J[todo]
        JT = np.swapaxes(Jt, -1, -2)
        # Levenberg–Marquardt: damping that grows where a step failed and fades where steps succeed
        mu = lam[todo]
        rhs = JT @ (e[todo] * w)[..., None]
        step = np.linalg.solve(JT @ Jt + mu[:, None, None] * eye, rhs)[..., 0]
        if clamp:
            # active set: a joint at a limit that the step pushes outward is held, the others take up the motion
            qf = q[todo][:, free]
            blocked = ((qf <= robot.lower[free] + 1e-12) & (step < 0)) | ((qf >= robot.upper[free] - 1e-12) & (step > 0))
            if blocked.any():
                Jb = Jt * ~blocked[:, None, :]
                JbT = np.swapaxes(Jb, -1, -2)
                A = JbT @ Jb + mu[:, None, None] * eye + blocked[:, :, None] * eye
                step = np.linalg.solve(A, JbT @ (e[todo] * w)[..., None])[..., 0] * ~blocked
        big = np.abs(step).max(axis=1, keepdims=True)
        step *= np.minimum(1.0, 0.3 / np.maximum(big, 1e-300))  # at most 0.3 rad / 0.3 m a step
        q_try = q[todo].copy()
        q_try[:, free] += step
        if clamp:
            q_try[:, free] = np.clip(q_try[:, free], robot.lower[free], robot.upper[free])
        e_t, Jq_t = tcp_error(model, q_try, T_target[todo], _sub_context(ctx, todo), joint_jacobian=True, frame=frame)
        evals += 1
        assert Jq_t is not None
        c_t = np.sum((e_t * w) ** 2, axis=1)
        better = np.isfinite(c_t) & (c_t < cost[todo])
        acc = todo[better]
        q[acc], e[acc], cost[acc] = q_try[better], e_t[better], c_t[better]
        lam[acc] = np.maximum(lam[acc] * 0.1, damping)
        J[acc] = Jq_t[better][:, :, free] * w[None, :, None]
        rej = todo[~better]
        lam[rej] = np.maximum(lam[rej], 1e-8) * 100.0
        stuck[rej[lam[rej] > 1e4]] = True
        done[acc] = tol_ok(e[acc])
    pe = np.linalg.norm(e[:, :3], axis=1)
    re = np.linalg.norm(e[:, 3:], axis=1)
    conv = (pe <= tol_pos) & (re <= tol_rot)
    return IKResult(q, pe, re, _within(robot, q), conv, it, [""] * n, None, evals)


def _sub_context(ctx: Context | None, idx: np.ndarray) -> Context | None:
    if ctx is None:
        return None
    def pick(a: Array | None) -> Array | None:
        return None if a is None else np.asarray(a)[idx]
    return Context(time_s=pick(ctx.time_s), temp_c=pick(ctx.temp_c), payload_kg=pick(ctx.payload_kg))


def wrap_to_limits(robot: Robot, q: Array) -> Array:
    """Revolute joints shifted by whole turns into their limits where that is possible."""
    rev = np.array([j.kind == "revolute" for j in robot.joints])
    lo, hi = robot.lower, robot.upper
    q = q.copy()
    for shift in (-2 * np.pi, 2 * np.pi):  # every joint at once; −2π is tried first, then +2π
        cand = q + shift
        fix = rev & ((q < lo) | (q > hi)) & (cand >= lo) & (cand <= hi)
        q = np.where(fix, cand, q)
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
        res = solve_ik(nominal, T_target[idx], s[idx], hold, tol_pos=1e-7, tol_rot=1e-7, max_iter=80)
        res.q[:] = wrap_to_limits(robot, res.q)
        res.within_limits[:] = _within(robot, res.q)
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


def _limit_reason(robot: Robot, q: Array) -> str:
    """'joint limit: q5 at 131.2 deg outside [-125, 125]' for the joints of ``q`` (dof,) outside their limits."""
    parts = []
    for k, j in enumerate(robot.joints):
        if not (j.lower - 1e-9 <= q[k] <= j.upper + 1e-9):
            f = j.file_scale
            parts.append(f"{j.name} at {q[k] * f:.3f} {j.unit} outside [{j.lower * f:.3f}, {j.upper * f:.3f}]")
    return "joint limit: " + ", ".join(parts)


SINGULAR_SIGMA = 0.01
"""Smallest singular value [m/rad] of the weighted joint Jacobian below which a failure is put down to a
singularity (the branches meet there and the calibrated robot may not reach the target on either)."""


def _failure(model: FlexibleModel, qs: list[Array], T: Array, ctx: Context | None, frame: str,
             hold: list[str] | None, pe: Array, re: Array) -> list[str]:
    """Reasons for targets whose Newton iteration stopped short: singularity (σ_min at the start or the end of
    the iteration) or not converged."""
    free = np.flatnonzero(~_held_mask(model.robot, hold))
    left = [f"{p * 1e3:.4f} mm / {np.degrees(r):.4f} deg left" for p, r in zip(pe, re, strict=True)]
    if not len(free):
        return [f"out of reach: every joint is held; {lf}" for lf in left]
    smin = np.full(len(T), np.inf)
    for q in qs:
        _, Jq = tcp_error(model, q, T, ctx, joint_jacobian=True, frame=frame)
        assert Jq is not None
        J = Jq[:, :, free] * np.array([1.0, 1.0, 1.0, L_ROT, L_ROT, L_ROT])[None, :, None]
        smin = np.minimum(smin, np.linalg.svd(J, compute_uv=False)[:, -1])
    return [f"singularity: the joint Jacobian's smallest singular value is {s:.2g} m/rad; {lf}"
            if s < SINGULAR_SIGMA else f"not converged: {lf}" for s, lf in zip(smin, left, strict=True)]


STRETCH_BEND = np.radians(2.0)
"""Elbow bend [rad] of the stretched starts: a branch the nominal closed form does not reach starts from the
nominal arm stretched at the wrist centre, its elbow bent this much towards the branch (a calibrated arm's
straight elbow lies within a fraction of a degree of the nominal one; exactly straight, Newton could not tell
the branches apart and the reach does not change to first order in the elbow)."""
GAP_L_ROT = (10.0, 100.0, 1000.0)
"""Orientation weights [m/rad] of the solves that measure by how much a target is out of reach, each from the
last (one large weight at once leaves Levenberg–Marquardt crawling): the target's orientation held, the position
error left is the calibrated arm's shortfall."""


def _branch_starts(robot: Robot, arm: Any, T_world: Array, ref: Array, attempt: Callable[..., None], conv: np.ndarray,
                   lim: np.ndarray, reason: list[str]) -> tuple[Array, np.ndarray]:
    """compensated_ik on a spherical-wrist arm: Newton from every closed-form branch, nearest first; then, where
    the nominal closed form has no solution on a branch, from the stretched configuration on that branch
    (:data:`STRETCH_BEND`): the calibrated arm decides what it reaches. → (the start each target was given first,
    for the failure diagnosis; the targets with no nominal solution on any branch)."""
    from .analytic_ik import BRANCHES, solve_branches, solve_branches_numpy

    n = len(T_world)
    T_wf = T_world @ np.linalg.inv(robot.T_flange_tcp)
    br = solve_branches(robot, arm, T_wf, ref[:, :arm.n_pre], ref)
    d = np.abs(np.where(np.isnan(br.q), 1e9, br.q) - ref[:, None, :]).sum(axis=-1)  # (a missing branch: far)
    key = d + 1e6 * ~br.within_limits + 1e3 * br.singular + 1e12 * ~br.exists
    order = np.argsort(key, axis=1)
    rows = np.arange(n)
    for rank in range(len(BRANCHES)):
        b_r = order[:, rank]
        idx = np.flatnonzero(~(conv & lim) & br.exists[rows, b_r] & (br.within_limits[rows, b_r] | (rank == 0)))
        attempt(idx, br.q[idx, b_r[idx]], b_r[idx])
    nowhere = np.asarray(~br.exists.any(axis=1), dtype=bool)
    miss = np.flatnonzero(~(conv & lim) & ~br.exists.all(axis=1))
    q_first = br.q[rows, order[:, 0]]
    if len(miss):
        st = solve_branches_numpy(robot, arm, T_wf[miss], ref[miss, :arm.n_pre], ref[miss], stretch=STRETCH_BEND)
        d = np.abs(st.q - ref[miss, None, :]).sum(axis=-1)
        key = d + 1e6 * ~st.within_limits + 1e12 * br.exists[miss]  # the branches tried above come last
        order_s = np.argsort(key, axis=1)
        sub = np.arange(len(miss))
        for rank in range(len(BRANCHES)):
            b_s = order_s[:, rank]
            sel = ~(conv[miss] & lim[miss]) & ~br.exists[miss, b_s] & (st.within_limits[sub, b_s] | (rank == 0))
            attempt(miss[sel], st.q[sel, b_s[sel]], b_s[sel])
        first = nowhere[miss]
        q_first[miss[first]] = st.q[sub[first], order_s[first, 0]]
    for k in np.flatnonzero(~(conv & lim) & ~nowhere):
        if not br.within_limits[k].any():
            reason[k] = _limit_reason(robot, br.q[k, int(order[k, 0])])
    return q_first, nowhere


def _reach_gap(model: FlexibleModel, T: Array, q: Array, hold: list[str] | None, ctx: Context | None,
               frame: str) -> Array:
    """By how much [m] the calibrated model misses targets it cannot reach: the position error left from ``q`` (its
    closest attempt) with the targets' orientation held (:data:`GAP_L_ROT`)."""
    for w in GAP_L_ROT:
        res = solve_ik(model, T, q, hold, ctx, tol_pos=1e-9, tol_rot=1e-9, max_iter=60, frame=frame, l_rot=w)
        q = res.q
    return np.asarray(res.pos_err)


def _numerical_starts(robot: Robot, T_world: Array, q_seed: Array | None, hold: list[str] | None, ref: Array,
                      held: np.ndarray, q_out: Array, attempt: Callable[..., None], conv: np.ndarray,
                      lim: np.ndarray,
                      reason: list[str]) -> Array:
    """compensated_ik on other robots: numerical nominal IK, then random restarts; the nominal start."""
    nom = nominal_ik(robot, T_world, q_seed, hold)
    attempt(np.arange(len(T_world)), nom.q, -1)
    # a solution just outside the limits: again from there with the steps projected into them
    out_lim = np.flatnonzero(conv & ~lim)
    attempt(out_lim, np.clip(q_out[out_lim], robot.lower, robot.upper), -1, 60, clamp=True)
    rng = np.random.default_rng(0)
    for s in seed_configurations(robot, T_world, rng, 32):
        idx = np.flatnonzero(~(conv & lim))
        if not len(idx):
            break
        s[:, held] = ref[:, held]
        attempt(idx, np.clip(s[idx], robot.lower, robot.upper), -1, 60, clamp=True)
    for k in np.flatnonzero(~(conv & lim)):
        if conv[k]:
            reason[k] = _limit_reason(robot, q_out[k])
        elif not nom.converged[k]:
            reason[k] = f"out of reach: no solution from 46 starts ({nom.pos_err[k] * 1e3:.3f} mm left)"
    return nom.q


def _wrap_and_resolve(model: FlexibleModel, res: IKResult, T: Array, hold: list[str] | None, ctx: Context | None,
                      tol: float, max_iter: int, frame: str, clamp: bool) -> None:
    """Revolute joints outside their limits shifted by whole turns into them (in ``res``). Whole turns move the TCP
    of the rigid chain by nothing, but not that of a model whose effects depend on the angle itself (an error map,
    a transmission table): a shifted pose is solved again from there and its error is the one at the returned
    joints."""
    robot = model.robot
    q = wrap_to_limits(robot, res.q)
    moved = np.flatnonzero(np.any(q != res.q, axis=1))
    res.q = q
    if len(moved):
        again = solve_ik(model, T[moved], q[moved], hold, _sub_context(ctx, moved), tol_pos=tol, tol_rot=tol,
                         max_iter=max_iter, frame=frame, clamp=clamp)
        res.q[moved], res.pos_err[moved], res.rot_err[moved] = again.q, again.pos_err, again.rot_err
        res.converged[moved] = again.converged
        res.iterations += again.iterations
        res.evaluations += again.evaluations
    res.within_limits = _within(robot, res.q)


def compensated_ik(model: FlexibleModel, T_target: Array, q_seed: Array | None = None, hold: list[str] | None = None,
                   ctx: Context | None = None, tol: float = 1e-7, frame: str = "world") -> IKResult:
    """Joint commands putting the calibrated model's TCP at ``T_target`` (N, 4, 4): nominal IK, then Newton.

    Robots with a spherical wrist (KR360 class): every closed-form branch of the nominal robot is a start,
    nearest ``q_seed`` first (inside the limits, away from singularities); Newton on the calibrated model from
    that branch's solution; a target not reached there is tried on the next branch. Other robots: numerical
    nominal IK, then random restarts. Joints in ``hold`` (a rail) keep the seed's values. A target not reached
    says why in ``reason``: out of reach, joint limit (which joint), singularity, not converged.

    ``frame="tracker"``: targets in the tracker (cell measurement) frame, the frame the calibration is tied to;
    the nominal IK then works in the world frame the calibrated tracker frame implies.
    """
    from .analytic_ik import arm_of

    robot = model.robot
    T_target = np.asarray(T_target, dtype=float)
    n = len(T_target)
    T_world = tracker_placement(model)[None] @ T_target if frame == "tracker" else T_target
    ref = np.zeros((n, robot.dof)) if q_seed is None else np.asarray(q_seed, dtype=float)
    held = _held_mask(robot, hold)
    arm = arm_of(robot)
    if arm is not None and (not held[:arm.n_pre].all() or held[arm.n_pre:].any()):
        arm = None  # a free rail makes the arm redundant, a held arm joint leaves no closed form: numerical IK
    q_out = ref.copy()
    if n == 0:
        return IKResult(q_out, np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool), np.zeros(0, dtype=bool), 0, [],
                        np.zeros(0, dtype=int), 0)
    pe, re = np.full(n, np.inf), np.full(n, np.inf)
    conv, lim = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    branch = np.full(n, -1)
    reason = [""] * n
    iters = evals = 0

    def attempt(idx: np.ndarray, q0: Array, b: np.ndarray | int, max_iter: int = 30, clamp: bool = False) -> None:
        nonlocal iters, evals
        if not len(idx):
            return
        res = solve_ik(model, T_target[idx], q0, hold, _sub_context(ctx, idx), tol_pos=tol, tol_rot=tol,
                       max_iter=max_iter, frame=frame, clamp=clamp)
        _wrap_and_resolve(model, res, T_target[idx], hold, _sub_context(ctx, idx), tol, max_iter, frame, clamp)
        iters, evals = iters + res.iterations, evals + res.evaluations
        ok = res.converged & res.within_limits
        # keep the best attempt so far for targets never reached (its error is reported)
        better = ok | (~conv[idx] & (res.pos_err < pe[idx]))
        t = idx[better]
        q_out[t], pe[t], re[t] = res.q[better], res.pos_err[better], res.rot_err[better]
        conv[t], lim[t] = res.converged[better], res.within_limits[better]
        branch[t] = np.broadcast_to(b, idx.shape)[better]

    if arm is not None:
        from .analytic_ik import straight_elbow

        q_start, nowhere = _branch_starts(robot, arm, T_world, ref, attempt, conv, lim, reason)
        # beyond the calibrated arm: no nominal branch, or the best attempt stopped with the elbow straight (the
        # nominal arm, a little longer, reached it; the calibrated one stretched out and stopped short)
        bend = np.angle(np.exp(1j * (q_out[:, arm.n_pre + 2] - straight_elbow(arm))))
        far = np.flatnonzero((nowhere | (np.abs(bend) < STRETCH_BEND)) & ~conv)
        if len(far):
            gap = _reach_gap(model, T_target[far], q_out[far], hold, _sub_context(ctx, far), frame)
            for k, g in zip(far, gap, strict=True):
                if nowhere[k] or g > 10 * tol:  # a straight elbow that does reach: not out of reach (below)
                    reason[k] = (f"out of reach by {g * 1e3:.3f} mm: the wrist centre is beyond the calibrated "
                                 "arm's reach on every branch")
    else:
        q_start = _numerical_starts(robot, T_world, q_seed, hold, ref, held, q_out, attempt, conv, lim, reason)
    rest = np.flatnonzero(~(conv & lim) & np.array([not x for x in reason], dtype=bool))
    if len(rest):
        whys = _failure(model, [q_start[rest], q_out[rest]], T_target[rest], _sub_context(ctx, rest), frame, hold,
                        pe[rest], re[rest])
        for k, why in zip(rest, whys, strict=True):
            reason[k] = why if not (conv[k] and why.startswith("not converged")) else _limit_reason(robot, q_out[k])
    return IKResult(q_out, pe, re, lim, conv, iters, reason, branch, evals)


def model_for_tcp(model: FlexibleModel, name: str | None) -> FlexibleModel:
    """The calibrated model whose last point (and orientation) is the TCP called ``name`` (None: the default).

    A TCP that sits at a target (``target`` in the cell file, a direct TCP measurement) takes that target's
    calibrated position: nominal plus its ``smr_offset``.
    """
    from .tcps import find_tcp

    tcp = find_tcp(model.robot, name)
    T = np.array(tcp.T_flange_tcp, dtype=float)
    if tcp.target is not None and model.has(SmrOffset.name, tcp.target):
        reg = model.registry
        T[:3, 3] += reg.values[reg.select(SmrOffset.name, tcp.target)]
    return model_with_tcp(model, T)


def model_with_tcp(model: FlexibleModel, T_flange_tcp: Array) -> FlexibleModel:
    """The calibrated model whose last point (and orientation) is ``T_flange_tcp`` (4, 4) [m] of the tool link
    (a tool a robot program declares); the model itself where that is its TCP already."""
    from dataclasses import replace

    robot = model.robot
    T = np.array(T_flange_tcp, dtype=float)
    if np.array_equal(T, robot.T_flange_tcp):
        return model
    out = FlexibleModel(replace(robot, T_flange_tcp=T), model.effects)
    out.registry.values[:] = model.registry.values
    out.registry.active[:] = model.registry.active
    out.registry.sigma[:] = model.registry.sigma
    out.envelope, out.model_error = model.envelope, model.model_error  # (was lost: TCP2 was never judged)
    return out


def tracker_placement(model: FlexibleModel) -> Array:
    """``T_world_tracker`` (4, 4) of the model's tracker frame (drift at t = 0)."""
    return T_world_tracker(model)
