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
        b0, b1, b2 = R[i, 0], R[i, 1], R[i, 2]
        R[i, 0] = b0 * Rc[0, 0] + b1 * Rc[1, 0] + b2 * Rc[2, 0]
        R[i, 1] = b0 * Rc[0, 1] + b1 * Rc[1, 1] + b2 * Rc[2, 1]
        R[i, 2] = b0 * Rc[0, 2] + b1 * Rc[1, 2] + b2 * Rc[2, 2]


@jit
def row_times(b0, b1, b2, Rc, k):
    """The row (b0, b1, b2) times Rc[k] (3, 3)."""
    return (b0 * Rc[k, 0, 0] + b1 * Rc[k, 1, 0] + b2 * Rc[k, 2, 0], b0 * Rc[k, 0, 1] + b1 * Rc[k, 1, 1] + b2 * Rc[k, 2, 1],
            b0 * Rc[k, 0, 2] + b1 * Rc[k, 1, 2] + b2 * Rc[k, 2, 2])


@jit
def place_at(R, p, Rc, tc, k):
    """:func:`place` with the factor ``Rc[k]``, ``tc[k]`` read in place (no views: they cost more than the
    arithmetic in the per-pose loops)."""
    for i in range(3):
        p[i] += R[i, 0] * tc[k, 0] + R[i, 1] * tc[k, 1] + R[i, 2] * tc[k, 2]
    for i in range(3):
        R[i, 0], R[i, 1], R[i, 2] = row_times(R[i, 0], R[i, 1], R[i, 2], Rc, k)


@jit
def place_rk(R, p, r, Rc, tc, k):
    """:func:`place_at` on pose r of stacked R (B, 3, 3), p (B, 3)."""
    for i in range(3):
        p[r, i] += R[r, i, 0] * tc[k, 0] + R[r, i, 1] * tc[k, 1] + R[r, i, 2] * tc[k, 2]
    for i in range(3):
        R[r, i, 0], R[r, i, 1], R[r, i, 2] = row_times(R[r, i, 0], R[r, i, 1], R[r, i, 2], Rc, k)


@jit
def rodrigues(ux, uy, uz, v):
    """The nine entries (row by row) of Rot(u, v), the unit axis u as three numbers."""
    cv, sv = np.cos(v), np.sin(v)
    C = 1.0 - cv
    return (cv + ux * ux * C, ux * uy * C - uz * sv, ux * uz * C + uy * sv,
            uy * ux * C + uz * sv, cv + uy * uy * C, uy * uz * C - ux * sv,
            uz * ux * C - uy * sv, uz * uy * C + ux * sv, cv + uz * uz * C)


@jit
def rotate(R, ux, uy, uz, v):
    """R = R · Rot(u, v) (Rodrigues)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rodrigues(ux, uy, uz, v)
    for i in range(3):
        b0, b1, b2 = R[i, 0], R[i, 1], R[i, 2]
        R[i, 0], R[i, 1], R[i, 2] = b0 * r00 + b1 * r10 + b2 * r20, b0 * r01 + b1 * r11 + b2 * r21, \
            b0 * r02 + b1 * r12 + b2 * r22


@jit
def rotate_r(R, r, ux, uy, uz, v):
    """:func:`rotate` on pose r of stacked R (B, 3, 3)."""
    m = rodrigues(ux, uy, uz, v)
    for i in range(3):
        b0, b1, b2 = R[r, i, 0], R[r, i, 1], R[r, i, 2]
        R[r, i, 0] = b0 * m[0] + b1 * m[3] + b2 * m[6]
        R[r, i, 1] = b0 * m[1] + b1 * m[4] + b2 * m[7]
        R[r, i, 2] = b0 * m[2] + b1 * m[5] + b2 * m[8]


@jit
def turn(R, u, v):
    """R = R · Rot(u, v) (Rodrigues)."""
    rotate(R, u[0], u[1], u[2], v)


@jit
def twist(kd, a, p, g, xi, c):
    """Add g · (twist of the factor) to parameter column c's twist xi[c]: ROT (a, p × a), TRANS (0, a)."""
    if kd == 1:
        xi[c, 0] += g * a[0]
        xi[c, 1] += g * a[1]
        xi[c, 2] += g * a[2]
        xi[c, 3] += g * (p[1] * a[2] - p[2] * a[1])
        xi[c, 4] += g * (p[2] * a[0] - p[0] * a[2])
        xi[c, 5] += g * (p[0] * a[1] - p[1] * a[0])
    else:
        xi[c, 3] += g * a[0]
        xi[c, 4] += g * a[1]
        xi[c, 5] += g * a[2]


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
            place_at(R, p, const_R, const_t, k)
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
                if c >= 0 and basis[t, n] != 0.0:  # a table's knots away from the pose: nothing to add
                    twist(kd, a, p, basis[t, n], xi, c)
        if kd == 2:
            for i in range(3):
                p[i] += a[i] * v
        else:
            rotate(R, axis[k, 0], axis[k, 1], axis[k, 2], v)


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


@jit
def rows_pose(n, R, loc, xi, n_act, col, l_param, l_point, l_axis, lo, hi, obs_target, obs_row, pts, Jrows):
    """The Jacobian rows of pose n's observations lo:hi (their targets and row numbers) from its chain's result."""
    for k in range(lo, hi):
        m, r = obs_target[k], 3 * obs_row[k]
        P0, P1, P2 = pts[n, m, 0], pts[n, m, 1], pts[n, m, 2]
        for c in range(n_act):
            w0, w1, w2 = xi[c, 0], xi[c, 1], xi[c, 2]
            Jrows[r, c] = w1 * P2 - w2 * P1 + xi[c, 3]
            Jrows[r + 1, c] = w2 * P0 - w0 * P2 + xi[c, 4]
            Jrows[r + 2, c] = w0 * P1 - w1 * P0 + xi[c, 5]
        for ll in range(l_param.shape[0]):
            c = col[l_param[ll]]
            if c >= 0 and l_point[ll] == m:
                for i in range(3):
                    Jrows[r + i, c] += R[i, l_axis[ll]]


@jit
def rows_range(lo_n, hi_n, kind, axis, const_R, const_t, base, ptr, param, basis, col, n_act, loc, l_param, l_point,
               l_axis, R_tool, x, obs_ptr, obs_target, obs_row, pts, R_tcp, Jrows):
    """:func:`kernel_rows` for poses lo_n:hi_n, with scratch of its own (what one thread of
    :func:`kernel_rows_parallel` runs)."""
    K = base.shape[0]
    J0, J3 = np.zeros((1, 1, 1, 0)), np.zeros((1, 1, 0))
    joint_of = np.full(K, -1, np.int64)
    xi = np.zeros((max(n_act, 1), 6))
    JA, JO = np.zeros((1, 3)), np.zeros((1, 3))
    R, Rn, p, a = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), np.zeros(3)
    no_joint = np.zeros(0, np.int64)
    for n in range(lo_n, hi_n):
        chain_pose(n, kind, axis, const_R, const_t, base, ptr, param, basis, col, x, True, joint_of, R, p, a,
                   Rn, xi, JA, JO)
        outputs_pose(n, R, p, loc, R_tool, xi, n_act, col, l_param, l_point, l_axis, no_joint, no_joint == 0,
                     JA, JO, False, False, pts, R_tcp, J0, J3, J3)
        rows_pose(n, R, loc, xi, n_act, col, l_param, l_point, l_axis, obs_ptr[n], obs_ptr[n + 1], obs_target,
                  obs_row, pts, Jrows)


@jit
def kernel_rows(kind, axis, const_R, const_t, base, ptr, param, basis, col, n_act, loc, l_param, l_point, l_axis,
                R_tool, x, obs_ptr, obs_target, obs_row):
    """:func:`kernel`'s points and TCP orientation, and the parameter Jacobian only at the observed points, as
    the rows of the stacked residuals (observation ``obs_row[k]`` of pose n, k in ``obs_ptr[n]:obs_ptr[n+1]``,
    is of target ``obs_target[k]``): no (N, M, 3, A) array, nothing for the unobserved TCP."""
    N, M = base.shape[1], loc.shape[0]
    pts, R_tcp = np.zeros((N, M, 3)), np.zeros((N, 3, 3))
    Jrows = np.empty((3 * obs_row.shape[0], n_act))
    rows_range(0, N, kind, axis, const_R, const_t, base, ptr, param, basis, col, n_act, loc, l_param, l_point, l_axis,
               R_tool, x, obs_ptr, obs_target, obs_row, pts, R_tcp, Jrows)
    return pts, R_tcp, Jrows


@numba.njit(cache=True, nogil=True, parallel=True)
def kernel_rows_parallel(kind, axis, const_R, const_t, base, ptr, param, basis, col, n_act, loc, l_param, l_point,
                         l_axis, R_tool, x, obs_ptr, obs_target, obs_row, chunks):
    """:func:`kernel_rows` with the poses split in ``chunks`` run by numba's threads (the same result: each pose
    writes its own rows)."""
    N, M = base.shape[1], loc.shape[0]
    pts, R_tcp = np.zeros((N, M, 3)), np.zeros((N, 3, 3))
    Jrows = np.empty((3 * obs_row.shape[0], n_act))
    for c in numba.prange(chunks):
        rows_range(c * N // chunks, (c + 1) * N // chunks, kind, axis, const_R, const_t, base, ptr, param, basis, col,
                   n_act, loc, l_param, l_point, l_axis, R_tool, x, obs_ptr, obs_target, obs_row, pts, R_tcp, Jrows)
    return pts, R_tcp, Jrows


# ---------------------------------------------------------------------------------------------- tape of new poses
@jit
def retape(q, b_kind, b_joint, b_val, t_kind, t_joint, t_val, t_coef, F):
    """base (K, N) and basis (T, N) of the tape of joint values q (N, dof) from its recipe
    (kinematics.chain.Recipe: kinds 0 a number, 1 sin(val · q_j), 2 cos(val · q_j), 3 the wrench F (N, links, 6)
    of link j dotted with coef, 4 q_j)."""
    N, K, T = q.shape[0], b_kind.shape[0], t_kind.shape[0]
    base, basis = np.empty((K, N)), np.empty((T, N))
    for k in range(K):
        for n in range(N):
            base[k, n] = q[n, b_joint[k]] if b_kind[k] == 4 else b_val[k]
    for t in range(T):
        kd, j, v = t_kind[t], t_joint[t], t_val[t]
        for n in range(N):
            if kd == 1:
                basis[t, n] = np.sin(v * q[n, j])
            elif kd == 2:
                basis[t, n] = np.cos(v * q[n, j])
            elif kd == 3:
                acc = 0.0
                for c in range(6):
                    acc += F[n, j, c] * t_coef[t, c]
                basis[t, n] = acc
            else:
                basis[t, n] = v
    return base, basis


# ---------------------------------------------------------------------------------------------- gravity load
@jit
def nominal_pose(q, n, R0, p0, t_prev, R_prev, axis, is_rev, Rs, ps, R, p):
    """Nominal link frames of pose n (:func:`kinematics.gravity.nominal_chain`) into Rs (links, 3, 3), ps (links,
    3) (R, p scratch)."""
    for i in range(3):
        p[i] = p0[i]
        for c in range(3):
            R[i, c] = R0[i, c]
    for k in range(t_prev.shape[0]):
        place_at(R, p, R_prev, t_prev, k)
        if is_rev[k]:
            rotate(R, axis[k, 0], axis[k, 1], axis[k, 2], q[n, k])
        else:
            for i in range(3):
                p[i] += (R[i, 0] * axis[k, 0] + R[i, 1] * axis[k, 1] + R[i, 2] * axis[k, 2]) * q[n, k]
        for i in range(3):
            ps[k, i] = p[i]
            for c in range(3):
                Rs[k, i, c] = R[i, c]


@jit
def rt_mul(Rs, i, v0, v1, v2, out, n, row, off, scale):
    """out[n, row, off:off + 3] = scale · (Rs[i]ᵀ v) (written in place: no views)."""
    for a in range(3):
        out[n, row, off + a] = (Rs[i, 0, a] * v0 + Rs[i, 1, a] * v1 + Rs[i, 2, a] * v2) * scale


@jit
def wrench_pose(Rs, ps, mass, com, g, mp, cp_local, want_d, n, d, F, dFm, dFc):
    """The gravity wrench of every link of pose n (:func:`kinematics.gravity.gravity_wrench`) into F[n] (links, 6),
    dFm[d] (links, 6), dFc[d] (links, 6, 3)."""
    nl = ps.shape[0]
    f = nl - 1
    g0, g1, g2 = g[0], g[1], g[2]
    cp0 = ps[f, 0] + Rs[f, 0, 0] * cp_local[0] + Rs[f, 0, 1] * cp_local[1] + Rs[f, 0, 2] * cp_local[2]
    cp1 = ps[f, 1] + Rs[f, 1, 0] * cp_local[0] + Rs[f, 1, 1] * cp_local[1] + Rs[f, 1, 2] * cp_local[2]
    cp2 = ps[f, 2] + Rs[f, 2, 0] * cp_local[0] + Rs[f, 2, 1] * cp_local[1] + Rs[f, 2, 2] * cp_local[2]
    S0, S1, S2 = mp * cp0, mp * cp1, mp * cp2
    M = mp
    for i in range(nl - 1, -1, -1):
        M += mass[i]
        S0 += mass[i] * (ps[i, 0] + Rs[i, 0, 0] * com[i, 0] + Rs[i, 0, 1] * com[i, 1] + Rs[i, 0, 2] * com[i, 2])
        S1 += mass[i] * (ps[i, 1] + Rs[i, 1, 0] * com[i, 0] + Rs[i, 1, 1] * com[i, 1] + Rs[i, 1, 2] * com[i, 2])
        S2 += mass[i] * (ps[i, 2] + Rs[i, 2, 0] * com[i, 0] + Rs[i, 2, 1] * com[i, 1] + Rs[i, 2, 2] * com[i, 2])
        a0, a1, a2 = S0 - M * ps[i, 0], S1 - M * ps[i, 1], S2 - M * ps[i, 2]
        rt_mul(Rs, i, g0, g1, g2, F, n, i, 0, M)
        rt_mul(Rs, i, a1 * g2 - a2 * g1, a2 * g0 - a0 * g2, a0 * g1 - a1 * g0, F, n, i, 3, 1.0)
        if not want_d:
            continue
        rt_mul(Rs, i, g0, g1, g2, dFm, d, i, 0, 1.0)
        a0, a1, a2 = cp0 - ps[i, 0], cp1 - ps[i, 1], cp2 - ps[i, 2]
        rt_mul(Rs, i, a1 * g2 - a2 * g1, a2 * g0 - a0 * g2, a0 * g1 - a1 * g0, dFm, d, i, 3, 1.0)
        for k in range(3):
            a0, a1, a2 = Rs[f, 0, k], Rs[f, 1, k], Rs[f, 2, k]
            c0, c1, c2 = a1 * g2 - a2 * g1, a2 * g0 - a0 * g2, a0 * g1 - a1 * g0
            for a in range(3):
                dFc[d, i, 3 + a, k] = mp * (Rs[i, 0, a] * c0 + Rs[i, 1, a] * c1 + Rs[i, 2, a] * c2)


@jit
def gravity_range(a, b, q, R0, p0, t_prev, R_prev, axis, is_rev, mass, com, g, mp, cp_local, want_d, F, dFm, dFc):
    """The gravity wrench of poses a … b − 1 into F, dFm, dFc (their first row when not want_d)."""
    nl = q.shape[1]
    Rs, ps = np.zeros((nl, 3, 3)), np.zeros((nl, 3))
    R, p = np.zeros((3, 3)), np.zeros(3)
    for n in range(a, b):
        nominal_pose(q, n, R0, p0, t_prev, R_prev, axis, is_rev, Rs, ps, R, p)
        wrench_pose(Rs, ps, mass, com, g, mp[n], cp_local, want_d, n, n if want_d else 0, F, dFm, dFc)


@jit
def gravity_kernel(q, R0, p0, t_prev, R_prev, axis, is_rev, mass, com, g, mp, cp_local, want_d):
    """F (N, n, 6) and its payload derivatives (N, n, 6), (N, n, 6, 3) of every pose (one row of zeros unless
    want_d)."""
    N, nl = q.shape
    nd = N if want_d else 1
    F, dFm, dFc = np.empty((N, nl, 6)), np.zeros((nd, nl, 6)), np.zeros((nd, nl, 6, 3))
    gravity_range(0, N, q, R0, p0, t_prev, R_prev, axis, is_rev, mass, com, g, mp, cp_local, want_d, F, dFm, dFc)
    return F, dFm, dFc


@numba.njit(cache=True, nogil=True, parallel=True)
def gravity_parallel(q, R0, p0, t_prev, R_prev, axis, is_rev, mass, com, g, mp, cp_local, want_d, chunks):
    """:func:`gravity_kernel` with the poses split in ``chunks`` run by numba's threads (the same result)."""
    N, nl = q.shape
    nd = N if want_d else 1
    F, dFm, dFc = np.empty((N, nl, 6)), np.zeros((nd, nl, 6)), np.zeros((nd, nl, 6, 3))
    for c in numba.prange(chunks):
        gravity_range(c * N // chunks, (c + 1) * N // chunks, q, R0, p0, t_prev, R_prev, axis, is_rev, mass, com, g,
                      mp, cp_local, want_d, F, dFm, dFc)
    return F, dFm, dFc


# ---------------------------------------------------------------------------------------------- frozen chain
# A tape evaluated at its poses' own joint values, collapsed per pose into rigid segments between the joints'
# motion factors: T = S_0 · M_1(v_1) · S_1 ⋯ M_m(v_m) · S_m (S_m ends at the TCP). Moving a joint then moves only
# its motion value (v = v0 + δq); every other factor keeps the value it had (see kinematics.tape.Frozen).
@jit
def _identity(R, p):
    R[:] = 0.0
    for i in range(3):
        R[i, i] = 1.0
    p[:] = 0.0


@jit
def freeze_op(k, a, b, kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of, SR, St, v0, R, p, Rn):
    """Factor k of poses a … b − 1 (the poses inner: the tape's rows are read in order); a motion factor ends a
    segment: the chain so far goes into SR, St (N, m + 1, …), its value into v0, the chain restarts."""
    kd, s = kind[k], seg_of[k]
    for n in range(a, b):
        r = n - a
        if kd == 0:
            place_rk(R, p, r, const_R, const_t, k)
            continue
        v = base[k, n]
        for t in range(ptr[k], ptr[k + 1]):
            v += basis[t, n] * x[param[t]]
        if s >= 0:
            for i in range(3):
                St[n, s, i] = p[r, i]
                p[r, i] = 0.0
                for c in range(3):
                    SR[n, s, i, c] = R[r, i, c]
                    R[r, i, c] = 1.0 if i == c else 0.0
            v0[n, s] = v
        elif kd == 2:
            for i in range(3):
                p[r, i] += (R[r, i, 0] * axis[k, 0] + R[r, i, 1] * axis[k, 1] + R[r, i, 2] * axis[k, 2]) * v
        else:
            rotate_r(R, r, axis[k, 0], axis[k, 1], axis[k, 2], v)


@jit
def _uniform(k, kind, base, ptr, basis, seg_of):
    """Whether factor k has one value at every pose (a placement, or no term that varies with the pose) and is
    no joint's motion."""
    if kind[k] == 0:
        return True
    if seg_of[k] >= 0:
        return False
    N = base.shape[1]
    for n in range(1, N):
        if base[k, n] != base[k, 0]:
            return False
    for t in range(ptr[k], ptr[k + 1]):
        for n in range(1, N):
            if basis[t, n] != basis[t, 0]:
                return False
    return True


@jit
def freeze_plan(kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of):
    """The factors to run per pose: ``prog`` (P,) a factor's index, or −1 − r for run r of consecutive factors
    with one value at every pose, composed once into run_R (r, 3, 3), run_t (r, 3)."""
    K = base.shape[0]
    prog = np.empty(K, np.int64)
    run_R, run_t, Rn = np.zeros((K, 3, 3)), np.zeros((K, 3)), np.zeros((3, 3))
    no_SR, no_St, no_v0 = np.zeros((1, 1, 3, 3)), np.zeros((1, 1, 3)), np.zeros((1, 1))  # no motion in a run
    P = nr = 0
    k = 0
    while k < K:
        if not _uniform(k, kind, base, ptr, basis, seg_of):
            prog[P] = k
            P, k = P + 1, k + 1
            continue
        _identity(run_R[nr], run_t[nr])
        while k < K and _uniform(k, kind, base, ptr, basis, seg_of):
            freeze_op(k, 0, 1, kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of, no_SR, no_St, no_v0,
                      run_R[nr:nr + 1], run_t[nr:nr + 1], Rn)
            k += 1
        prog[P] = -1 - nr
        P, nr = P + 1, nr + 1
    return prog[:P], run_R[:nr], run_t[:nr]


FREEZE_BLOCK = 256
"""Poses a freeze runs every factor over at a time (their chain state stays in the cache)."""


@jit
def freeze_range(a, b, kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of, loc_tcp, R_tool, SR, St,
                 v0, prog, run_R, run_t):
    """The segments SR, St and motion values v0 of poses a … b − 1 (the factors of ``prog``, see
    :func:`freeze_plan`, over blocks of :data:`FREEZE_BLOCK` poses); the last segment ends at the TCP."""
    n_seg = v0.shape[1]
    R, p, Rn = np.zeros((FREEZE_BLOCK, 3, 3)), np.zeros((FREEZE_BLOCK, 3)), np.zeros((3, 3))
    for a0 in range(a, b, FREEZE_BLOCK):
        b0 = min(a0 + FREEZE_BLOCK, b)
        for r in range(b0 - a0):
            _identity(R[r], p[r])
        for k in prog:
            if k < 0:
                for r in range(b0 - a0):
                    place_rk(R, p, r, run_R, run_t, -1 - k)
            else:
                freeze_op(k, a0, b0, kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of, SR, St, v0,
                          R, p, Rn)
        for r in range(b0 - a0):
            place(R[r], p[r], R_tool, loc_tcp, Rn)
            SR[a0 + r, n_seg] = R[r]
            St[a0 + r, n_seg] = p[r]


@jit
def freeze(kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of, n_seg, loc_tcp, R_tool):
    """The segments SR (N, m + 1, 3, 3), St (N, m + 1, 3) and motion values v0 (N, m) of every pose."""
    N = base.shape[1]
    SR, St, v0 = np.zeros((N, n_seg + 1, 3, 3)), np.zeros((N, n_seg + 1, 3)), np.zeros((N, n_seg))
    plan = freeze_plan(kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of)
    freeze_range(0, N, kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of, loc_tcp, R_tool, SR, St, v0,
                 *plan)
    return SR, St, v0


@numba.njit(cache=True, nogil=True, parallel=True)
def freeze_parallel(kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of, n_seg, loc_tcp, R_tool, chunks):
    """:func:`freeze` with the poses split in ``chunks`` run by numba's threads (the same result)."""
    N = base.shape[1]
    SR, St, v0 = np.zeros((N, n_seg + 1, 3, 3)), np.zeros((N, n_seg + 1, 3)), np.zeros((N, n_seg))
    prog, run_R, run_t = freeze_plan(kind, axis, const_R, const_t, base, ptr, param, basis, x, seg_of)
    for c in numba.prange(chunks):
        freeze_range(c * N // chunks, (c + 1) * N // chunks, kind, axis, const_R, const_t, base, ptr, param, basis,
                     x, seg_of, loc_tcp, R_tool, SR, St, v0, prog, run_R, run_t)
    return SR, St, v0


@jit
def segment(SR, St, dSR, dSt, djoint, q, q0, n, s, Rs, ts):
    """Segment s of pose n into Rs, ts: frozen, plus its first-order change Σ_d (q − q0[n])[djoint[d]] ·
    (dSR, dSt)[n, d, s] where the frozen form carries one (no directions: as frozen)."""
    for i in range(3):
        ts[i] = St[n, s, i]
        for c in range(3):
            Rs[i, c] = SR[n, s, i, c]
    for d in range(djoint.shape[0]):
        dq = q[djoint[d]] - q0[n, djoint[d]]
        for i in range(3):
            ts[i] += dSt[n, d, s, i] * dq
            for c in range(3):
                Rs[i, c] += dSR[n, d, s, i, c] * dq


@jit
def frozen_fk(SR, St, v0, dSR, dSt, dv, djoint, q, q0, n, mkind, maxis, mjoint, R, p, Rn, A, O, Rs, ts):
    """TCP R, p of frozen pose n at joint values q (dof,) (frozen at q0[n]); the motion axes A (m, 3) and their
    origins O (m, 3) in the root frame; Rn, Rs, ts scratch. The frozen arrays are indexed in place (no views:
    they cost more than the arithmetic)."""
    lin = djoint.shape[0] > 0
    if lin:
        segment(SR, St, dSR, dSt, djoint, q, q0, n, 0, R, p)
    else:
        for i in range(3):
            p[i] = St[n, 0, i]
            for c in range(3):
                R[i, c] = SR[n, 0, i, c]
    for s in range(v0.shape[1]):
        for i in range(3):
            A[s, i] = R[i, 0] * maxis[s, 0] + R[i, 1] * maxis[s, 1] + R[i, 2] * maxis[s, 2]
            O[s, i] = p[i]
        v = v0[n, s] + q[mjoint[s]] - q0[n, mjoint[s]]
        for d in range(djoint.shape[0]):
            v += dv[n, d, s] * (q[djoint[d]] - q0[n, djoint[d]])
        if mkind[s] == 2:
            for i in range(3):
                p[i] += A[s, i] * v
        else:
            rotate(R, maxis[s, 0], maxis[s, 1], maxis[s, 2], v)
        if lin:
            segment(SR, St, dSR, dSt, djoint, q, q0, n, s + 1, Rs, ts)
            place(R, p, Rs, ts, Rn)
        else:
            for i in range(3):
                p[i] += R[i, 0] * St[n, s + 1, 0] + R[i, 1] * St[n, s + 1, 1] + R[i, 2] * St[n, s + 1, 2]
            for i in range(3):
                b0, b1, b2 = R[i, 0], R[i, 1], R[i, 2]
                for c in range(3):
                    R[i, c] = b0 * SR[n, s + 1, 0, c] + b1 * SR[n, s + 1, 1, c] + b2 * SR[n, s + 1, 2, c]


@jit
def frozen_jacobian(p, mkind, mjoint, A, O, Jq):
    """The TCP joint Jacobian Jq (6, dof) (linear; angular) of the frozen pose (exact for it)."""
    Jq[:] = 0.0
    for s in range(mjoint.shape[0]):
        j = mjoint[s]
        if mkind[s] == 2:
            for i in range(3):
                Jq[i, j] += A[s, i]
        else:
            d0, d1, d2 = p[0] - O[s, 0], p[1] - O[s, 1], p[2] - O[s, 2]
            Jq[0, j] += A[s, 1] * d2 - A[s, 2] * d1
            Jq[1, j] += A[s, 2] * d0 - A[s, 0] * d2
            Jq[2, j] += A[s, 0] * d1 - A[s, 1] * d0
            for i in range(3):
                Jq[3 + i, j] += A[s, i]


@jit
def frozen_batch(SR, St, v0, dSR, dSt, dv, djoint, q, q0, mkind, maxis, mjoint, dof):
    """TCP p (N, 3), R (N, 3, 3) and joint Jacobian (N, 6, dof) of frozen poses at joint values q (N, dof)."""
    N, m = v0.shape
    P, Rt, J = np.zeros((N, 3)), np.zeros((N, 3, 3)), np.zeros((N, 6, dof))
    Rn, A, O, Rs, ts = np.zeros((3, 3)), np.zeros((m, 3)), np.zeros((m, 3)), np.zeros((3, 3)), np.zeros(3)
    for n in range(N):
        frozen_fk(SR, St, v0, dSR, dSt, dv, djoint, q[n], q0, n, mkind, maxis, mjoint, Rt[n], P[n], Rn, A, O, Rs, ts)
        frozen_jacobian(P[n], mkind, mjoint, A, O, J[n])
    return P, Rt, J


# ---------------------------------------------------------------------------------------------- Newton on it
@jit
def tcp_error_pose(T, n, R, p, e, M):
    """e (6,) = (p_target − p, log(R_target Rᵀ)) of target T[n] (world axis-angle, as
    kinematics.compensate._log_rot); M scratch."""
    for i in range(3):
        e[i] = T[n, i, 3] - p[i]
        for c in range(3):
            M[i, c] = T[n, i, 0] * R[c, 0] + T[n, i, 1] * R[c, 1] + T[n, i, 2] * R[c, 2]
    cos_th = min(1.0, max(-1.0, (M[0, 0] + M[1, 1] + M[2, 2] - 1.0) / 2.0))
    th = np.arccos(cos_th)
    s = np.sin(th)
    f = th / max(2.0 * s, 1e-300) if s > 1e-9 else 0.5
    e[3], e[4], e[5] = (M[2, 1] - M[1, 2]) * f, (M[0, 2] - M[2, 0]) * f, (M[1, 0] - M[0, 1]) * f


@jit
def solve_small(A, b, out):
    """out = A⁻¹ b (Gaussian elimination with partial pivoting; A, b are overwritten); zeros if A is singular."""
    n = b.shape[0]
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(A[r, c]) > abs(A[piv, c]):
                piv = r
        if not abs(A[piv, c]) > 1e-300:
            out[:] = 0.0
            return
        if piv != c:
            for k in range(n):
                A[c, k], A[piv, k] = A[piv, k], A[c, k]
            b[c], b[piv] = b[piv], b[c]
        for r in range(c + 1, n):
            f = A[r, c] / A[c, c]
            for k in range(c, n):
                A[r, k] -= f * A[c, k]
            b[r] -= f * b[c]
    for r in range(n - 1, -1, -1):
        acc = b[r]
        for k in range(r + 1, n):
            acc -= A[r, k] * out[k]
        out[r] = acc / A[r, r]


@jit
def normal_equations(J, e, w, free, mu, blocked, A, b):
    """A = JᵀJ + μI, b = Jᵀe over the free joints (rows weighted by w); a blocked joint's column is left out
    (its row and column of A: the identity's, its entry of b: 0)."""
    nf = free.shape[0]
    for a in range(nf):
        b[a] = 0.0
        for c in range(nf):
            A[a, c] = 0.0
        if blocked[a]:
            A[a, a] = 1.0 + mu
            continue
        ja = free[a]
        for i in range(6):
            b[a] += J[i, ja] * w[i] * w[i] * e[i]
        for c in range(a + 1):
            if blocked[c]:
                continue
            acc = 0.0
            jc = free[c]
            for i in range(6):
                acc += J[i, ja] * J[i, jc] * w[i] * w[i]
            A[a, c] = acc
            A[c, a] = acc
        A[a, a] += mu


@jit
def lm_step(J, e, w, free, mu, q, lo, hi, clamp, step, A, b, blocked):
    """The damped Gauss–Newton step on the free joints (kinematics.compensate.solve_ik), at most 0.3 a joint;
    ``clamp``: a joint at a limit the step pushes outward is held (active set). A, b, blocked scratch."""
    nf = free.shape[0]
    blocked[:] = False
    normal_equations(J, e, w, free, mu, blocked, A, b)
    solve_small(A, b, step)
    if clamp:
        for a in range(nf):
            qa = q[free[a]]
            blocked[a] = (qa <= lo[free[a]] + 1e-12 and step[a] < 0) or (qa >= hi[free[a]] - 1e-12 and step[a] > 0)
        if blocked.any():
            normal_equations(J, e, w, free, mu, blocked, A, b)
            solve_small(A, b, step)
    big = 0.0
    for a in range(nf):
        if blocked[a]:
            step[a] = 0.0
        big = max(big, abs(step[a]))
    scale = min(1.0, 0.3 / max(big, 1e-300))
    for a in range(nf):
        step[a] *= scale


@jit
def _cost(e, w):
    c = 0.0
    for i in range(6):
        c += (e[i] * w[i]) ** 2
    return c


@jit
def _reached(e, tol_pos, tol_rot):
    return np.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2) <= tol_pos and np.sqrt(e[3] ** 2 + e[4] ** 2 + e[5] ** 2) <= tol_rot


@jit
def newton_pose(SR, St, v0, dSR, dSt, dv, djoint, q0, n, mkind, maxis, mjoint, T, free, lo, hi, w, tol_pos, tol_rot,
                max_iter, damping, clamp, q_out, e0, e_out, ws):
    """Levenberg–Marquardt on frozen pose n from q0[n] (kinematics.compensate.solve_ik): q_out[n], the error
    e0[n] at q0[n] (exact: the pose is frozen there) and e_out[n] at q_out[n]. Returns (iterations, 0 reached |
    1 stuck | 2 out of steps). The arrays of the poses are indexed in place (no per-pose views)."""
    R, p, Rn, A, O, J, J_t, e_t, q_t, step, LA, Lb, blocked, M, Rs, ts = ws
    nf = free.shape[0]
    q, e = q_out[n], e_out[n]
    q[:] = q0[n]
    frozen_fk(SR, St, v0, dSR, dSt, dv, djoint, q, q0, n, mkind, maxis, mjoint, R, p, Rn, A, O, Rs, ts)
    frozen_jacobian(p, mkind, mjoint, A, O, J)
    tcp_error_pose(T, n, R, p, e, M)
    e0[n] = e
    cost, mu, it = _cost(e, w), damping, 0
    if _reached(e, tol_pos, tol_rot):
        return 0, 0
    while it < max_iter:
        it += 1
        lm_step(J, e, w, free, mu, q, lo, hi, clamp, step, LA, Lb, blocked)
        q_t[:] = q
        for a in range(nf):
            j = free[a]
            q_t[j] += step[a]
            if clamp:
                q_t[j] = min(max(q_t[j], lo[j]), hi[j])
        frozen_fk(SR, St, v0, dSR, dSt, dv, djoint, q_t, q0, n, mkind, maxis, mjoint, R, p, Rn, A, O, Rs, ts)
        tcp_error_pose(T, n, R, p, e_t, M)
        c_t = _cost(e_t, w)
        if np.isfinite(c_t) and c_t < cost:
            frozen_jacobian(p, mkind, mjoint, A, O, J_t)
            q[:], e[:], J[:], cost = q_t, e_t, J_t, c_t
            mu = max(mu * 0.1, damping)
            if _reached(e, tol_pos, tol_rot):
                return it, 0
        else:
            mu = max(mu, 1e-8) * 100.0
            if mu > 1e4:
                return it, 1
    return it, 2


@jit
def newton_range(a, b, SR, St, v0, dSR, dSt, dv, djoint, q0, mkind, maxis, mjoint, T, free, lo, hi, w, tol_pos,
                 tol_rot, max_iter, damping, clamp, q, e0, e, it, status):
    """:func:`newton_pose` for poses a … b − 1."""
    m, dof, nf = v0.shape[1], q0.shape[1], free.shape[0]
    ws = (np.zeros((3, 3)), np.zeros(3), np.zeros((3, 3)), np.zeros((m, 3)), np.zeros((m, 3)), np.zeros((6, dof)),
          np.zeros((6, dof)), np.zeros(6), np.zeros(dof), np.zeros(nf), np.zeros((nf, nf)), np.zeros(nf),
          np.zeros(nf, np.bool_), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3))
    for n in range(a, b):
        it[n], status[n] = newton_pose(SR, St, v0, dSR, dSt, dv, djoint, q0, n, mkind, maxis, mjoint, T, free, lo,
                                       hi, w, tol_pos, tol_rot, max_iter[n], damping, clamp, q, e0, e, ws)


@jit
def newton(SR, St, v0, dSR, dSt, dv, djoint, q0, mkind, maxis, mjoint, T, free, lo, hi, w, tol_pos, tol_rot, max_iter,
           damping, clamp):
    """:func:`newton_pose` for every pose (one thread)."""
    N, dof = q0.shape
    q, e0, e = np.zeros((N, dof)), np.zeros((N, 6)), np.zeros((N, 6))
    it, status = np.zeros(N, np.int64), np.zeros(N, np.int64)
    newton_range(0, N, SR, St, v0, dSR, dSt, dv, djoint, q0, mkind, maxis, mjoint, T, free, lo, hi, w, tol_pos,
                 tol_rot, max_iter, damping, clamp, q, e0, e, it, status)
    return q, e0, e, it, status


@numba.njit(cache=True, nogil=True, parallel=True)
def newton_parallel(SR, St, v0, dSR, dSt, dv, djoint, q0, mkind, maxis, mjoint, T, free, lo, hi, w, tol_pos, tol_rot,
                    max_iter, damping, clamp, chunks):
    """:func:`newton` with the poses split in ``chunks`` run by numba's threads (the same result)."""
    N, dof = q0.shape
    q, e0, e = np.zeros((N, dof)), np.zeros((N, 6)), np.zeros((N, 6))
    it, status = np.zeros(N, np.int64), np.zeros(N, np.int64)
    for c in numba.prange(chunks):
        newton_range(c * N // chunks, (c + 1) * N // chunks, SR, St, v0, dSR, dSt, dv, djoint, q0, mkind, maxis,
                     mjoint, T, free, lo, hi, w, tol_pos, tol_rot, max_iter, damping, clamp, q, e0, e, it, status)
    return q, e0, e, it, status


# ---------------------------------------------------------------------------------------------- closed-form IK
@jit
def nearest_turn_pose(q, n, b, ref, is_rev, lo, hi):
    """kinematics.analytic_ik.nearest_turn of configuration q[n, b] (reference ref[n]), in place."""
    two_pi = 2 * np.pi
    for k in range(q.shape[2]):
        if not is_rev[k]:
            continue
        base = q[n, b, k] + two_pi * np.rint((ref[n, k] - q[n, b, k]) / two_pi)
        best = base
        for shift in (-two_pi, two_pi):
            cand = base + shift
            if lo[k] <= cand <= hi[k] and not (lo[k] <= best <= hi[k]):
                best = cand
        q[n, b, k] = best


@jit
def wrist_matrix(q1, q23, Rb, Tf, n, Z, W):
    """W = R3ᵀ R_flange of one arm branch (q1 and q2 + q3; kinematics.analytic_ik.solve_branches) of flange pose
    Tf[n]: what the wrist turns; Z scratch. The two wrist branches of an arm branch share it."""
    c1, s1 = np.cos(q1), np.sin(q1)
    c23, s23 = np.cos(q23), np.sin(q23)
    Z[0, 0], Z[0, 1], Z[0, 2] = c1 * c23, -s1, c1 * s23  # Rz(q1) Ry(q2 + q3)
    Z[1, 0], Z[1, 1], Z[1, 2] = s1 * c23, c1, s1 * s23
    Z[2, 0], Z[2, 1], Z[2, 2] = -s23, 0.0, c23
    for i in range(3):
        for c in range(3):
            acc = 0.0
            for a in range(3):
                r3 = Rb[a, 0] * Z[0, i] + Rb[a, 1] * Z[1, i] + Rb[a, 2] * Z[2, i]  # R3[a, i]
                acc += r3 * Tf[n, a, c]
            W[i, c] = acc


@jit
def wrist_pose(q, n, b, n_pre, W, wr, q4_ref):
    """q4, q5, q6 of branch b of pose n into q from its arm branch's :func:`wrist_matrix` W; returns sin q5."""
    c5 = min(1.0, max(-1.0, W[0, 0]))
    q5 = wr * np.arccos(c5)
    if np.hypot(W[1, 0], W[2, 0]) < 1e-12:  # q5 = 0 or π: only q4 ± q6 is fixed
        theta = np.arctan2(W[2, 1], W[1, 1])
        q4 = q4_ref
        q6 = theta - q4 if c5 > 0 else q4 - theta
    else:
        q4 = np.arctan2(wr * W[1, 0], -wr * W[2, 0])
        q6 = np.arctan2(wr * W[0, 1], wr * W[0, 2])
    q[n, b, n_pre + 3], q[n, b, n_pre + 4], q[n, b, n_pre + 5] = q4, q5, q6
    return np.sin(q5)


@jit
def wrist_centre(Tf, q_pre, n, Rb, ob, o1, pre_t, pre_axis, t6, loc, d, cb):
    """The wrist centre of flange pose Tf[n] in the q1 frame (cb; loc, d scratch)."""
    n_pre = q_pre.shape[1]
    loc[:] = o1  # the q1 frame's origin in the base frame
    for k in range(n_pre):
        for i in range(3):
            loc[i] += pre_t[k, i] + pre_axis[k, i] * q_pre[n, k]
    for i in range(3):  # wrist centre minus the q1 origin, in the world
        d[i] = Tf[n, i, 3] - (Tf[n, i, 0] * t6[0] + Tf[n, i, 1] * t6[1] + Tf[n, i, 2] * t6[2]) - ob[i] \
            - (Rb[i, 0] * loc[0] + Rb[i, 1] * loc[1] + Rb[i, 2] * loc[2])
    for i in range(3):
        cb[i] = Rb[0, i] * d[0] + Rb[1, i] * d[1] + Rb[2, i] * d[2]


@jit
def branches_pose(Tf, q_pre, ref, n, Rb, ob, o1, pre_t, pre_axis, t2, t3, s, t6, signs, is_rev, lo, hi, tol, q,
                  exists, singular, lim, ws):
    """The eight branches of flange pose n (kinematics.analytic_ik.solve_branches) into q[n] (8, dof) and the
    flags [n] (8,); ws (3, 3, 3) scratch. The wrist's two branches (the last sign, fastest in the order) share
    their arm branch's q1, q2, q3 and wrist matrix. The arrays are indexed in place (no per-pose views)."""
    n_pre, dof = q_pre.shape[1], q.shape[2]
    Z, W, cb = ws[1], ws[2], ws[0, 2]
    wrist_centre(Tf, q_pre, n, Rb, ob, o1, pre_t, pre_axis, t6, ws[0, 0], ws[0, 1], cb)
    r, phi = np.hypot(cb[0], cb[1]), np.arctan2(cb[1], cb[0])
    A, B = t3[0] * s[0] + t3[2] * s[2], t3[0] * s[2] - t3[2] * s[0]
    hyp = np.hypot(A, B)
    cosd = q1 = q2 = q3 = 0.0
    for b in range(8):
        sh, el, wr = signs[b, 0], signs[b, 1], signs[b, 2]
        for k in range(n_pre):
            q[n, b, k] = q_pre[n, k]
        if b % 2 == 0:  # a new arm branch
            q1 = phi + (np.pi if sh < 0 else 0.0)
            wx, wz = sh * r - t2[0], cb[2] - t2[2]
            cosd = ((wx**2 + wz**2 - (t3 @ t3) - (s @ s)) / 2) / hyp
            q3 = np.arctan2(B, A) + el * np.arccos(min(1.0, max(-1.0, cosd)))
            ux = t3[0] + np.cos(q3) * s[0] + np.sin(q3) * s[2]
            uz = t3[2] - np.sin(q3) * s[0] + np.cos(q3) * s[2]
            q2 = np.arctan2(uz, ux) - np.arctan2(wz, wx)
            wrist_matrix(q1, q2 + q3, Rb, Tf, n, Z, W)
        q[n, b, n_pre], q[n, b, n_pre + 1], q[n, b, n_pre + 2] = q1, q2, q3
        exists[n, b] = abs(cosd) <= 1.0
        s5 = wrist_pose(q, n, b, n_pre, W, wr, ref[n, n_pre + 3])
        singular[n, b] = abs(s5) < tol or np.sqrt(max(1 - cosd**2, 0.0)) < tol or r < tol
        ok = exists[n, b]
        if not ok:
            for k in range(dof):
                q[n, b, k] = np.nan
        else:
            nearest_turn_pose(q, n, b, ref, is_rev, lo, hi)
            for k in range(dof):
                ok = ok and lo[k] - 1e-9 <= q[n, b, k] <= hi[k] + 1e-9
        lim[n, b] = ok


@jit
def branches(Tf, q_pre, ref, Rb, ob, o1, pre_t, pre_axis, t2, t3, s, t6, signs, is_rev, lo, hi, tol):
    """:func:`branches_pose` for N flange poses: q (N, 8, dof), exists, singular, within limits (N, 8)."""
    N, dof = ref.shape
    q = np.empty((N, 8, dof))
    ex, sg, lm = np.zeros((N, 8), np.bool_), np.zeros((N, 8), np.bool_), np.zeros((N, 8), np.bool_)
    ws = np.zeros((3, 3, 3))
    for n in range(N):
        branches_pose(Tf, q_pre, ref, n, Rb, ob, o1, pre_t, pre_axis, t2, t3, s, t6, signs, is_rev, lo, hi, tol, q, ex,
                      sg, lm, ws)
    return q, ex, sg, lm


@numba.njit(cache=True, nogil=True, parallel=True)
def branches_parallel(Tf, q_pre, ref, Rb, ob, o1, pre_t, pre_axis, t2, t3, s, t6, signs, is_rev, lo, hi, tol, chunks):
    """:func:`branches` with the poses split in ``chunks`` run by numba's threads (the same result)."""
    N, dof = ref.shape
    q = np.empty((N, 8, dof))
    ex, sg, lm = np.zeros((N, 8), np.bool_), np.zeros((N, 8), np.bool_), np.zeros((N, 8), np.bool_)
    for c in numba.prange(chunks):
        ws = np.zeros((3, 3, 3))
        for n in range(c * N // chunks, (c + 1) * N // chunks):
            branches_pose(Tf, q_pre, ref, n, Rb, ob, o1, pre_t, pre_axis, t2, t3, s, t6, signs, is_rev, lo, hi, tol,
                          q, ex, sg, lm, ws)
    return q, ex, sg, lm
