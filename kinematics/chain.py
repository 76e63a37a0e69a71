"""The chain builder: the effects of a model emit their elementary factors, stage by stage, into a tape.

For N poses it records (see :mod:`kinematics.tape`)::

    [tracker: T_nominal⁻¹ · tracker effects]  T_world_base
    per joint i:  t_i · placement effects · R_i · geometry effects · Θ_i(θ) · after effects · deflection effects
    targets (+ target effects), TCP

Every factor's value is linear in the parameters, except where a compliance meets the payload (the gravity
wrench depends on the payload's mass and centre of mass): there the payload's part is linearised at the
current values — the value stays exact and the Jacobian is the exact tangent — and the tape then depends on
those values (:attr:`Built.depends`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from .effects.base import load_wrench
from .gravity import Wrench, gravity_load
from .tape import CONST, ROT, TRANS, Tape
from .transforms import Array

if TYPE_CHECKING:
    from .model import Context, FlexibleModel
    from .robot import Joint, Robot
    from .spec import EffectInstance

Key = tuple[int, int]

R_CONST, R_SIN, R_COS, R_LOAD, R_JOINT = 0, 1, 2, 3, 4
"""How a value of the tape follows from the joint values q: a number ``val``; sin / cos(``val`` · q_j); the gravity
wrench of link j dotted with ``coef``; q_j itself (a motion factor's base)."""
Term = tuple[int, int, float, np.ndarray | None]
"""(kind, j, val, coef) of one value (see :data:`R_CONST`)."""


@dataclass(frozen=True)
class Recipe:
    """Every value of a tape as a function of the joint values, so that the tape of new joint values is computed
    in one compiled pass (:meth:`tape_at`) instead of by the effects' Python: the same numbers as
    :func:`build` (a test proves it). Only for chains whose every factor says how it depends on the pose (the
    rigid effects, the encoders' harmonics, compliance under the robot's own payload) and without per-pose
    conditions; else :attr:`Built.recipe` is None."""

    tape: Tape
    """The tape it was recorded with (its structure; base and basis of the poses it was built for)."""
    b_kind: np.ndarray
    b_joint: np.ndarray
    b_val: Array
    """(K,) each factor's base: kind (R_CONST or R_JOINT), joint, number."""
    t_kind: np.ndarray
    t_joint: np.ndarray
    t_val: Array
    t_coef: Array
    """(T,) each term's basis: kind, joint or link, number; (T, 6) its wrench coefficients."""
    robot: Robot
    mass: float
    com: Array

    def tape_at(self, q: Array) -> Tape:
        """The tape of joint values ``q`` (N, dof)."""
        from . import tape_kernel as tk

        q = np.ascontiguousarray(q, dtype=float)
        F = (gravity_load(self.robot, q, self.mass, self.com, derivatives=False).F if np.any(self.t_kind == R_LOAD)
             else np.zeros((len(q), 0, 6)))
        base, basis = tk.retape(q, self.b_kind, self.b_joint, self.b_val, self.t_kind, self.t_joint, self.t_val,
                                self.t_coef, F)
        return replace(self.tape, base=base, basis=basis)


@dataclass
class Built:
    tape: Tape
    depends: np.ndarray
    """Indices of the parameters whose values the tape was built with (payload × compliance), else empty."""
    depends_values: np.ndarray
    """Their values [SI]."""
    recipe: Recipe | None = None
    """How every value of the tape follows from the joint values, when the chain knows it for each of them
    (:class:`Recipe`; None: some factor depends on the pose in a way only its effect's Python computes)."""


@dataclass
class _Payload:
    """The payload's parameters (when the model carries one) and which poses it loads."""

    mass: int
    com: list[int]
    free: np.ndarray
    """(N,) poses whose payload is the model's (not given by the data)."""


class Stage:
    """What an effect sees and calls while it emits its part of the chain (one stage at one location)."""

    MOTION: Key = (0, 0)
    """The key of a joint's motion factor Θ(θ) (terms added to θ)."""

    def __init__(self, chain: _Chain, joint: Joint | None = None, k: int = -1):
        self._c = chain
        self.robot = chain.model.robot
        self.n = chain.n
        self.time, self.temp, self.x = chain.time, chain.temp, chain.x
        self._joint = joint
        self.k = k
        """Index of the joint of a per-joint stage."""
        self.q: Array = chain.q
        """(N, dof) every joint's value at each pose [rad | m]."""
        self.th: Array = chain.q[:, k] if joint is not None else np.zeros(0)
        """(N,) the joint's value at each pose [rad | m]."""
        self.direction: Array = chain.direction[:, k] if joint is not None else np.zeros(0)
        """(N,) the sign of the joint's last move before each pose (+1, −1; 0 unknown: see ``Context.direction``)."""
        self.temp_joint: Array = chain.temp_joint[:, k] if joint is not None else np.zeros(0)
        """(N,) the joint's motor-side temperature [°C] (NaN where the data have none)."""
        self.ops: dict[Key, list] = {}
        self.locals: list[tuple[int, int, int]] = []

    @property
    def joint(self) -> Joint:
        """The joint of a per-joint stage (placement … deflection)."""
        assert self._joint is not None, "only a per-joint stage has a joint"
        return self._joint

    def index(self, inst: EffectInstance) -> np.ndarray:
        """Indices of the instance's parameters (in its declare order) in the full parameter vector."""
        return self._c.model.indices(inst)

    def _op(self, key: Key, is_rot: bool | None, axis: Array | None) -> list:
        if key not in self.ops:
            assert is_rot is not None and axis is not None, f"factor {key} needs its kind and axis"
            self.ops[key] = [is_rot, np.asarray(axis, float), 0.0, [], []]
        return self.ops[key]

    def term(self, key: Key, is_rot: bool | None, axis: Array | None, param: int, basis: Array | float,
             recipe: Term | None = None) -> None:
        """Add ``basis · x[param]`` to the value of factor ``key`` (a rotation about / translation along ``axis``
        of the moving frame; factors with one key share one value, factors are applied in key order).
        ``recipe``: how ``basis`` follows from the joint values (:data:`Term`; a number needs none)."""
        op = self._op(key, is_rot, axis)
        op[3].append((int(param), basis))
        if recipe is None and np.ndim(basis) == 0:
            recipe = (R_CONST, 0, float(basis), None)
        op[4].append(recipe)
        self._c.known = self._c.known and recipe is not None

    def motion_term(self, param: int, basis: Array | float) -> None:
        """Add ``basis · x[param]`` to the joint's motion value θ."""
        self.term(self.MOTION, None, None, param, basis)

    def motion_harmonic(self, param: int, order: int, cosine: bool) -> None:
        """Add ``sin(order · θ) · x[param]`` (``cosine``: cos) to the joint's motion value θ."""
        self.harmonic(self.MOTION, None, None, param, order, cosine)

    def harmonic(self, key: Key, is_rot: bool | None, axis: Array | None, param: int, order: float,
                 cosine: bool) -> None:
        """Add ``sin(order · θ) · x[param]`` (``cosine``: cos) to factor ``key`` (see :meth:`term`); a negative
        order gives −sin."""
        th = order * self.th
        self.term(key, is_rot, axis, param, np.cos(th) if cosine else np.sin(th),
                  (R_COS if cosine else R_SIN, self.k, float(order), None))

    def load(self) -> Wrench:
        """The gravity wrench link ``k`` carries: F (N, 6) [N, N·m] and its payload derivatives."""
        return self._c.load(self.k)

    def load_terms(self, key: Key, pairs: list[tuple[int, Array]], is_rot: bool | None = None,
                   axis: Array | None = None) -> None:
        """Add ``Σ x[param] · (coef · F)`` over ``pairs`` of (param, coef (6,)) to factor ``key``, F the load
        of this link; with a payload in the model, its part is linearised at the current values."""
        w = self.load()
        total = np.zeros(6)
        for i, coef in pairs:
            self.term(key, is_rot, axis, i, w.F @ coef, (R_LOAD, self.k, 0.0, np.asarray(coef, dtype=float)))
            total = total + self.x[i] * coef
        pl = self._c.payload
        if pl is None:
            return
        op = self._op(key, is_rot, axis)
        tangent = [(pl.mass, (w.dF_dmass @ total) * pl.free)] + [
            (c, w.dF_dcom[:, :, m] @ total) for m, c in enumerate(pl.com)]
        for i, b in tangent:
            op[3].append((i, b))
            op[4].append(None)
            op[2] = op[2] - b * self.x[i]
        self._c.known = False
        self._c.depends.update([i for i, _ in pairs] + [i for i, _ in tangent])

    def local(self, point: int, axis: int, param: int) -> None:
        """Add ``x[param]`` to coordinate ``axis`` of target point ``point`` (flange frame)."""
        self.locals.append((int(param), int(point), int(axis)))

    def flush(self, tb: _Recorder, motion_base: Array | None = None) -> int:
        """Record the stage's factors in key order; returns the index of the motion factor (or -1)."""
        out = -1
        for key in sorted(self.ops):
            is_rot, axis, base, terms, recipes = self.ops[key]
            known = np.ndim(base) == 0
            from_base: Term = (R_CONST, 0, float(base) if known else 0.0, None)
            if key == self.MOTION and motion_base is not None:
                from_base = (R_JOINT, self.k, 0.0, None)
                known = known and base == 0.0
                base = base + motion_base
            elif not terms and not np.any(base):
                continue
            self._c.known = self._c.known and known
            k = (tb.rot if is_rot else tb.trans)(axis, base, terms)
            tb.recipes(from_base, recipes)
            out = k if key == self.MOTION else out
        self._c.locals += self.locals
        return out


class _Recorder:
    """Records factors as :class:`~kinematics.tape.TapeBuilder` does, without per-term array copies (the chain's
    build is on the path of every new set of poses, e.g. each step of an inverse kinematics)."""

    def __init__(self, n: int):
        self.n = n
        self.kind: list[int] = []
        self.axis: list[Array] = []
        self.const: list[tuple[int, Array | None, Array | None]] = []
        self.base: list[Array | float] = []
        self.ptr = [0]
        self.param: list[int] = []
        self.basis: list[Array | float] = []
        self.b_recipe: list[Term] = []
        self.t_recipe: list[Term | None] = []

    def fixed(self, R: Array | None = None, t: Array | None = None) -> None:
        """A fixed placement: ``p += R_cur · t`` then ``R_cur = R_cur · R``."""
        self.const.append((len(self.kind), R, t))
        self._push(CONST, _ZERO3, 0.0, [])
        self.b_recipe.append((R_CONST, 0, 0.0, None))

    def recipes(self, base: Term, terms: list[Term | None]) -> None:
        """How the last factor's base and terms follow from the joint values."""
        self.b_recipe.append(base)
        self.t_recipe += terms

    def recipe(self, tape: Tape, robot: Robot, mass: float, com: Array) -> Recipe:
        """The :class:`Recipe` of the recorded chain (every term known)."""
        def cols(rs: list) -> tuple[np.ndarray, np.ndarray, Array, Array]:
            return (np.array([r[0] for r in rs], dtype=np.int64), np.array([r[1] for r in rs], dtype=np.int64),
                    np.array([r[2] for r in rs], dtype=float),
                    np.array([np.zeros(6) if r[3] is None else r[3] for r in rs], dtype=float).reshape(-1, 6))
        bk, bj, bv, _ = cols(self.b_recipe)
        return Recipe(tape, bk, bj, bv, *cols(self.t_recipe), robot, float(mass), np.asarray(com, dtype=float))

    def rot(self, axis: Array, base: Array | float, terms: list[tuple[int, Array | float]]) -> int:
        return self._push(ROT, axis, base, terms)

    def trans(self, axis: Array, base: Array | float, terms: list[tuple[int, Array | float]]) -> int:
        return self._push(TRANS, axis, base, terms)

    def _push(self, kind: int, axis: Array, base: Array | float, terms: list[tuple[int, Array | float]]) -> int:
        self.kind.append(kind)
        self.axis.append(axis)
        self.base.append(base)
        for i, b in terms:
            self.param.append(i)
            self.basis.append(b)
        self.ptr.append(len(self.param))
        return len(self.kind) - 1

    def finish(self, local: Array, local_terms: list[tuple[int, int, int]], R_tool: Array, joint_op: list[int],
               joint_is_rot: list[bool], names: list[str]) -> Tape:
        K, T, n = len(self.kind), len(self.param), self.n
        const_R = np.tile(np.eye(3), (K, 1, 1))
        const_t = np.zeros((K, 3))
        for k, R, t in self.const:
            if R is not None:
                const_R[k] = R
            if t is not None:
                const_t[k] = t
        base, basis = np.empty((K, n)), np.empty((T, n))
        for k, b in enumerate(self.base):
            base[k] = b
        for t_, b in enumerate(self.basis):
            basis[t_] = b
        lt = np.array(local_terms, dtype=np.int64).reshape(-1, 3)
        return Tape(kind=np.array(self.kind, dtype=np.int8), axis=np.array(self.axis, float).reshape(K, 3),
                    const_R=const_R, const_t=const_t, base=base, ptr=np.array(self.ptr, dtype=np.int64),
                    param=np.array(self.param, dtype=np.int64), basis=basis, local=np.asarray(local, float),
                    local_param=lt[:, 0].copy(), local_point=lt[:, 1].copy(), local_axis=lt[:, 2].copy(),
                    R_tool=np.array(R_tool, dtype=float, order="C"), joint_op=np.array(joint_op, dtype=np.int64),
                    joint_is_rot=np.array(joint_is_rot, dtype=bool), names=list(names))


_ZERO3 = np.zeros(3)


class _Chain:
    """One build: the model, the poses and their conditions, the parameter values."""

    def __init__(self, model: FlexibleModel, q: Array, ctx: Context, x: Array):
        self.model, self.q, self.x = model, q, x
        self.n = n = len(q)
        self.time = np.zeros(n) if ctx.time_s is None else np.asarray(ctx.time_s, dtype=float)
        self.temp = np.full(n, 20.0) if ctx.temp_c is None else np.asarray(ctx.temp_c, dtype=float)
        dof = model.robot.dof
        self.direction = np.zeros((n, dof)) if ctx.direction is None else np.asarray(ctx.direction, dtype=float)
        self.temp_joint = (np.full((n, dof), np.nan) if ctx.temp_joint_c is None
                           else np.asarray(ctx.temp_joint_c, dtype=float))
        self.depends: set[int] = set()
        self.locals: list[tuple[int, int, int]] = []
        self.known = ctx.payload_kg is None
        """Whether every value is known as a function of the joint values (:class:`Recipe`)."""
        self._wrench: Wrench | None = None
        self._loads: dict[int, Wrench] = {}
        r = model.robot
        self.mass = np.full(n, r.payload_mass, dtype=float)
        self.com = np.asarray(r.payload_com, dtype=float)
        self.payload: _Payload | None = None
        carrier = model.payload_indices()
        free = np.ones(n, dtype=bool)
        if carrier is not None:
            self.mass[:] = x[carrier[0]]
            self.com = x[list(carrier[1])]
        if ctx.payload_kg is not None:
            given = np.isfinite(ctx.payload_kg)
            self.mass[given] = np.asarray(ctx.payload_kg)[given]
            free = ~given
        if carrier is not None:
            self.payload = _Payload(carrier[0], list(carrier[1]), free)

    def load(self, k: int) -> Wrench:
        """The wrench of link ``k`` alone (kept: several effects read it)."""
        if k not in self._loads:
            self._loads[k] = load_wrench(self.wrench(), k)
        return self._loads[k]

    def wrench(self) -> Wrench:
        if self._wrench is None:
            r = self.model.robot
            self._wrench = gravity_load(r, self.q, self.mass, self.com, derivatives=self.payload is not None)
        return self._wrench

    def stage(self, tb: _Recorder, name: str, location: str, joint: Joint | None = None, k: int = -1,
              motion_base: Array | None = None) -> int:
        """Let the instances at ``name``/``location`` emit; returns the index of the motion factor (or -1)."""
        insts = self.model.instances_at(name, location)
        if motion_base is None and not insts:
            return -1
        st = Stage(self, joint, k)
        if motion_base is not None and joint is not None:
            st._op(Stage.MOTION, joint.kind == "revolute", joint.axis)
        for inst in insts:
            inst.kind.emit(st, inst)
        return st.flush(tb, motion_base)


def build(model: FlexibleModel, q: Array, ctx: Context, x: Array, frame: str) -> Built:
    """The tape of ``model`` for poses ``q`` (N, dof) at parameter values ``x`` [SI] (see the module docstring)."""
    r = model.robot
    ch = _Chain(model, q, ctx, x)
    tb = _Recorder(ch.n)
    if frame == "tracker":
        _tracker(tb, ch)
    tb.fixed(r.T_world_base[:3, :3], r.T_world_base[:3, 3])
    joint_op = []
    for k, j in enumerate(r.joints):
        st = Stage(ch, j, k)
        for inst in model.instances_at("placement", j.name):
            inst.kind.emit(st, inst)
        if st.ops:
            tb.fixed(None, j.t_prev_joint)
            st.flush(tb)
            tb.fixed(j.R_prev_joint, None)
        else:
            tb.fixed(j.R_prev_joint, j.t_prev_joint)
        ch.stage(tb, "geometry", j.name, j, k)
        joint_op.append(ch.stage(tb, "motion", j.name, j, k, motion_base=q[:, k]))
        ch.stage(tb, "after", j.name, j, k)
        ch.stage(tb, "deflection", j.name, j, k)
    for t in r.targets:
        ch.stage(tb, "target", t.name)
    local = np.stack([t.p_flange for t in r.targets] + [r.T_flange_tcp[:3, 3]])
    tape = tb.finish(local, ch.locals, r.T_flange_tcp[:3, :3], joint_op,
                     [j.kind == "revolute" for j in r.joints], r.target_names + ["TCP"])
    depends = np.array(sorted(ch.depends), dtype=np.int64)
    recipe = tb.recipe(tape, r, r.payload_mass, ch.com) if ch.known and ch.payload is None else None
    return Built(tape, depends, x[depends].copy(), recipe)


def _tracker(tb: _Recorder, ch: _Chain) -> None:
    """The tracker's part of the chain, in front of the world's: ``T_nominal⁻¹`` and the tracker effects."""
    T: Array = np.asarray(np.linalg.inv(ch.model.robot.T_world_tracker), dtype=float)
    tb.fixed(T[:3, :3], T[:3, 3])
    ch.stage(tb, "tracker", "-")


def in_tracker_frame(model: FlexibleModel, world: Built, q: Array, ctx: Context, x: Array) -> Built:
    """The tracker-frame tape of the poses ``q`` whose world-frame tape ``world`` is (built for the same poses,
    conditions and :attr:`Built.depends` values): only the tracker's factors are built, then put in front of the
    world's. The same arrays as ``build(model, q, ctx, x, "tracker")`` — the chain after the tracker does not
    depend on the frame (a test proves it) — without its :attr:`Built.recipe`."""
    ch = _Chain(model, q, ctx, x)
    tb = _Recorder(ch.n)
    _tracker(tb, ch)
    w = world.tape
    K, T = len(tb.kind), len(tb.param)
    pre = tb.finish(np.zeros((0, 3)), ch.locals, w.R_tool, [], [], [])
    tape = replace(w, kind=np.concatenate([pre.kind, w.kind]), axis=np.concatenate([pre.axis, w.axis]),
                   const_R=np.concatenate([pre.const_R, w.const_R]), const_t=np.concatenate([pre.const_t, w.const_t]),
                   base=np.concatenate([pre.base, w.base]), ptr=np.concatenate([pre.ptr[:-1], w.ptr + T]),
                   param=np.concatenate([pre.param, w.param]), basis=np.concatenate([pre.basis, w.basis]),
                   local_param=np.concatenate([pre.local_param, w.local_param]),
                   local_point=np.concatenate([pre.local_point, w.local_point]),
                   local_axis=np.concatenate([pre.local_axis, w.local_axis]),
                   joint_op=np.where(w.joint_op >= 0, w.joint_op + K, w.joint_op))
    depends = np.array(sorted(ch.depends | set(world.depends.tolist())), dtype=np.int64)
    return Built(tape, depends, x[depends].copy())
