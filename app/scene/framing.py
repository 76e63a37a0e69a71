"""Where the camera looks: the pose shown first, the box the robot mostly occupies, a camera that fills the view
with it; the edges of a box and rotations with a given x or z axis (for the rail, the effector, the volume)."""

from __future__ import annotations

import numpy as np

from kinematics.gravity import nominal_chain
from kinematics.model import FlexibleModel
from kinematics.robot import Robot
from kinematics.transforms import Array


def home_pose(robot: Robot) -> Array:
    """The pose shown first [rad, m]: zero where the limits allow it, a rail in its middle."""
    lo, hi = robot.lower, robot.upper
    q = np.clip(np.zeros(robot.dof), lo, hi)
    for k, j in enumerate(robot.joints):
        if j.kind == "prismatic" and np.isfinite(lo[k] + hi[k]):
            q[k] = 0.5 * (lo[k] + hi[k])
    return q


def framing_box(robot: Robot, n: int = 256, seed: int = 0, coverage: float = 0.9) -> tuple[Array, Array]:
    """(lo, hi) [m] of the space the robot mostly occupies: its base, first joint and targets at home, and the central
    ``coverage`` (per axis) of its other joint origins and TCP over ``n`` poses drawn within the joint limits
    (a revolute range capped at ±180°)."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.lower.copy(), robot.upper.copy()
    rev = np.array([j.kind == "revolute" for j in robot.joints])
    lo[rev], hi[rev] = np.maximum(lo[rev], -np.pi), np.minimum(hi[rev], np.pi)
    q = lo + (hi - lo) * rng.random((n, robot.dof))
    ch = nominal_chain(robot, q)
    tcp = ch.p[:, -1] + np.einsum("nij,j->ni", ch.R[:, -1], robot.T_flange_tcp[:3, 3])
    reach = np.vstack([ch.p[:, 1:].reshape(-1, 3), tcp])
    home = FlexibleModel(robot, []).predict(home_pose(robot)[None], frame="world").points[0]
    fixed = np.vstack([robot.T_world_base[:3, 3][None], ch.p[:, 0], home])  # base, first joint (a rail), home
    lo = np.minimum(np.percentile(reach, 100 * (1 - coverage) / 2, axis=0), fixed.min(axis=0))
    hi = np.maximum(np.percentile(reach, 100 * (1 + coverage) / 2, axis=0), fixed.max(axis=0))
    return lo, hi


def camera_basis(direction: Array) -> tuple[Array, Array, Array]:
    """(back, right, up) unit vectors of a camera looking along ``-direction`` with world +z up."""
    b = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    r = np.cross(np.array([0.0, 0.0, 1.0]), b)
    r = r / np.linalg.norm(r) if np.linalg.norm(r) > 1e-9 else np.array([1.0, 0.0, 0.0])
    return b, r, np.cross(b, r)


def camera_for_box(lo: Array, hi: Array, fov: float = np.radians(75.0), aspect: float = 1.3,
                   direction: tuple[float, float, float] = (1.0, -1.1, 0.75), margin: float = 1.08
                   ) -> tuple[Array, Array]:
    """(camera position, look-at point) [m]: looking along ``-direction`` at the box centre, as close as it can be
    with every corner of the box inside a view of vertical field of view ``fov`` [rad] and width/height
    ``aspect`` (``margin`` to spare)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    c = 0.5 * (lo + hi)
    b, r, u = camera_basis(np.asarray(direction, dtype=float))
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - c
    tv = np.tan(0.5 * fov)
    need = corners @ b + np.maximum(np.abs(corners @ u) / tv, np.abs(corners @ r) / (tv * aspect))
    d = max(float(need.max()) * margin, 0.5)
    return c + b * d, c


def box_edges(lo: Array, hi: Array) -> Array:
    """The 12 edges (12, 2, 3) of an axis-aligned box."""
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return np.array([[c[i], c[j]] for i, j in pairs])


def frame_x(a: Array) -> Array:
    """A rotation whose x axis is the unit vector ``a``."""
    return frame_z(a)[:, [2, 0, 1]]


def frame_z(a: Array) -> Array:
    """A rotation whose z axis is the unit vector ``a``."""
    a = np.asarray(a, dtype=float) / np.linalg.norm(a)
    t = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(t, a)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(a, x), a], axis=1)
