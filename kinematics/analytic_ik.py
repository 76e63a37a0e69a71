"""Closed-form nominal IK of a six-axis arm with a spherical wrist (KR360 class), on an optional held rail.

Joints (all nominal placements unrotated): any leading prismatic joints (held at given values), then
``a1 ∥ z`` (base), ``a2 ∥ a3 ∥ y`` (shoulder, elbow), ``a4 ∥ x``, ``a5 ∥ y``, ``a6 ∥ x`` whose axes meet at
the wrist centre (the q5 origin), every link offset in the x–z plane of its frame. Then::

    c = p_flange − R_flange · t6                              wrist centre (t6 lies on the q6 axis)
    c_b = Rz(q1) · (t2 + Ry(q2) · (t3 + Ry(q3) · s)),  s = t4 + t5    (in the q1 frame, y = 0)
    R_flange = R_b · Rz(q1) · Ry(q2 + q3) · Rx(q4) · Ry(q5) · Rx(q6)

Eight branches: ``shoulder`` front/back (q1 or q1 + π), ``elbow`` (the two q3 of the triangle), ``wrist``
(q5 > 0 or < 0). Revolute joints whose range exceeds a turn get the representative nearest a reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .robot import Robot
from .transforms import Array

BRANCHES = [(s, e, w) for s in (1, -1) for e in (1, -1) for w in (1, -1)]
"""(shoulder, elbow, wrist) signs of the eight branches, in the order of the branch axis."""
SINGULAR_TOL = 1e-3
"""|sin| (wrist q5, elbow triangle) or radius [m] (shoulder) below which a configuration counts as singular."""


@dataclass(frozen=True)
class WristArm:
    """The geometry the closed form needs, read from a robot (None from :func:`arm_of` if it does not fit)."""

    n_pre: int
    """Number of leading prismatic joints."""
    t2: Array
    t3: Array
    s: Array
    """t4 + t5: elbow to wrist centre in the q3 frame."""
    t6: Array


@dataclass
class Branches:
    """Every branch's nominal solution for N targets."""

    q: Array
    """(N, 8, dof) joint values [rad, m] (NaN where the branch does not exist)."""
    exists: np.ndarray
    """(N, 8) the arm reaches the wrist centre on this branch."""
    singular: np.ndarray
    """(N, 8) near a shoulder, elbow or wrist singularity."""
    within_limits: np.ndarray
    """(N, 8)"""


def _is(v: Array, axis: int) -> bool:
    return bool(np.allclose(v, np.eye(3)[axis], atol=1e-12))


_ARMS: dict[int, tuple[tuple, WristArm | None]] = {}


def arm_of(robot: Robot) -> WristArm | None:
    """The spherical-wrist geometry of ``robot``, or None when the closed form does not apply (cached)."""
    hit = _ARMS.get(id(robot.joints))
    if hit is not None and hit[0] is robot.joints:
        return hit[1]
    arm = _arm_of(robot)
    _ARMS[id(robot.joints)] = (robot.joints, arm)
    return arm


def _arm_of(robot: Robot) -> WristArm | None:
    js = robot.joints
    n_pre = 0
    while n_pre < len(js) and js[n_pre].kind == "prismatic":
        n_pre += 1
    arm = js[n_pre:]
    if len(arm) != 6 or any(j.kind != "revolute" for j in arm):
        return None
    if any(not np.allclose(j.R_prev_joint, np.eye(3), atol=1e-12) for j in js):
        return None
    if [next(i for i in range(3) if _is(j.axis, i)) if any(_is(j.axis, i) for i in range(3)) else -1
            for j in arm] != [2, 1, 1, 0, 1, 0]:
        return None
    t = [j.t_prev_joint for j in arm]
    if any(abs(v[1]) > 1e-12 for v in t[1:]) or abs(t[4][2]) > 1e-12 or abs(t[5][2]) > 1e-12:
        return None
    return WristArm(n_pre, t[1].copy(), t[2].copy(), t[3] + t[4], t[5].copy())


def straight_elbow(arm: WristArm) -> float:
    """q3 [rad] at which the nominal arm is stretched (shoulder, elbow and wrist centre in a line)."""
    A = arm.t3[0] * arm.s[0] + arm.t3[2] * arm.s[2]
    B = arm.t3[0] * arm.s[2] - arm.t3[2] * arm.s[0]
    return float(np.arctan2(B, A))


def near_stretched(robot: Robot, arm: WristArm, n: int, rng: np.random.Generator,
                   bend_deg: tuple[float, float] = (0.2, 3.0)) -> Array:
    """n joint configurations (n, dof) inside the limits with the elbow ``bend_deg`` from straight (either side),
    the shoulder and the wrist well inside theirs (|q5| 20-100 deg): targets at the edge of the arm's reach
    (``bench/compensation.py``, the tests)."""
    lo, hi = robot.lower, robot.upper
    q = rng.uniform(lo, hi, size=(n, robot.dof))
    k = arm.n_pre
    q[:, :k] = rng.uniform(lo[:k] + 0.1 * (hi[:k] - lo[:k]), hi[:k] - 0.1 * (hi[:k] - lo[:k]), size=(n, k))
    q[:, k + 1] = rng.uniform(lo[k + 1] + 0.05, hi[k + 1] - 0.05, n)
    q[:, k + 2] = straight_elbow(arm) + np.radians(rng.uniform(*bend_deg, n)) * rng.choice([-1, 1], n)
    q[:, k + 4] = np.radians(rng.uniform(20, 100, n)) * rng.choice([-1, 1], n)
    if not ((q >= lo) & (q <= hi)).all():
        raise ValueError(f"{robot.name}: the straight elbow {np.degrees(straight_elbow(arm)):.1f} deg ± "
                         f"{bend_deg[1]} deg is outside q{k + 2}'s limits")
    return q


def _rz(a: Array) -> Array:
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


def _ry(a: Array) -> Array:
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 2], out[..., 2, 0], out[..., 2, 2], out[..., 1, 1] = c, s, -s, c, 1.0
    return out


def nearest_turn(robot: Robot, q: Array, ref: Array) -> Array:
    """Revolute joints shifted by whole turns to the representative inside the limits nearest ``ref``."""
    out = q.copy()
    lo, hi = robot.lower, robot.upper
    for k, j in enumerate(robot.joints):
        if j.kind != "revolute":
            continue
        base = q[..., k] + 2 * np.pi * np.round((ref[..., k] - q[..., k]) / (2 * np.pi))
        best = base
        for shift in (-2 * np.pi, 2 * np.pi):
            cand = base + shift
            inside_c = (cand >= lo[k]) & (cand <= hi[k])
            inside_b = (best >= lo[k]) & (best <= hi[k])
            best = np.where(inside_c & ~inside_b, cand, best)
        out[..., k] = best
    return out


def solve_branches(robot: Robot, arm: WristArm, T_world_flange: Array, q_pre: Array,
                   ref: Array | None = None) -> Branches:
    """All eight nominal solutions for flange poses (N, 4, 4) [world], the leading prismatic joints at
    ``q_pre`` (N, n_pre) [m]; whole turns chosen near ``ref`` (N, dof) (default: zero).

    Compiled (one pass over the poses) when numba is there, else :func:`solve_branches_numpy` (the reference;
    a test proves them equal)."""
    from .tape import chunks_for, numba_enabled

    if not numba_enabled():
        return solve_branches_numpy(robot, arm, T_world_flange, q_pre, ref)
    from . import tape_kernel as tk

    n = len(T_world_flange)
    f = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
    ref = np.zeros((n, robot.dof)) if ref is None else ref
    c = chunks_for(n)
    args: tuple[Any, ...] = (f(T_world_flange), f(np.reshape(q_pre, (n, arm.n_pre))), f(ref)) + _kernel_geometry(
        robot, arm)
    kernel: Any = tk.branches if c == 1 else tk.branches_parallel
    q, ex, sg, lm = kernel(*args, *((c,) if c > 1 else ()))
    return Branches(q, ex, sg, lm)


_GEOMETRY: dict[int, tuple[object, WristArm, tuple]] = {}


def _kernel_geometry(robot: Robot, arm: WristArm) -> tuple:
    """The robot and arm as the compiled closed form reads them (kept per joint list)."""
    hit = _GEOMETRY.get(id(robot.joints))
    if hit is not None and hit[0] is robot.joints and hit[1] is arm:
        return hit[2]
    js, f = robot.joints, (lambda a: np.ascontiguousarray(a, dtype=float))
    pre = js[:arm.n_pre]
    out = (f(robot.T_world_base[:3, :3]), f(robot.T_world_base[:3, 3]), f(js[arm.n_pre].t_prev_joint),
           f(np.reshape([j.t_prev_joint for j in pre], (-1, 3))), f(np.reshape([j.axis for j in pre], (-1, 3))),
           f(arm.t2), f(arm.t3), f(arm.s), f(arm.t6), f(BRANCHES), np.array([j.kind == "revolute" for j in js]),
           f(robot.lower), f(robot.upper), SINGULAR_TOL)
    _GEOMETRY[id(robot.joints)] = (robot.joints, arm, out)
    return out


def solve_branches_numpy(robot: Robot, arm: WristArm, T_world_flange: Array, q_pre: Array,
                         ref: Array | None = None, stretch: float = 0.0) -> Branches:
    """:func:`solve_branches` in numpy, batched over the poses (the path without numba).

    ``stretch`` > 0 [rad]: a branch that does not exist (the wrist centre beyond the nominal arm's reach, or
    inside it) gets the nominal arm's stretched (or folded) configuration pointing at the wrist centre, the elbow
    bent by ``stretch`` towards the branch, and the wrist solved there (``exists`` stays False): the start from
    which Newton on a calibrated arm, a little longer or shorter than the nominal one, reaches the target where it
    can (:func:`kinematics.compensate.compensated_ik`)."""
    n = len(T_world_flange)
    dof = robot.dof
    # origin and orientation of the q1 frame in the world
    T_b = np.broadcast_to(robot.T_world_base, (n, 4, 4)).copy()
    o = T_b[:, :3, 3].copy()
    Rb = T_b[:, :3, :3]
    local = np.broadcast_to(robot.joints[arm.n_pre].t_prev_joint, (n, 3)).copy()
    for k in range(arm.n_pre):
        j = robot.joints[k]
        local += j.t_prev_joint + j.axis * q_pre[:, k, None]
    o = o + np.einsum("nij,nj->ni", Rb, local)
    Rf = T_world_flange[:, :3, :3]
    c = T_world_flange[:, :3, 3] - Rf @ arm.t6
    cb = np.einsum("nji,nj->ni", Rb, c - o)
    r = np.hypot(cb[:, 0], cb[:, 1])
    phi = np.arctan2(cb[:, 1], cb[:, 0])
    t2, t3, s = arm.t2, arm.t3, arm.s
    A = t3[0] * s[0] + t3[2] * s[2]
    B = t3[0] * s[2] - t3[2] * s[0]
    hyp = np.hypot(A, B)
    sh, el, wr = (np.array([br[i] for br in BRANCHES], dtype=float) for i in range(3))  # (8,) signs
    q1 = phi[:, None] + np.pi * (sh < 0)  # (N, 8): every branch at once
    wx = sh * r[:, None] - t2[0]
    wz = np.broadcast_to((cb[:, 2] - t2[2])[:, None], wx.shape)
    cosd = ((wx**2 + wz**2 - t3 @ t3 - s @ s) / 2) / hyp
    exists = np.abs(cosd) <= 1.0
    cos_el = np.clip(cosd, -1.0, 1.0)
    if stretch > 0:
        cos_el = np.where(exists, cos_el, np.sign(cosd) * np.cos(stretch))
    q3 = np.arctan2(B, A) + el * np.arccos(cos_el)
    ux = t3[0] + np.cos(q3) * s[0] + np.sin(q3) * s[2]
    uz = t3[2] - np.sin(q3) * s[0] + np.cos(q3) * s[2]
    q2 = np.arctan2(uz, ux) - np.arctan2(wz, wx)
    R3 = Rb[:, None] @ _rz(q1) @ _ry(q2 + q3)
    W = np.swapaxes(R3, -1, -2) @ Rf[:, None]
    c5 = np.clip(W[..., 0, 0], -1.0, 1.0)
    q5 = wr * np.arccos(c5)
    exact = np.hypot(W[..., 1, 0], W[..., 2, 0]) < 1e-12  # q5 = 0 or π: only q4 ± q6 is fixed
    q4_ref = np.zeros((n, 1)) if ref is None else ref[:, arm.n_pre + 3, None]
    theta = np.arctan2(W[..., 2, 1], W[..., 1, 1])
    q4 = np.where(exact, q4_ref, np.arctan2(wr * W[..., 1, 0], -wr * W[..., 2, 0]))
    q6 = np.where(exact, np.where(c5 > 0, theta - q4, q4 - theta), np.arctan2(wr * W[..., 0, 1], wr * W[..., 0, 2]))
    q = np.empty((n, 8, dof))
    q[..., :arm.n_pre] = q_pre[:, None, :]
    q[..., arm.n_pre:] = np.stack([q1, q2, q3, q4, q5, q6], axis=-1)
    singular = (np.abs(np.sin(q5)) < SINGULAR_TOL) | (np.sqrt(np.clip(1 - cos_el**2, 0, None)) < SINGULAR_TOL) \
        | (r < SINGULAR_TOL)[:, None]
    ref_b = np.zeros((n, 8, dof)) if ref is None else np.broadcast_to(ref[:, None, :], (n, 8, dof))
    filled = exists | (stretch > 0)
    q = np.where(filled[..., None], nearest_turn(robot, np.nan_to_num(q), ref_b), np.nan)
    lim = np.all((q >= robot.lower - 1e-9) & (q <= robot.upper + 1e-9), axis=-1) & filled
    return Branches(q, exists, singular, lim)
