"""The chain as a tape: a sequence of elementary factors whose values are linear in the parameters.

For N poses the model's chain (tracker → world → base → joints → flange → targets) is recorded once as K
elementary factors, each one of

- ``CONST``: ``p += R · const_t``; ``R = R · const_R`` (a fixed placement),
- ``ROT``:   ``R = R · Rot(axis, v)`` (a rotation about a unit axis of the moving frame),
- ``TRANS``: ``p += (R · axis) · v`` (a translation along it),

with the value of factor ``k`` at pose ``n`` linear in the full parameter vector ``x`` [SI]::

    v[k, n] = base[k, n] + Σ_{t ∈ ptr[k]:ptr[k+1]} basis[t, n] · x[param[t]]

The points at the end are ``p_frame = R · (local[m] + δ[m]) + p`` with ``δ[local_point[l], local_axis[l]] +=
x[local_param[l]]`` (offsets of the targets), the TCP orientation ``R · R_tool``.

Because the values are linear in ``x``, the tape of a set of poses does not change while a solver moves the
parameters: it is built once (Python, by the effects) and evaluated many times (one compiled kernel). The
Jacobian is exact: a factor moves the points by a twist (ω, v) in the root frame — a rotation about the world
axis ``a`` through ``o`` is ``(a, o × a)``, a translation along ``a`` is ``(0, a)`` — so a parameter's twist is
``Σ_t basis[t] · twist(op(t))`` and its column at a point ``P`` is ``ω × P + v`` (rotation column ``ω``).

Two evaluators share these semantics: :func:`evaluate_numpy` (the reference, batched over poses) and a numba
kernel (the default when numba is importable; ``COCKPIT_NUMBA=0`` turns it off). A test proves them equal.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .transforms import Array

CONST, ROT, TRANS = 0, 1, 2


@dataclass(frozen=True)
class Tape:
    """The recorded chain of N poses (see the module docstring for the semantics)."""

    kind: np.ndarray
    """(K,) int8: CONST, ROT or TRANS."""
    axis: Array
    """(K, 3) unit axis in the moving frame (ROT, TRANS)."""
    const_R: Array
    """(K, 3, 3) rotation of a CONST factor (identity elsewhere)."""
    const_t: Array
    """(K, 3) translation of a CONST factor [m] (zero elsewhere)."""
    base: Array
    """(K, N) the part of each value no parameter carries (e.g. the joint angle θ) [rad | m]."""
    ptr: np.ndarray
    """(K + 1,) int64: factor k's terms are ``ptr[k]:ptr[k+1]``."""
    param: np.ndarray
    """(T,) int64: index of each term's parameter in the full parameter vector."""
    basis: Array
    """(T, N) ∂value/∂parameter of each term."""
    local: Array
    """(M, 3) points in the last frame: the targets, then the TCP [m]."""
    local_param: np.ndarray
    """(L,) int64: parameters added to a coordinate of a local point."""
    local_point: np.ndarray
    """(L,) int64: which point."""
    local_axis: np.ndarray
    """(L,) int64: which coordinate (0, 1, 2)."""
    R_tool: Array
    """(3, 3) last frame → TCP rotation."""
    joint_op: np.ndarray
    """(dof,) int64: the motion factor of each joint (-1: none)."""
    joint_is_rot: np.ndarray
    """(dof,) bool: revolute (True) or prismatic."""
    names: list[str] = field(default_factory=list)
    """The M point names."""

    @property
    def n(self) -> int:
        """Number of poses N."""
        return int(self.base.shape[1])

    @property
    def n_ops(self) -> int:
        return int(len(self.kind))

    def validate(self, n_params: int) -> None:
        """Check shapes and indices against a parameter vector of length ``n_params`` (ValueError)."""
        K, N = self.base.shape
        T, L, M = len(self.param), len(self.local_param), len(self.local)
        checks = [
            (self.kind.shape == (K,), f"kind must have shape ({K},)"),
            (self.axis.shape == (K, 3), f"axis must have shape ({K}, 3)"),
            (self.const_R.shape == (K, 3, 3), f"const_R must have shape ({K}, 3, 3)"),
            (self.const_t.shape == (K, 3), f"const_t must have shape ({K}, 3)"),
            (self.ptr.shape == (K + 1,) and self.ptr[0] == 0 and self.ptr[-1] == T
             and bool(np.all(np.diff(self.ptr) >= 0)), f"ptr must run from 0 to {T} without going back"),
            (self.basis.shape == (T, N), f"basis must have shape ({T}, {N})"),
            (self.local.shape == (M, 3), "local must have shape (M, 3)"),
            (self.local_point.shape == (L,) and self.local_axis.shape == (L,), "local_* must have one shape"),
            (not L or (self.local_point.min() >= 0 and self.local_point.max() < M
                       and self.local_axis.min() >= 0 and self.local_axis.max() < 3), "local index out of range"),
            (not T or (self.param.min() >= 0 and self.param.max() < n_params), "param index out of range"),
            (not L or (self.local_param.min() >= 0 and self.local_param.max() < n_params),
             "local_param index out of range"),
            (self.joint_op.shape == self.joint_is_rot.shape, "joint_op and joint_is_rot must have one shape"),
            (bool(np.all(self.joint_op < K)), "joint_op index out of range"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(f"invalid tape: {msg}")


class TapeBuilder:
    """Records factors for N poses; :meth:`finish` returns the :class:`Tape`.

    ``terms`` are ``(parameter index, basis)`` pairs, the basis a scalar or an (N,) array.
    """

    def __init__(self, n: int):
        self.n = n
        self._kind: list[int] = []
        self._axis: list[Array] = []
        self._R: list[Array] = []
        self._t: list[Array] = []
        self._base: list[Array] = []
        self._ptr = [0]
        self._param: list[int] = []
        self._basis: list[Array] = []

    def const(self, R: Array | None = None, t: Array | None = None) -> None:
        """A fixed placement: ``p += R_cur · t`` then ``R_cur = R_cur · R``."""
        self._push(CONST, np.zeros(3), np.eye(3) if R is None else np.asarray(R, float),
                   np.zeros(3) if t is None else np.asarray(t, float), 0.0, [])

    def rot(self, axis: Array, base: Array | float = 0.0, terms: Sequence[tuple[int, Array | float]] = ()) -> int:
        """A rotation about ``axis`` (moving frame) by ``base + Σ basis · x[param]``; returns its index."""
        return self._push(ROT, np.asarray(axis, float), np.eye(3), np.zeros(3), base, list(terms))

    def trans(self, axis: Array, base: Array | float = 0.0, terms: Sequence[tuple[int, Array | float]] = ()) -> int:
        """A translation along ``axis`` (moving frame) by ``base + Σ basis · x[param]``; returns its index."""
        return self._push(TRANS, np.asarray(axis, float), np.eye(3), np.zeros(3), base, list(terms))

    def _push(self, kind: int, axis: Array, R: Array, t: Array, base: Array | float,
              terms: Sequence[tuple[int, Array | float]]) -> int:
        n = self.n
        self._kind.append(kind)
        self._axis.append(axis)
        self._R.append(R)
        self._t.append(t)
        self._base.append(np.broadcast_to(np.asarray(base, float), (n,)))
        for i, b in terms:
            self._param.append(int(i))
            self._basis.append(np.broadcast_to(np.asarray(b, float), (n,)))
        self._ptr.append(len(self._param))
        return len(self._kind) - 1

    def finish(self, local: Array, local_terms: list[tuple[int, int, int]], R_tool: Array,
               joint_op: list[int], joint_is_rot: list[bool], names: list[str]) -> Tape:
        """The tape; ``local_terms`` are (parameter index, point, coordinate) triples."""
        n = self.n
        lt = np.array(local_terms, dtype=np.int64).reshape(-1, 3)
        return Tape(
            kind=np.array(self._kind, dtype=np.int8), axis=np.array(self._axis, float).reshape(-1, 3),
            const_R=np.array(self._R, float).reshape(-1, 3, 3), const_t=np.array(self._t, float).reshape(-1, 3),
            base=np.array(self._base, float).reshape(-1, n), ptr=np.array(self._ptr, dtype=np.int64),
            param=np.array(self._param, dtype=np.int64), basis=np.array(self._basis, float).reshape(-1, n),
            local=np.asarray(local, float).reshape(-1, 3), local_param=lt[:, 0].copy(),
            local_point=lt[:, 1].copy(), local_axis=lt[:, 2].copy(), R_tool=np.asarray(R_tool, float),
            joint_op=np.array(joint_op, dtype=np.int64), joint_is_rot=np.array(joint_is_rot, dtype=bool),
            names=list(names))


class Evaluation(NamedTuple):
    """What a tape gives for a parameter vector."""

    points: Array
    """(N, M, 3) [m] in the root frame."""
    R_tcp: Array
    """(N, 3, 3)."""
    J: Array | None
    """(N, M, 3, A) ∂points/∂(active parameters), or None."""
    J_rot: Array | None
    """(N, 3, A) TCP rotation Jacobian (root-axis angular velocity), or None."""
    Jq: Array | None
    """(N, 6, dof) TCP joint Jacobian (linear; angular) from the joint axes, or None."""


def _columns(n_params: int, active: np.ndarray | None, jacobian: bool) -> tuple[np.ndarray, int]:
    """Jacobian column of each parameter (-1: not active) and the number of columns."""
    col = np.full(n_params, -1, dtype=np.int64)
    if not jacobian:
        return col, 0
    act = np.ones(n_params, bool) if active is None else np.asarray(active, bool)
    if act.shape != (n_params,):
        raise ValueError(f"active must have shape ({n_params},), got {act.shape}")
    col[act] = np.arange(int(act.sum()))
    return col, int(act.sum())


def _local_points(tape: Tape, x: Array) -> Array:
    loc = tape.local.copy()
    if len(tape.local_param):
        np.add.at(loc, (tape.local_point, tape.local_axis), x[tape.local_param])
    return loc


def _rodrigues(axis: Array, v: Array) -> Array:
    """(N, 3, 3) rotations about a unit axis by angles v (N,)."""
    x, y, z = axis
    c, s = np.cos(v), np.sin(v)
    C = 1.0 - c
    return np.stack([
        np.stack([c + x * x * C, x * y * C - z * s, x * z * C + y * s], -1),
        np.stack([y * x * C + z * s, c + y * y * C, y * z * C - x * s], -1),
        np.stack([z * x * C - y * s, z * y * C + x * s, c + z * z * C], -1)], -2)


def evaluate_numpy(tape: Tape, x: Array, active: np.ndarray | None = None, *, jacobian: bool = False,
                   joint_jacobian: bool = False) -> Evaluation:
    """The reference evaluator (numpy, batched over poses)."""
    x = np.asarray(x, float)
    col, n_act = _columns(len(x), active, jacobian)
    N, K = tape.n, tape.n_ops
    counts = np.diff(tape.ptr)
    values = tape.base.copy()
    if len(tape.param):
        np.add.at(values, np.repeat(np.arange(K), counts), tape.basis * x[tape.param][:, None])
    R = np.broadcast_to(np.eye(3), (N, 3, 3)).copy()
    p = np.zeros((N, 3))
    Xi = np.zeros((N, n_act, 6))
    joint_at = {int(k): j for j, k in enumerate(tape.joint_op) if k >= 0}
    JA = np.zeros((len(tape.joint_op), N, 3))
    JO = np.zeros((len(tape.joint_op), N, 3))
    for k in range(K):
        kind = tape.kind[k]
        if kind == CONST:
            p = p + R @ tape.const_t[k]
            R = R @ tape.const_R[k]
            continue
        a = R @ tape.axis[k]
        if k in joint_at:
            JA[joint_at[k]], JO[joint_at[k]] = a, p
        if n_act and counts[k]:
            S = np.concatenate([a, np.cross(p, a)], -1) if kind == ROT else np.concatenate([np.zeros_like(a), a], -1)
            for t in range(tape.ptr[k], tape.ptr[k + 1]):
                c = col[tape.param[t]]
                if c >= 0:
                    Xi[:, c] += tape.basis[t][:, None] * S
        if kind == TRANS:
            p = p + a * values[k][:, None]
        else:
            R = R @ _rodrigues(tape.axis[k], values[k])
    loc = _local_points(tape, x)
    pts = np.einsum("nij,mj->nmi", R, loc) + p[:, None, :]
    R_tcp = R @ tape.R_tool
    Jq = None
    if joint_jacobian:
        Jq = np.zeros((N, 6, len(tape.joint_op)))
        tcp = pts[:, -1]
        for j in range(len(tape.joint_op)):
            if tape.joint_op[j] < 0:
                continue
            if tape.joint_is_rot[j]:
                Jq[:, :3, j] = np.cross(JA[j], tcp - JO[j])
                Jq[:, 3:, j] = JA[j]
            else:
                Jq[:, :3, j] = JA[j]
    if not jacobian:
        return Evaluation(pts, R_tcp, None, None, Jq)
    w, v = Xi[:, None, :, :3], Xi[:, None, :, 3:]  # (N, 1, A, 3)
    P = pts[:, :, None, :]  # (N, M, 1, 3)
    J = np.swapaxes(np.cross(w, P) + v, -1, -2)  # (N, M, 3, A)
    J = np.ascontiguousarray(J)
    for l_ in range(len(tape.local_param)):
        c = col[tape.local_param[l_]]
        if c >= 0:
            J[:, tape.local_point[l_], :, c] += R[:, :, tape.local_axis[l_]]
    return Evaluation(pts, R_tcp, J, np.ascontiguousarray(np.swapaxes(Xi[:, :, :3], 1, 2)), Jq)


# ---------------------------------------------------------------------------------------------- numba kernel
_KERNEL = None
_KERNEL_FAILED = False


def _build_kernel():  # pragma: no cover - compiled; exercised through evaluate()
    """The compiled kernel (:mod:`kinematics.tape_kernel`), imported on first use."""
    from . import tape_kernel

    return tape_kernel.kernel


_THREADS = [1]


def kernel_threads() -> int:
    """How many of numba's threads the pose-parallel kernels (frozen tape, its Newton, gravity load, closed-form
    IK, the observed rows' Jacobian) split a batch over (:func:`parallel_kernels`; default 1: the product runs
    one thread per process, see :mod:`kinematics.threads`)."""
    return _THREADS[0]


@contextlib.contextmanager
def parallel_kernels(threads: int) -> Iterator[None]:
    """Within the block, those kernels split batches of poses over ``threads`` of numba's threads (the same
    results: each pose is computed alone)."""
    import numba

    old = _THREADS[0]
    _THREADS[0] = max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]
    try:
        yield
    finally:
        _THREADS[0] = old


def chunks_for(n: int) -> int:
    """How many chunks a batch of ``n`` poses is split into (1: the serial kernel)."""
    return kernel_threads() if n >= 64 * kernel_threads() else 1


def numba_enabled() -> bool:
    """Whether :func:`evaluate` runs the compiled kernel (numba importable, ``COCKPIT_NUMBA`` not ``0``)."""
    global _KERNEL, _KERNEL_FAILED
    if os.environ.get("COCKPIT_NUMBA", "1") == "0" or _KERNEL_FAILED:
        return False
    if _KERNEL is None:
        try:
            _KERNEL = _build_kernel()
        except ImportError:
            _KERNEL_FAILED = True
            return False
    return True


def evaluate_numba(tape: Tape, x: Array, active: np.ndarray | None = None, *, jacobian: bool = False,
                   joint_jacobian: bool = False) -> Evaluation:
    """The compiled evaluator (same semantics as :func:`evaluate_numpy`)."""
    if not numba_enabled():
        raise RuntimeError("numba is not available (or COCKPIT_NUMBA=0)")
    x = np.ascontiguousarray(x, dtype=float)
    col, n_act = _columns(len(x), active, jacobian)
    assert _KERNEL is not None
    pts, R_tcp, J, Jr, Jq = _KERNEL(
        tape.kind, tape.axis, tape.const_R, tape.const_t, tape.base, tape.ptr, tape.param, tape.basis, col, n_act,
        _local_points(tape, x), tape.local_param, tape.local_point, tape.local_axis, tape.R_tool, tape.joint_op,
        tape.joint_is_rot, x, jacobian, joint_jacobian)
    return Evaluation(pts, R_tcp, J if jacobian else None, Jr if jacobian else None, Jq if joint_jacobian else None)


class Rows(NamedTuple):
    """What a tape gives at observed points: :func:`evaluate_rows`."""

    points: Array
    """(N, M, 3) [m] in the root frame."""
    J: Array
    """(3·K, A): row 3k + i is ∂(coordinate i of observation k)/∂(active parameters)."""


def _observation_index(n: int, obs_pose: np.ndarray, obs_target: np.ndarray) -> tuple[np.ndarray, ...]:
    """Observations grouped by pose: (N + 1,) pointers, their targets and their row numbers."""
    order = np.argsort(obs_pose, kind="stable")
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(obs_pose, minlength=n), out=ptr[1:])
    return ptr, np.ascontiguousarray(obs_target[order], dtype=np.int64), order.astype(np.int64)


def evaluate_rows(tape: Tape, x: Array, active: np.ndarray | None, obs_pose: np.ndarray,
                  obs_target: np.ndarray) -> Rows:
    """The points and the parameter Jacobian at observation k = (pose ``obs_pose[k]``, point ``obs_target[k]``)
    only, stacked as the residuals are (3k + x/y/z): what a solver needs, without the (N, M, 3, A) array.
    The same values as ``evaluate(..., jacobian=True).J[obs_pose, obs_target]`` (a test proves it)."""
    obs_pose, obs_target = np.asarray(obs_pose, dtype=np.int64), np.asarray(obs_target, dtype=np.int64)
    if not numba_enabled():
        ev = evaluate_numpy(tape, x, active, jacobian=True)
        assert ev.J is not None
        return Rows(ev.points, ev.J[obs_pose, obs_target].reshape(3 * len(obs_pose), ev.J.shape[-1]))  # (K = 0 too)
    x = np.ascontiguousarray(x, dtype=float)
    col, n_act = _columns(len(x), active, True)
    from . import tape_kernel as tk

    obs_ptr, targets, rows = _observation_index(tape.n, obs_pose, obs_target)
    args = (tape.kind, tape.axis, tape.const_R, tape.const_t, tape.base, tape.ptr, tape.param, tape.basis, col, n_act,
            _local_points(tape, x), tape.local_param, tape.local_point, tape.local_axis, tape.R_tool, x, obs_ptr,
            targets, rows)
    c = chunks_for(tape.n)
    pts, _, J = tk.kernel_rows(*args) if c == 1 else tk.kernel_rows_parallel(*args, c)
    return Rows(pts, J)


def evaluate(tape: Tape, x: Array, active: np.ndarray | None = None, *, jacobian: bool = False,
             joint_jacobian: bool = False) -> Evaluation:
    """Points, TCP orientation and (optionally) the parameter and joint Jacobians of a tape at ``x`` [SI].

    ``active``: (P,) mask of the parameters that get Jacobian columns (default: all), in their order.
    """
    if numba_enabled():
        return evaluate_numba(tape, x, active, jacobian=jacobian, joint_jacobian=joint_jacobian)
    return evaluate_numpy(tape, x, active, jacobian=jacobian, joint_jacobian=joint_jacobian)


# ---------------------------------------------------------------------------------------------- frozen tape
class Frozen(NamedTuple):
    """A tape evaluated at its own poses ``q0`` and collapsed, per pose, into rigid segments between the joints'
    motion factors: ``T_tcp = S_0 · M_1(v_1) · S_1 ⋯ M_m(v_m) · S_m``, ``M_s`` the motion factor of joint
    ``joint[s]`` (a rotation about / translation along ``axis[s]`` of the moving frame).

    Evaluated at joint values ``q`` it moves each motion value by ``q − q0`` and keeps every other factor's
    value (the part of the calibrated chain that depends on the pose besides the joint motion — encoder
    harmonics, gravity load — stays as at ``q0``). At ``q0`` it is the tape's exact evaluation; near ``q0`` it
    differs by the slow pose dependence of those factors, so an inverse kinematics iterates on it and rebuilds
    the tape at the result (:func:`kinematics.compensate.solve_ik`). Compiled (numba) only.
    """

    SR: Array
    """(N, m + 1, 3, 3) segment rotations."""
    St: Array
    """(N, m + 1, 3) segment translations [m]."""
    v0: Array
    """(N, m) motion values at q0 [rad | m]."""
    q0: Array
    """(N, dof) the joint values it was frozen at."""
    kind: np.ndarray
    """(m,) ROT or TRANS."""
    axis: Array
    """(m, 3)"""
    joint: np.ndarray
    """(m,) int64: the joint of each motion factor."""
    dSR: Array
    """(N, d, m + 1, 3, 3) first-order change of the segments along the joints ``djoint`` (d = 0: frozen)."""
    dSt: Array
    """(N, d, m + 1, 3)"""
    dv: Array
    """(N, d, m) first-order change of the motion values beside the joint's own motion."""
    djoint: np.ndarray
    """(d,) int64"""

    def tcp(self, q: Array) -> tuple[Array, Array, Array]:
        """TCP position (N, 3), orientation (N, 3, 3) and joint Jacobian (N, 6, dof) (linear; angular; exact
        for the frozen chain, without the first-order terms) at joint values ``q`` (N, dof)."""
        from .tape_kernel import frozen_batch

        q = np.ascontiguousarray(q, dtype=float)
        return frozen_batch(self.SR, self.St, self.v0, self.dSR, self.dSt, self.dv, self.djoint, q, self.q0,
                            self.kind, self.axis, self.joint, q.shape[1])


def freeze(tape: Tape, x: Array, q0: Array) -> Frozen:
    """The :class:`Frozen` form of ``tape`` (built for joint values ``q0`` (N, dof)) at parameter values ``x``."""
    if not numba_enabled():
        raise RuntimeError("the frozen tape needs numba (COCKPIT_NUMBA=0 or numba missing)")
    from . import tape_kernel as tk

    x = np.ascontiguousarray(x, dtype=float)
    joints = np.flatnonzero(tape.joint_op >= 0)
    ops = tape.joint_op[joints]
    order = np.argsort(ops)
    joints, ops = joints[order], ops[order]
    seg_of = np.full(tape.n_ops, -1, dtype=np.int64)
    seg_of[ops] = np.arange(len(ops))
    loc = _local_points(tape, x)
    args = (tape.kind, tape.axis, tape.const_R, tape.const_t, tape.base, tape.ptr, tape.param, tape.basis, x, seg_of,
            len(ops), np.ascontiguousarray(loc[-1]), tape.R_tool)
    c = chunks_for(tape.n)
    SR, St, v0 = tk.freeze(*args) if c == 1 else tk.freeze_parallel(*args, c)
    n, m = len(q0), len(ops)
    return Frozen(SR, St, v0, np.ascontiguousarray(q0, dtype=float), tape.kind[ops].astype(np.int64),
                  np.ascontiguousarray(tape.axis[ops]), joints.astype(np.int64), np.zeros((n, 0, m + 1, 3, 3)),
                  np.zeros((n, 0, m + 1, 3)), np.zeros((n, 0, m)), np.zeros(0, dtype=np.int64))


def freeze_linear(tape: Tape, x: Array, q0: Array, joints: np.ndarray, h: float) -> Frozen:
    """The :class:`Frozen` form at ``q0`` (N, dof) with the first-order pose dependence of every factor along
    ``joints`` (d,), from ``tape`` built for the N (d + 1) poses ``q0``, then ``q0 + h e_j`` for each joint j
    (forward differences): exact at ``q0`` and within O(δq²) beside it."""
    n, d = len(q0), len(joints)
    q_all = np.concatenate([q0] + [q0 + h * np.eye(q0.shape[1])[j] for j in joints])
    f = freeze(tape, x, q_all)
    SR, St, v0 = (a.reshape((d + 1, n) + a.shape[1:]) for a in (f.SR, f.St, f.v0))
    own = (f.joint[None, :] == np.asarray(joints)[:, None]).astype(float)  # (d, m): a joint's own motion

    def along(a: Array, own: Array | float = 0.0) -> Array:  # (d + 1, N, …) → (N, d, …)
        return np.ascontiguousarray(np.moveaxis((a[1:] - a[0]) / h - own, 0, 1))
    return f._replace(SR=SR[0], St=St[0], v0=v0[0], q0=np.ascontiguousarray(q0, dtype=float), dSR=along(SR),
                      dSt=along(St), dv=along(v0, own[:, None, :]), djoint=np.asarray(joints, dtype=np.int64))
