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

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .effects.base import load_wrench
from .gravity import Wrench, gravity_wrench, nominal_chain
from .tape import Tape, TapeBuilder
from .transforms import Array

if TYPE_CHECKING:
    from .model import Context, FlexibleModel
    from .robot import Joint
    from .spec import EffectInstance

Key = tuple[int, int]


@dataclass
class Built:
    tape: Tape
    depends: np.ndarray
    """Indices of the parameters whose values the tape was built with (payload × compliance), else empty."""
    depends_values: np.ndarray
    """Their values [SI]."""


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
        self.joint = joint
        """The joint of a per-joint stage (None for the tracker and targets)."""
        self.k = k
        self.th: Array = chain.q[:, k] if joint is not None else np.zeros(0)
        """(N,) the joint's value at each pose [rad | m]."""
        self.ops: dict[Key, list] = {}
        self.locals: list[tuple[int, int, int]] = []

    def index(self, inst: EffectInstance) -> np.ndarray:
        """Indices of the instance's parameters (in its declare order) in the full parameter vector."""
        return self._c.model.indices(inst)

    def _op(self, key: Key, is_rot: bool | None, axis: Array | None) -> list:
        if key not in self.ops:
            assert is_rot is not None and axis is not None, f"factor {key} needs its kind and axis"
            self.ops[key] = [is_rot, np.asarray(axis, float), 0.0, []]
        return self.ops[key]

    def term(self, key: Key, is_rot: bool | None, axis: Array | None, param: int, basis: Array | float) -> None:
        """Add ``basis · x[param]`` to the value of factor ``key`` (a rotation about / translation along ``axis``
        of the moving frame; factors with one key share one value, factors are applied in key order)."""
        self._op(key, is_rot, axis)[3].append((int(param), basis))

    def motion_term(self, param: int, basis: Array | float) -> None:
        """Add ``basis · x[param]`` to the joint's motion value θ."""
        self.term(self.MOTION, None, None, param, basis)

    def load(self) -> Wrench:
        """The gravity wrench link ``k`` carries: F (N, 6) [N, N·m] and its payload derivatives."""
        return load_wrench(self._c.wrench(), self.k)

    def load_terms(self, key: Key, pairs: list[tuple[int, Array]], is_rot: bool | None = None,
                   axis: Array | None = None) -> None:
        """Add ``Σ x[param] · (coef · F)`` over ``pairs`` of (param, coef (6,)) to factor ``key``, F the load
        of this link; with a payload in the model, its part is linearised at the current values."""
        w = self.load()
        total = np.zeros(6)
        for i, coef in pairs:
            self.term(key, is_rot, axis, i, w.F @ coef)
            total = total + self.x[i] * coef
        pl = self._c.payload
        if pl is None:
            return
        op = self._op(key, is_rot, axis)
        tangent = [(pl.mass, (w.dF_dmass @ total) * pl.free)] + [
            (c, w.dF_dcom[:, :, m] @ total) for m, c in enumerate(pl.com)]
        for i, b in tangent:
            op[3].append((i, b))
            op[2] = op[2] - b * self.x[i]
        self._c.depends.update([i for i, _ in pairs] + [i for i, _ in tangent])

    def local(self, point: int, axis: int, param: int) -> None:
        """Add ``x[param]`` to coordinate ``axis`` of target point ``point`` (flange frame)."""
        self.locals.append((int(param), int(point), int(axis)))

    def flush(self, tb: TapeBuilder, motion_base: Array | None = None) -> int:
        """Record the stage's factors in key order; returns the index of the motion factor (or -1)."""
        out = -1
        for key in sorted(self.ops):
            is_rot, axis, base, terms = self.ops[key]
            if key == self.MOTION and motion_base is not None:
                base = base + motion_base
            elif not terms and not np.any(base):
                continue
            k = (tb.rot if is_rot else tb.trans)(axis, base, terms)
            out = k if key == self.MOTION else out
        self._c.locals += self.locals
        return out


class _Chain:
    """One build: the model, the poses and their conditions, the parameter values."""

    def __init__(self, model: FlexibleModel, q: Array, ctx: Context, x: Array):
        self.model, self.q, self.x = model, q, x
        self.n = n = len(q)
        self.time = np.zeros(n) if ctx.time_s is None else np.asarray(ctx.time_s, dtype=float)
        self.temp = np.full(n, 20.0) if ctx.temp_c is None else np.asarray(ctx.temp_c, dtype=float)
        self.depends: set[int] = set()
        self.locals: list[tuple[int, int, int]] = []
        self._wrench: Wrench | None = None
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

    def wrench(self) -> Wrench:
        if self._wrench is None:
            r = self.model.robot
            self._wrench = gravity_wrench(r, nominal_chain(r, self.q), self.mass, self.com,
                                          derivatives=self.payload is not None)
        return self._wrench

    def stage(self, tb: TapeBuilder, name: str, location: str, joint: Joint | None = None, k: int = -1,
              motion_base: Array | None = None) -> tuple[Stage, int]:
        st = Stage(self, joint, k)
        if motion_base is not None and joint is not None:
            st._op(Stage.MOTION, joint.kind == "revolute", joint.axis)
        for inst in self.model.instances_at(name, location):
            inst.kind.emit(st, inst)
        return st, st.flush(tb, motion_base)


def build(model: FlexibleModel, q: Array, ctx: Context, x: Array, frame: str) -> Built:
    """The tape of ``model`` for poses ``q`` (N, dof) at parameter values ``x`` [SI] (see the module docstring)."""
    r = model.robot
    ch = _Chain(model, q, ctx, x)
    tb = TapeBuilder(ch.n)
    if frame == "tracker":
        T: Array = np.asarray(np.linalg.inv(r.T_world_tracker), dtype=float)
        tb.const(T[:3, :3], T[:3, 3])
        ch.stage(tb, "tracker", "-")
    tb.const(r.T_world_base[:3, :3], r.T_world_base[:3, 3])
    joint_op = []
    for k, j in enumerate(r.joints):
        st = Stage(ch, j, k)
        for inst in model.instances_at("placement", j.name):
            inst.kind.emit(st, inst)
        if st.ops:
            tb.const(None, j.t_prev_joint)
            st.flush(tb)
            tb.const(j.R_prev_joint, None)
        else:
            tb.const(j.R_prev_joint, j.t_prev_joint)
        ch.stage(tb, "geometry", j.name, j, k)
        joint_op.append(ch.stage(tb, "motion", j.name, j, k, motion_base=q[:, k])[1])
        ch.stage(tb, "after", j.name, j, k)
        ch.stage(tb, "deflection", j.name, j, k)
    for t in r.targets:
        ch.stage(tb, "target", t.name)
    local = np.stack([t.p_flange for t in r.targets] + [r.T_flange_tcp[:3, 3]])
    tape = tb.finish(local, ch.locals, r.T_flange_tcp[:3, :3], joint_op,
                     [j.kind == "revolute" for j in r.joints], r.target_names + ["TCP"])
    depends = np.array(sorted(ch.depends), dtype=np.int64)
    return Built(tape, depends, x[depends].copy())
