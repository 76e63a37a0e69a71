"""Pose sets for a calibration: poses whose TCP lies in a working volume, SMRs facing the tracker.

Random: TCP positions uniform in the volume; the tool's x axis points at the tracker (the nominal direction)
turned by a random rotation of at most ``orientation`` (uniform in the ball of rotation vectors); the rail (a
prismatic first joint along world x) sits near the TCP's x with a random offset inside ``rail`` so the rail's
own errors are exercised; the pose is reached by nominal IK, must be inside the joint limits, away from
singular configurations, and show at least two targets to the tracker (targets it cannot see are not counted).

Optimal: the same from a candidate pool five times larger, then a greedy D-optimal choice on the
identification Jacobian of a model spec (each step adds the pose that most increases log det(JᵀJ), by the
matrix determinant lemma), reporting the condition number; the chosen poses are ordered by nearest neighbour
and 2-opt on the joint-move time to cut collection time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

from .compensate import nominal_ik
from .identifiability import analyse
from .model import FlexibleModel
from .robot import Robot
from .simulate import visible
from .spec import parse_spec
from .transforms import Array, make_T, rot_axis

SETTLE_S = 5.0
READ_S = 8.0
SPEED_FRACTION = 0.5


@dataclass
class PoseSet:
    q: Array
    """(N, dof) [rad, m]."""
    visible: np.ndarray
    """(N, M) targets facing the tracker."""
    collection_time_s: float
    condition_number: float | None = None
    log_det: float | None = None
    method: str = "random"
    repeat_of: np.ndarray | None = None
    """(N,) for a revisit the index of the pose it repeats, else -1 (None: no repeats)."""


def add_repeats(robot: Robot, ps: PoseSet, configs: int = 3, visits: int = 3) -> PoseSet:
    """The pose set with ``configs`` of its poses visited ``visits`` times in all (ISO 9283 repeatability).

    The configurations are spread over joint space (farthest-point choice, joints scaled by their ranges); their
    revisits are spread evenly over the collection, so the scatter of their readings measures the robot's
    repeatability over the session (and its drift, if any), apart from the tracker's noise.
    """
    n = len(ps.q)
    if configs < 0 or visits < 1:
        raise ValueError("repeats: the number of configurations must be ≥ 0 and of visits ≥ 1")
    configs = min(configs, n)
    if configs == 0 or visits == 1:
        return ps
    span = np.array([max(j.upper - j.lower, 1e-9) for j in robot.joints])
    z = ps.q / span
    chosen = [int(np.argmin(np.abs(z - z.mean(axis=0)).sum(axis=1)))]
    dist = np.abs(z - z[chosen[0]]).max(axis=1)
    while len(chosen) < configs:
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.abs(z - z[chosen[-1]]).max(axis=1))
    # slot of each revisit: the configuration's visits evenly over the collection, counted from its own place
    # (round the end: a visit may come before the pose's own place, which then is a revisit — the first visit in
    # time carries the plain id). Fixed slots for the revisits put 1 configuration in 10 twice in a row.
    inserts: list[tuple[float, int]] = []
    for i in chosen:
        for v in range(1, visits):
            inserts.append(((i + v * n / visits) % n, i))
    order: list[int] = []
    slots = sorted(inserts)
    k = 0
    for pos in range(n + 1):
        while k < len(slots) and slots[k][0] <= pos:
            order.append(slots[k][1])
            k += 1
        if pos < n:
            order.append(pos)
    idx = np.array(order)
    first: dict[int, int] = {}  # configuration (its index in ps) → its first visit in the new order
    for p, i in enumerate(order):
        first.setdefault(i, p)
    repeat_of = np.array([-1 if first[i] == p else first[i] for p, i in enumerate(order)])
    q, vis = ps.q[idx], ps.visible[idx]
    return PoseSet(q, vis, collection_time(robot, q, vis.sum(axis=1)), ps.condition_number, ps.log_det, ps.method,
                   repeat_of)


def pose_ids(ps: PoseSet) -> list[str]:
    """Pose ids: 1, 2, … over the distinct poses in order; a revisit is named after its pose (``7r1``, ``7r2``)."""
    rep = ps.repeat_of if ps.repeat_of is not None else np.full(len(ps.q), -1)
    number = {int(k): i + 1 for i, k in enumerate(np.flatnonzero(rep < 0))}
    visits: dict[int, int] = {}
    out = []
    for k, r in enumerate(rep):
        if r < 0:
            out.append(str(number[k]))
        else:
            visits[int(r)] = visits.get(int(r), 0) + 1
            out.append(f"{number[int(r)]}r{visits[int(r)]}")
    return out


def move_time(robot: Robot, qa: Array, qb: Array) -> Array:
    """Joint-move time [s] between configurations (…, dof) at half the speed limits (synchronous axes)."""
    v = np.array([j.velocity for j in robot.joints]) * SPEED_FRACTION
    return np.max(np.abs(qb - qa) / v, axis=-1) + 2.0


def collection_time(robot: Robot, q: Array, n_visible: Array) -> float:
    """Estimated time [s] to measure the poses in order: moves, settling, one reading per visible target."""
    if len(q) == 0:
        return 0.0
    moves = move_time(robot, q[:-1], q[1:]).sum() if len(q) > 1 else 0.0
    return float(moves + len(q) * SETTLE_S + READ_S * np.sum(n_visible))


def _random_rotations(rng: np.random.Generator, n: int, max_angle: float) -> Array:
    """Rotations (n, 3, 3) with rotation vectors uniform in the ball of radius ``max_angle`` [rad]."""
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    ang = max_angle * rng.random(n) ** (1 / 3)
    out = np.empty((n, 3, 3))
    for i in range(n):
        out[i] = rot_axis(v[i], np.array(ang[i]))
    return out


def _facing(p: Array, target: Array) -> Array:
    """Rotations (n, 3, 3) whose x axis points from ``p`` to ``target`` with z as close to world up as possible."""
    x = target[None, :] - p
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    up = np.array([0.0, 0.0, 1.0])
    z = up - (x @ up)[:, None] * x
    bad = np.linalg.norm(z, axis=1) < 1e-6
    z[bad] = np.array([1.0, 0.0, 0.0])
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def _conditioning(robot: Robot, model: FlexibleModel, q: Array) -> Array:
    """Smallest singular value of the revolute joints' TCP Jacobian [m/rad, rad/rad] (distance from singularity)."""
    Jq = model.predict(q, frame="world", joint_jacobian=True).Jq
    assert Jq is not None
    free = [k for k, j in enumerate(robot.joints) if j.kind == "revolute"]
    s = np.linalg.svd(Jq[:, :, free], compute_uv=False)
    return np.asarray(s[:, -1], dtype=float)


def random_pose_set(robot: Robot, volume: Array, count: int, orientation: float, rng: np.random.Generator,
                    rail: tuple[float, float] | None = None, T_world_tracker: Array | None = None,
                    max_rounds: int = 30) -> PoseSet:
    """``count`` valid poses (see the module docstring); ``volume`` (6,) [m] world x0 y0 z0 x1 y1 z1."""
    lo, hi = np.minimum(volume[:3], volume[3:]), np.maximum(volume[:3], volume[3:])
    T_wt = robot.T_world_tracker if T_world_tracker is None else T_world_tracker
    nominal = FlexibleModel(robot, [])
    pris = [k for k, j in enumerate(robot.joints) if j.kind == "prismatic"]
    hold = [robot.joints[k].name for k in pris]
    got_q: list[Array] = []
    got_vis: list[np.ndarray] = []
    total = 0
    for rnd in range(max_rounds):
        if rnd >= 3 and total == 0:
            break  # three rounds without one valid pose: the volume is out of reach, say so now
        m = max(2 * (count - total), 50)
        p = lo + (hi - lo) * rng.random((m, 3))
        R = _facing(p, T_wt[:3, 3]) @ _random_rotations(rng, m, orientation)
        # The TCP frame's x is the tool axis; the flange follows.
        R_tcp = R
        T = make_T(R_tcp, p)
        q_seed = np.zeros((m, robot.dof))
        for k in pris:
            j = robot.joints[k]
            a, b = (j.lower, j.upper) if rail is None or k != 0 else rail
            if k == 0 and j.axis[0] == 1.0:
                val = p[:, 0] - robot.T_world_base[0, 3] + rng.uniform(-0.5, 0.5, m)
            else:
                val = rng.uniform(a, b, m)
            q_seed[:, k] = np.clip(val, a, b)
        ik = nominal_ik(robot, T, q_seed, hold, rng=rng, n_random=4)
        ok = ik.converged & ik.within_limits
        q = ik.q[ok]
        if not len(q):
            continue
        pred = nominal.predict(q, frame="world")
        R_wf = pred.R_tcp @ robot.T_flange_tcp[:3, :3].T
        vis = visible(robot, pred.points[:, :-1], R_wf, T_wt[:3, 3])
        keep = (vis.sum(axis=1) >= min(2, len(robot.targets))) & (_conditioning(robot, nominal, q) > 0.02)
        keep &= pred.points[:, -1, 2] > 0.1
        got_q.append(q[keep])
        got_vis.append(vis[keep])
        total += int(keep.sum())
        if total >= count:
            break
    if total < count:
        raise ValueError(f"only {total} of {count} poses of {robot.name} are reachable in that volume with their "
                         "targets facing the tracker: widen the volume, the orientation range or the rail range")
    q_all = np.concatenate(got_q)[:count]
    vis_all = np.concatenate(got_vis)[:count]
    return PoseSet(q_all, vis_all, collection_time(robot, q_all, vis_all.sum(axis=1)))


def identification_rows(model: FlexibleModel, q: Array, vis: np.ndarray) -> Array:
    """Per pose, the Jacobian rows (N, M·3, P) of its visible targets (rows of hidden targets are zero)."""
    pred = model.predict(q, frame="tracker", jacobian=True)
    assert pred.J is not None
    J = pred.J[:, :-1]  # targets only
    J = J * vis[:, :, None, None]
    return J.reshape(len(q), -1, J.shape[-1])


def d_optimal(rows: Array, count: int, ridge: float = 1e-9, progress: Callable[[float], None] | None = None
              ) -> tuple[np.ndarray, float]:
    """Greedy D-optimal choice of ``count`` poses from candidate rows (C, r, P); returns (indices, log det).
    ``progress(fraction)`` is called after each pose (it may raise to stop the choice)."""
    C, r, P = rows.shape
    scale = np.linalg.norm(rows.reshape(-1, P), axis=0)
    scale[scale == 0] = 1.0
    X = rows / scale
    M = ridge * C * np.eye(P)
    chosen: list[int] = []
    free = np.ones(C, dtype=bool)
    XT = np.ascontiguousarray(np.transpose(X, (2, 0, 1)).reshape(P, C * r))  # every candidate's Jᵢᵀ side by side
    for _ in range(count):
        L = np.linalg.cholesky(M)
        # K_i = L⁻¹ J_iᵀ for every candidate at once: one triangular solve of (P, C·r) (a general solve factored
        # L again for every candidate: 87 % of the time at 240 poses)
        K = np.ascontiguousarray(solve_triangular(L, XT, lower=True, check_finite=False).T).reshape(C, r, P)
        B = K @ np.swapaxes(K, 1, 2)  # (C, r, r)
        gain = np.linalg.slogdet(np.eye(r)[None] + B)[1]
        gain[~free] = -np.inf
        best = int(np.argmax(gain))
        chosen.append(best)
        free[best] = False
        M = M + X[best].T @ X[best]
        if progress is not None:
            progress(len(chosen) / count)
    return np.array(chosen), float(np.linalg.slogdet(M)[1])


def i_optimal(rows: Array, count: int, weight_rows: Array, ridge: float = 1e-6, start: int | None = None
              ) -> tuple[np.ndarray, float]:
    """Greedy I-optimal choice: each step adds the pose that most lowers the integrated prediction variance
    trace(M⁻¹ W), W = Σ JᵀJ over ``weight_rows`` (poses that stand for the working volume). Starts from the
    D-optimal set of ``start`` poses (a non-singular M). Returns (indices, final trace)."""
    C, r, P = rows.shape
    scale = np.linalg.norm(rows.reshape(-1, P), axis=0)
    scale[scale == 0] = 1.0
    X = rows / scale
    Wr = weight_rows.reshape(-1, P) / scale
    W = Wr.T @ Wr / len(weight_rows)
    n0 = start if start is not None else min(count, max(P // 2, 10))
    chosen = list(d_optimal(rows, n0)[0])
    free = np.ones(C, dtype=bool)
    free[chosen] = False
    M = ridge * np.eye(P) + sum(X[i].T @ X[i] for i in chosen)
    Minv = np.linalg.inv(M)
    for _ in range(count - n0):
        Y = X @ Minv  # (C, r, P)
        B = Y @ np.swapaxes(X, 1, 2)  # (C, r, r)
        YW = Y @ W @ np.swapaxes(Y, 1, 2)  # (C, r, r)
        gain = np.trace(np.linalg.solve(np.eye(r)[None] + B, YW), axis1=1, axis2=2)
        gain[~free] = -np.inf
        best = int(np.argmax(gain))
        chosen.append(best)
        free[best] = False
        yb = Y[best]
        Minv = Minv - yb.T @ np.linalg.solve(np.eye(r) + B[best], yb)
    return np.array(chosen), float(np.trace(Minv @ W))


def prediction_variance(rows: Array, weight_rows: Array) -> float:
    """trace(M⁻¹ W) of a design's rows (N, r, P) (M = Σ JᵀJ) over ``weight_rows`` (K, r, P) (W = their mean
    JᵀJ per non-zero row): the mean variance of a predicted coordinate over the weight poses, in units of the
    noise variance (linear theory; what I-optimal minimises)."""
    X = rows.reshape(-1, rows.shape[-1])
    H = weight_rows.reshape(-1, weight_rows.shape[-1])
    H = H[np.any(H != 0, axis=1)]
    M = X.T @ X
    return float(np.trace(np.linalg.solve(M + 1e-12 * np.trace(M) / len(M) * np.eye(len(M)), H.T @ H / len(H))))


def i_bound(rows: Array, count: float, weight_rows: Array, iterations: int = 2000) -> tuple[float, Array]:
    """The least :func:`prediction_variance` any design of ``count`` poses from the candidates ``rows`` (C, r, P)
    can have, over ``weight_rows``: the continuous relaxation (a weight ≥ 0 per candidate summing to ``count``;
    convex), solved by the multiplicative algorithm w ← w·√(dᵢ / mean d), dᵢ = tr(JᵢᵀJᵢ M⁻¹WM⁻¹). A whole-pose
    design cannot do better. → (the bound, the weights)."""
    C, r, P = rows.shape
    A = np.einsum("cri,crj->cij", rows, rows)
    H = weight_rows.reshape(-1, P)
    H = H[np.any(H != 0, axis=1)]
    W = H.T @ H / len(H)
    w = np.full(C, count / C)
    ridge = 1e-12 * np.trace(A.sum(axis=0)) / P * np.eye(P)
    for _ in range(iterations):
        Mi = np.linalg.inv(np.einsum("c,cij->ij", w, A) + ridge)
        d = np.einsum("cij,ji->c", A, Mi @ W @ Mi)
        w = w * np.sqrt(d / max(float(w @ d) / count, 1e-300))
        w *= count / w.sum()
    Mi = np.linalg.inv(np.einsum("c,cij->ij", w, A) + ridge)
    return float(np.trace(Mi @ W)), w


def condition_number(rows: Array) -> float:
    """Condition number of the column-normalised stacked Jacobian of a pose set."""
    J = rows.reshape(-1, rows.shape[-1])
    n = np.linalg.norm(J, axis=0)
    n[n == 0] = 1.0
    s = np.linalg.svd(J / n, compute_uv=False)
    return float(s[0] / max(s[-1], 1e-300))


def order_for_travel(robot: Robot, q: Array, passes: int = 4) -> np.ndarray:
    """Order of poses with short total move time: nearest neighbour from the first pose, then 2-opt."""
    n = len(q)
    if n < 3:
        return np.arange(n)
    D = move_time(robot, q[:, None, :], q[None, :, :])
    order = [0]
    left = set(range(1, n))
    while left:
        last = order[-1]
        nxt = min(left, key=lambda j: D[last, j])
        order.append(nxt)
        left.remove(nxt)
    o = np.array(order)
    for _ in range(passes):
        improved = False
        for i in range(1, n - 2):
            a, b = o[i - 1], o[i]
            c, d = o[i + 1:-1], o[i + 2:]
            delta = D[a, c] + D[b, d] - D[a, b] - D[c, d]
            if len(delta) and delta.min() < -1e-9:
                k = int(np.argmin(delta)) + i + 1
                o[i:k + 1] = o[i:k + 1][::-1]
                improved = True
        if not improved:
            break
    return o


def optimal_pose_set(robot: Robot, volume: Array, count: int, orientation: float, rng: np.random.Generator,
                     spec: str = "seed", rail: tuple[float, float] | None = None, pool_factor: int = 5,
                     criterion: str = "d", progress: Callable[[float], None] | None = None) -> PoseSet:
    """Optimal ``count`` poses from a random pool (criterion ``d``: D-optimal; ``i``: I-optimal, the prediction
    variance over the volume), ordered for travel time. ``progress(fraction)`` is called as the D-optimal choice
    goes (it may raise to stop it)."""
    pool = random_pose_set(robot, volume, pool_factor * count, orientation, rng, rail)
    model = FlexibleModel(robot, parse_spec(robot, spec))
    rows = identification_rows(model, pool.q, pool.visible)
    ident = analyse(rows.reshape(-1, rows.shape[-1]), model.registry.names)
    rows = rows[:, :, ident.keep]
    if criterion == "d":
        idx, _ = d_optimal(rows, count, progress=progress)
    elif criterion == "i":
        idx, _ = i_optimal(rows, count, rows)
    else:
        raise ValueError(f"criterion must be 'd' or 'i', got {criterion!r}")
    logdet = float(np.linalg.slogdet(np.einsum("cri,crj->ij", rows[idx], rows[idx]))[1])
    q, vis = pool.q[idx], pool.visible[idx]
    order = order_for_travel(robot, q)
    q, vis = q[order], vis[order]
    return PoseSet(q, vis, collection_time(robot, q, vis.sum(axis=1)), condition_number(rows[idx]), logdet,
                   "optimal")
