"""The compiled kernel of :mod:`kinematics.tape` (numba): per pose, the chain (:func:`chain_pose`), then the
outputs (:func:`outputs_pose`). Module-level functions, so numba caches their machine code on disk (in
``__pycache__`` beside this file, or under ``NUMBA_CACHE_DIR`` where that is not writable) and later processes
load it instead of compiling again. Imported only when the kernel is first used.
"""

from __future__ import annotations

import numba
import numpy as np

jit = numba.njit(cache=True, fastmath=False, nogil=True)


@jit
def place(R, p, Rc, tc, Rn):
    """A CONST factor: p += R · tc; R = R · Rc (Rn scratch)."""
    for i in range(3):
        p[i] += R[i, 0] * tc[0] + R[i, 1] * tc[1] + R[i, 2] * tc[2]
    for i in range(3):
        for c in range(3):
            Rn[i, c] = R[i, 0] * Rc[0, c] + R[i, 1] * Rc[1, c] + R[i, 2] * Rc[2, c]
    R[:] = Rn


@jit
def turn(R, u, v):
    """R = R · Rot(u, v) (Rodrigues)."""
    ux, uy, uz = u[0], u[1], u[2]
    cv, sv = np.cos(v), np.sin(v)
    C = 1.0 - cv
    r00, r01, r02 = cv + ux * ux * C, ux * uy * C - uz * sv, ux * uz * C + uy * sv
    r10, r11, r12 = uy * ux * C + uz * sv, cv + uy * uy * C, uy * uz * C - ux * sv
    r20, r21, r22 = uz * ux * C - uy * sv, uz * uy * C + ux * sv, cv + uz * uz * C
    for i in range(3):
        b0, b1, b2 = R[i, 0], R[i, 1], R[i, 2]
        R[i, 0] = b0 * r00 + b1 * r10 + b2 * r20
        R[i, 1] = b0 * r01 + b1 * r11 + b2 * r21
        R[i, 2] = b0 * r02 + b1 * r12 + b2 * r22


@jit
def twist(kd, a, p, g, xi_c):
    """Add g · (twist of the factor) to one parameter's twist: ROT (a, p × a), TRANS (0, a)."""
    if kd == 1:
        xi_c[0] += g * a[0]
        xi_c[1] += g * a[1]
        xi_c[2] += g * a[2]
        xi_c[3] += g * (p[1] * a[2] - p[2] * a[1])
        xi_c[4] += g * (p[2] * a[0] - p[0] * a[2])
        xi_c[5] += g * (p[0] * a[1] - p[1] * a[0])
    else:
        xi_c[3] += g * a[0]
        xi_c[4] += g * a[1]
        xi_c[5] += g * a[2]


@jit
def chain_pose(n, kind, axis, const_R, const_t, base, ptr, param, basis, col, x, want_J, joint_of, R, p, a, Rn,
               xi, JA, JO):
    """Run every factor of pose n: the final R, p; each parameter's twist xi; the joint axes JA, JO."""
    R[:] = 0.0
    for i in range(3):
        R[i, i] = 1.0
    p[:] = 0.0
    xi[:] = 0.0
    for k in range(base.shape[0]):
        kd = kind[k]
        if kd == 0:
            place(R, p, const_R[k], const_t[k], Rn)
            continue
        v = base[k, n]
        for t in range(ptr[k], ptr[k + 1]):
            v += basis[t, n] * x[param[t]]
        for i in range(3):
            a[i] = R[i, 0] * axis[k, 0] + R[i, 1] * axis[k, 1] + R[i, 2] * axis[k, 2]
        jj = joint_of[k]
        if jj >= 0:
            JA[jj, :] = a
            JO[jj, :] = p
        if want_J:
            for t in range(ptr[k], ptr[k + 1]):
                c = col[param[t]]
                if c >= 0:
                    twist(kd, a, p, basis[t, n], xi[c])
        if kd == 2:
            for i in range(3):
                p[i] += a[i] * v
        else:
            turn(R, axis[k], v)


@jit
def outputs_pose(n, R, p, loc, R_tool, xi, n_act, col, l_param, l_point, l_axis, joint_op, joint_is_rot, JA,
                 JO, want_J, want_Jq, pts, R_tcp, J, Jr, Jq):
    """Points, TCP orientation and the Jacobians of pose n from its chain's result."""
    M = loc.shape[0]
    for m in range(M):
        for i in range(3):
            pts[n, m, i] = R[i, 0] * loc[m, 0] + R[i, 1] * loc[m, 1] + R[i, 2] * loc[m, 2] + p[i]
    for i in range(3):
        for c in range(3):
            R_tcp[n, i, c] = R[i, 0] * R_tool[0, c] + R[i, 1] * R_tool[1, c] + R[i, 2] * R_tool[2, c]
    if want_J:
        for m in range(M):
            P0, P1, P2 = pts[n, m, 0], pts[n, m, 1], pts[n, m, 2]
            for c in range(n_act):
                w0, w1, w2 = xi[c, 0], xi[c, 1], xi[c, 2]
                J[n, m, 0, c] = w1 * P2 - w2 * P1 + xi[c, 3]
                J[n, m, 1, c] = w2 * P0 - w0 * P2 + xi[c, 4]
                J[n, m, 2, c] = w0 * P1 - w1 * P0 + xi[c, 5]
        for ll in range(l_param.shape[0]):
            c = col[l_param[ll]]
            if c >= 0:
                for i in range(3):
                    J[n, l_point[ll], i, c] += R[i, l_axis[ll]]
        for c in range(n_act):
            for i in range(3):
                Jr[n, i, c] = xi[c, i]
    if want_Jq:
        for j in range(joint_op.shape[0]):
            if joint_op[j] < 0:
                continue
            a0, a1, a2 = JA[j, 0], JA[j, 1], JA[j, 2]
            if joint_is_rot[j]:
                d0, d1, d2 = pts[n, M - 1, 0] - JO[j, 0], pts[n, M - 1, 1] - JO[j, 1], pts[n, M - 1, 2] - JO[j, 2]
                Jq[n, 0, j], Jq[n, 1, j], Jq[n, 2, j] = a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0
                Jq[n, 3, j], Jq[n, 4, j], Jq[n, 5, j] = a0, a1, a2
            else:
                Jq[n, 0, j], Jq[n, 1, j], Jq[n, 2, j] = a0, a1, a2


@jit
def kernel(kind, axis, const_R, const_t, base, ptr, param, basis, col, n_act, loc, l_param, l_point, l_axis,
           R_tool, joint_op, joint_is_rot, x, want_J, want_Jq):
    K, N = base.shape
    M, dof = loc.shape[0], joint_op.shape[0]
    pts, R_tcp = np.zeros((N, M, 3)), np.zeros((N, 3, 3))
    J = np.zeros((N, M, 3, n_act if want_J else 0))
    Jr = np.zeros((N, 3, n_act if want_J else 0))
    Jq = np.zeros((N, 6, dof if want_Jq else 0))
    joint_of = np.full(K, -1, np.int64)
    for j in range(dof):
        if joint_op[j] >= 0:
            joint_of[joint_op[j]] = j
    xi = np.zeros((max(n_act, 1), 6))
    JA, JO = np.zeros((dof, 3)), np.zeros((dof, 3))
    R, Rn, p, a = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), np.zeros(3)
    for n in range(N):
        chain_pose(n, kind, axis, const_R, const_t, base, ptr, param, basis, col, x, want_J, joint_of, R, p, a,
                   Rn, xi, JA, JO)
        outputs_pose(n, R, p, loc, R_tool, xi, n_act, col, l_param, l_point, l_axis, joint_op, joint_is_rot,
                     JA, JO, want_J, want_Jq, pts, R_tcp, J, Jr, Jq)
    return pts, R_tcp, J, Jr, Jq
