"""Small rigid-transform helpers, batched over a leading pose axis.

Convention: ``p_a = T_a_b · p_b``; a rotation ``R_a_b`` turns vectors from frame b to frame a.
Quaternions inside the project are ``wxyz`` (viser's order); :func:`wxyz_to_xyzw` and
:func:`xyzw_to_wxyz` are the one place where pinocchio's ``xyzw`` order is converted.
Euler angles of a small offset ``(α, β, γ)`` are applied as ``Rx(α) · Ry(β) · Rz(γ)`` (intrinsic x-y-z).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

AXES: dict[str, Array] = {
    "x": np.array([1.0, 0.0, 0.0]),
    "y": np.array([0.0, 1.0, 0.0]),
    "z": np.array([0.0, 0.0, 1.0]),
}
for _a in AXES.values():
    _a.flags.writeable = False  # shared: nobody may edit them in place


def skew(v: Array) -> Array:
    """Cross-product matrix of ``v`` with shape ``(..., 3)`` → ``(..., 3, 3)``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rot_axis(axis: Array, angle: Array) -> Array:
    """Rotation about unit ``axis`` (3,) by ``angle`` (N,) [rad] → (N, 3, 3) (Rodrigues)."""
    angle = np.asarray(angle, dtype=float)
    axis = np.asarray(axis, dtype=float)
    s, c = np.sin(angle), np.cos(angle)
    nz = np.flatnonzero(np.abs(axis) > 0)
    if len(nz) == 1 and abs(axis[nz[0]]) == 1.0:
        # elementary axis: fill the four entries directly
        i = int(nz[0])
        j, k = (i + 1) % 3, (i + 2) % 3
        s = s * axis[i]
        out = np.zeros(angle.shape + (3, 3))
        out[..., i, i] = 1.0
        out[..., j, j] = c
        out[..., k, k] = c
        out[..., j, k] = -s
        out[..., k, j] = s
        return out
    kk = skew(axis)
    return np.eye(3) + s[..., None, None] * kk + (1.0 - c)[..., None, None] * (kk @ kk)


def rot_xyz(angles: Array) -> Array:
    """``Rx(α) Ry(β) Rz(γ)`` for ``angles`` (..., 3) [rad] → (..., 3, 3)."""
    a = np.asarray(angles, dtype=float)
    rx = rot_axis(AXES["x"], a[..., 0])
    ry = rot_axis(AXES["y"], a[..., 1])
    rz = rot_axis(AXES["z"], a[..., 2])
    return rx @ ry @ rz


def xyz_from_rot(r: Array) -> Array:
    """Inverse of :func:`rot_xyz`: intrinsic x-y-z angles (..., 3) [rad] of ``r`` (..., 3, 3)."""
    r = np.asarray(r, dtype=float)
    beta = np.arcsin(np.clip(r[..., 0, 2], -1.0, 1.0))
    alpha = np.arctan2(-r[..., 1, 2], r[..., 2, 2])
    gamma = np.arctan2(-r[..., 0, 1], r[..., 0, 0])
    return np.stack([alpha, beta, gamma], axis=-1)


def make_T(r: Array, t: Array) -> Array:
    """Homogeneous 4×4 from ``r`` (..., 3, 3) and ``t`` (..., 3)."""
    r = np.asarray(r, dtype=float)
    t = np.asarray(t, dtype=float)
    out = np.zeros(np.broadcast_shapes(r.shape[:-2], t.shape[:-1]) + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def inv_T(T: Array) -> Array:
    """Inverse of homogeneous transforms (..., 4, 4)."""
    r = T[..., :3, :3]
    t = T[..., :3, 3]
    rt = np.swapaxes(r, -1, -2)
    return make_T(rt, -np.einsum("...ij,...j->...i", rt, t))


def pose_to_T(xyz: Array, angles: Array) -> Array:
    """4×4 from a translation (3,) [m] and x-y-z angles (3,) [rad]."""
    return make_T(rot_xyz(np.asarray(angles, dtype=float)), np.asarray(xyz, dtype=float))


def wxyz_to_xyzw(q: Array) -> Array:
    """Quaternion order conversion ``wxyz`` → pinocchio's ``xyzw``."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def xyzw_to_wxyz(q: Array) -> Array:
    """Quaternion order conversion pinocchio's ``xyzw`` → ``wxyz``."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def rot_to_wxyz(r: Array) -> Array:
    """Unit quaternion ``wxyz`` (..., 4) of rotation matrices (..., 3, 3), w ≥ 0."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r, axis1=-2, axis2=-1)
    q = np.empty(r.shape[:-2] + (4,))
    # Robust (Shepperd) selection of the largest component.
    cand = np.stack([tr, r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]], axis=-1)
    k = np.argmax(cand, axis=-1)
    for idx in range(4):
        m = k == idx
        if not np.any(m):
            continue
        rr = r[m]
        if idx == 0:
            s = np.sqrt(1.0 + tr[m]) * 2
            q[m] = np.stack([0.25 * s, (rr[:, 2, 1] - rr[:, 1, 2]) / s,
                             (rr[:, 0, 2] - rr[:, 2, 0]) / s, (rr[:, 1, 0] - rr[:, 0, 1]) / s], -1)
        else:
            i = idx - 1
            j, l = (i + 1) % 3, (i + 2) % 3
            s = np.sqrt(1.0 + rr[:, i, i] - rr[:, j, j] - rr[:, l, l]) * 2
            comp = np.empty((rr.shape[0], 4))
            comp[:, 0] = (rr[:, l, j] - rr[:, j, l]) / s
            comp[:, 1 + i] = 0.25 * s
            comp[:, 1 + j] = (rr[:, j, i] + rr[:, i, j]) / s
            comp[:, 1 + l] = (rr[:, l, i] + rr[:, i, l]) / s
            q[m] = comp
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)
    return q


def wxyz_to_rot(q: Array) -> Array:
    """Rotation matrices (..., 3, 3) of quaternions ``wxyz`` (..., 4) (normalised first)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def rotation_angle(r: Array) -> Array:
    """Angle [rad] of rotation matrices (..., 3, 3)."""
    c = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def kabsch(p_a: Array, p_b: Array, weights: Array | None = None) -> Array:
    """Rigid ``T_a_b`` (4, 4) minimising Σ w |p_a − T_a_b p_b|² over point pairs (K, 3)."""
    p_a = np.asarray(p_a, dtype=float)
    p_b = np.asarray(p_b, dtype=float)
    if p_a.shape != p_b.shape or p_a.ndim != 2 or p_a.shape[1] != 3 or p_a.shape[0] < 3:
        raise ValueError(f"kabsch needs two (K>=3, 3) point sets of one shape, got {p_a.shape} and {p_b.shape}")
    w = np.ones(len(p_a)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    ca = w @ p_a
    cb = w @ p_b
    h = ((p_b - cb) * w[:, None]).T @ (p_a - ca)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return make_T(r, ca - r @ cb)
