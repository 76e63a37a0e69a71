"""The gravity wrench each link carries, in closed form for a batch of poses.

For chain joint ``i`` with origin ``o_i`` and rotation ``R_world_i`` (nominal kinematics), the gravity load
of every link beyond ``i`` and the payload, as a wrench about ``o_i`` expressed in link ``i``'s frame. It is the
load that bends joint ``i`` and link ``i`` (a positive compliance sags along it), and the negative of
pinocchio's ``data.f[i]`` (the wrench the parent applies to hold the subtree up) of RNEA with zero velocity
and acceleration::

    M_i = Σ_{j≥i} m_j + m_p                      total mass beyond joint i              [kg]
    S_i = Σ_{j≥i} m_j c_j + m_p c_p              first moment (world)                  [kg·m]
    f_i = R_world_iᵀ (g M_i)                      force                                 [N]
    τ_i = R_world_iᵀ ((S_i − M_i o_i) × g)        moment about o_i                      [N·m]
    F_i = [f_i, τ_i]                              (fx, fy, fz, mx, my, mz)

The payload (mass ``m_p``, centre of mass ``c_p`` in the flange frame) enters linearly in ``m_p`` and
``m_p c_p``; :func:`gravity_wrench` also returns the derivatives with respect to both.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from .robot import Robot
from .transforms import Array, rot_axis


class NominalChain(NamedTuple):
    """Nominal link frames of a batch of poses, in the world frame."""

    R: Array
    """(N, n, 3, 3) R_world_link."""
    p: Array
    """(N, n, 3) link origins [m]."""


class Wrench(NamedTuple):
    """Gravity wrench per link and its derivatives with respect to the payload."""

    F: Array
    """(N, n, 6) wrench in each link frame [N, N·m]."""
    dF_dmass: Array
    """(N, n, 6) derivative with respect to the payload mass [per kg]."""
    dF_dcom: Array
    """(N, n, 6, 3) derivative with respect to the payload centre of mass [per m]."""


def nominal_chain(robot: Robot, q: Array) -> NominalChain:
    """Nominal link frames for joint values ``q`` (N, dof) [rad, m]."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n_pose = q.shape[0]
    R = np.broadcast_to(robot.T_world_base[:3, :3], (n_pose, 3, 3)).copy()
    p = np.broadcast_to(robot.T_world_base[:3, 3], (n_pose, 3)).copy()
    Rs, ps = [], []
    for k, j in enumerate(robot.joints):
        p = p + R @ j.t_prev_joint
        R = R @ j.R_prev_joint
        if j.kind == "revolute":
            R = R @ rot_axis(j.axis, q[:, k])
        else:
            p = p + (R @ j.axis) * q[:, k, None]
        Rs.append(R)
        ps.append(p)
    return NominalChain(np.stack(Rs, axis=1), np.stack(ps, axis=1))


def gravity_wrench(robot: Robot, chain: NominalChain, payload_mass: Array | float,
                   payload_com: Array, derivatives: bool = True) -> Wrench:
    """Gravity wrench of every link for the poses of ``chain``.

    ``payload_mass`` [kg] is a scalar or (N,) (per-pose masses), ``payload_com`` (3,) [m] in the flange frame.
    ``derivatives=False`` leaves the payload derivatives as zeros (cheaper).
    """
    R, p = chain.R, chain.p
    n_pose, n = p.shape[:2]
    g = robot.gravity
    m = np.array([j.mass for j in robot.joints])
    c_local = np.stack([j.com for j in robot.joints])
    c_world = p + np.einsum("nkij,kj->nki", R, c_local)
    mp = np.broadcast_to(np.asarray(payload_mass, dtype=float), (n_pose,))
    R_f, p_f = R[:, -1], p[:, -1]
    cp_world = p_f + R_f @ np.asarray(payload_com, dtype=float)
    # Suffix sums over links j ≥ i.
    M = np.cumsum(m[::-1])[::-1][None, :] + mp[:, None]
    S = np.cumsum((m[None, :, None] * c_world)[:, ::-1], axis=1)[:, ::-1] + (mp[:, None] * cp_world)[:, None, :]
    g_load = g  # the load is gravity itself (pinocchio's data.f is its negative)
    f_w = M[..., None] * g_load
    tau_w = np.cross(S - M[..., None] * p, g_load)
    Rt = np.swapaxes(R, -1, -2)
    F = np.concatenate([np.einsum("nkij,nkj->nki", Rt, f_w), np.einsum("nkij,nkj->nki", Rt, tau_w)], axis=-1)
    if not derivatives:
        return Wrench(F, np.zeros_like(F), np.zeros(F.shape + (3,)))
    # Derivatives with respect to the payload.
    dM_f = np.broadcast_to(g_load, (n_pose, n, 3))
    dtau_m = np.cross(cp_world[:, None, :] - p, g_load)
    dF_dm = np.concatenate([np.einsum("nkij,nkj->nki", Rt, dM_f), np.einsum("nkij,nkj->nki", Rt, dtau_m)], -1)
    # d(S)/d(c_p) = m_p R_f  → dτ_w/dc_p[:, k] = m_p (R_f e_k) × (−g)
    cols = np.cross(np.swapaxes(R_f, -1, -2), g_load)  # (N, 3, 3): row k = (R_f e_k) × (−g)
    dtau_c = mp[:, None, None] * np.swapaxes(cols, -1, -2)  # (N, 3 comps, 3 k)
    dF_dc = np.zeros((n_pose, n, 6, 3))
    dF_dc[:, :, 3:, :] = np.einsum("nkij,njl->nkil", Rt, dtau_c)
    return Wrench(F, dF_dm, dF_dc)


def _joint_arrays(robot: Robot) -> tuple:
    """The robot's joints as the compiled gravity kernel reads them (kept on the robot's joint list)."""
    js = robot.joints
    hit = _JOINTS.get(id(js))
    if hit is not None and hit[0] is js:
        return hit[1]
    arrays = (np.ascontiguousarray(robot.T_world_base[:3, :3], dtype=float),
              np.ascontiguousarray(robot.T_world_base[:3, 3], dtype=float),
              np.array([j.t_prev_joint for j in js], dtype=float).reshape(-1, 3),
              np.array([j.R_prev_joint for j in js], dtype=float).reshape(-1, 3, 3),
              np.array([j.axis for j in js], dtype=float).reshape(-1, 3),
              np.array([j.kind == "revolute" for j in js], dtype=bool),
              np.array([j.mass for j in js], dtype=float),
              np.array([j.com for j in js], dtype=float).reshape(-1, 3),
              np.asarray(robot.gravity, dtype=float).copy())
    _JOINTS[id(js)] = (js, arrays)
    return arrays


_JOINTS: dict[int, tuple[object, tuple]] = {}


def gravity_load(robot: Robot, q: Array, payload_mass: Array | float, payload_com: Array,
                 derivatives: bool = True) -> Wrench:
    """``gravity_wrench(robot, nominal_chain(robot, q), …)`` in one compiled pass over the poses when numba is
    there (:func:`kinematics.tape.numba_enabled`), else by those two functions (the reference; a test proves
    them equal)."""
    from .tape import chunks_for, numba_enabled

    q = np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=float)))
    if not numba_enabled():
        return gravity_wrench(robot, nominal_chain(robot, q), payload_mass, payload_com, derivatives)
    from . import tape_kernel as tk

    mp = np.array(np.broadcast_to(np.asarray(payload_mass, dtype=float), (len(q),)))  # writable, as one layout
    args: tuple[Any, ...] = (q, *_joint_arrays(robot), mp, np.array(payload_com, dtype=float), derivatives)
    c = chunks_for(len(q))
    kernel: Any = tk.gravity_kernel if c == 1 else tk.gravity_parallel
    F, dFm, dFc = kernel(*args, *((c,) if c > 1 else ()))
    if not derivatives:
        return Wrench(F, _zeros(F.shape), _zeros(F.shape + (3,)))
    return Wrench(F, dFm, dFc)


def _zeros(shape: tuple[int, ...]) -> Array:
    """Read-only zeros of ``shape`` without their memory (the derivatives a caller did not ask for)."""
    return np.broadcast_to(np.zeros(()), shape)
