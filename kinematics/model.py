"""The flexible model: every link's transform A(θ, F) = A + ΔA + Θ(θ) + Jd·F, chained to every target.

Chain from the tracker (measurement) frame to a target ``s`` on the end effector::

    p_tracker = T_tracker_world(t) · T_world_base · Π_i [ A_i · ΔA_i · Θ_i(θ_i) · D_i(F_i) ] · (p_s + δp_s)

    T_tracker_world(t) = T_nominal · ΔT(x, y, z, rx, ry, rz) · exp(t · ξ_drift)       tracker_frame, tracker_drift
    A_i        nominal joint placement, its translation t_i grown by α_i (T − 20 °C)   thermal_expansion
    ΔA_i       Tx(x) Ty(y) Tz(z) Rx(rx) Ry(ry) Rz(rz)                                 link_geometry / rail_geometry
    Θ_i(θ)     motion about / along the joint axis by
               θ + offset + a_1 sin θ + b_1 cos θ + Σ_k≥2 (a_k sin kθ + b_k cos kθ)   joint_offset, encoder_eccentricity,
               + Σ_k m_k h_k(θ) + c_i τ_i                                             joint_harmonic, joint_error_map,
                                                                                      joint_compliance
               (prismatic rail: then Tx..Rz of Σ_p a_cp s^p + Σ_k m_ck h_k(e1))        rail_straightness, rail_local_anomaly
    D_i(F_i)   Tx Ty Tz Rx Ry Rz of d = C_i F_i, C_i a 6×6 compliance (any entries)   link_compliance
    F_i        gravity wrench link i carries (links beyond i + payload)               payload (mass, centre of mass)

``h_k`` are piecewise-linear hat functions over evenly spaced knots of the joint range, ``s`` the rail position
scaled to [−1, 1], ``τ_i`` the component of F_i about (along) the joint axis. F is computed in closed form
from the nominal kinematics (seed: ``Fapprox(θ1, θ2, …)``), see :mod:`kinematics.gravity`.

Every elementary factor is a rotation about or a translation along a fixed unit axis whose value is linear
in the parameters (bilinear in compliance × payload). Each effect (:mod:`kinematics.effects`) emits its factors
at its stage; :mod:`kinematics.chain` records them for a batch of poses as a tape (:mod:`kinematics.tape`), which
one compiled kernel evaluates with the exact parameter Jacobian. A solver evaluates the same poses again and
again: the tape is kept and only re-evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .chain import Built, Recipe, build, in_tracker_frame
from .effects import Decl
from .errors import SpecError
from .params import Parameter, Registry
from .robot import Robot
from .spec import EffectInstance, parse_spec, sort_instances
from .tape import Rows, Tape, evaluate, evaluate_rows
from .transforms import Array


@dataclass
class Context:
    """Per-pose conditions beside the joint values (each (N,) or None)."""

    time_s: Array | None = None
    """Seconds since collection start."""
    temp_c: Array | None = None
    """Temperature [°C]."""
    payload_kg: Array | None = None
    """Payload mass [kg] per pose (NaN: the model's payload mass)."""
    direction: Array | None = None
    """(N, dof) per joint, the sign of its last move before the pose in the collection order: +1 up, −1 down,
    0 unknown (the first pose without the configuration before it; :func:`kinematics.effects.backlash.approach`)."""
    temp_joint_c: Array | None = None
    """(N, dof) motor-side temperature of each axis [°C] (the file's ``temp_<joint>_c``; NaN: no column)."""


class Prediction(NamedTuple):
    """Model output for a batch of poses."""

    points: Array
    """(N, M, 3) [m]: every target, then the TCP, in the chosen frame."""
    names: list[str]
    R_tcp: Array
    """(N, 3, 3) TCP orientation."""
    J: Array | None
    """(N, M, 3, P) ∂points/∂(active parameters) [m per SI unit], or None."""
    J_rot: Array | None
    """(N, 3, P) TCP rotation Jacobian [rad per SI unit] (world-axis angular velocity), or None."""
    Jq: Array | None = None
    """(N, 6, dof) TCP Jacobian with respect to the joint values (linear; angular), rigid part, or None."""


KEPT_TAPES = 3
"""How many tapes (sets of poses and conditions) a model keeps."""


class FlexibleModel:
    """A robot, a set of effect instances and their parameter registry."""

    def __init__(self, robot: Robot, effects: list[EffectInstance] | str):
        self.robot = robot
        self.effects: list[EffectInstance] = parse_spec(robot, effects) if isinstance(effects, str) else list(effects)
        seen = set()
        for e in self.effects:
            if (e.effect, e.location) in seen:
                raise SpecError(f"effect {e.effect}@{e.location} is given twice")
            seen.add((e.effect, e.location))
        params: list[Parameter] = []
        decls: list[Decl] = []
        self._index: dict[tuple[str, str], np.ndarray] = {}
        self._at: dict[tuple[str, str], list[EffectInstance]] = {}
        for e in self.effects:
            ds = e.kind.declare(robot, e)
            self._index[(e.effect, e.location)] = np.arange(len(params), len(params) + len(ds))
            self._at.setdefault((e.kind.stage, e.location), []).append(e)
            decls += ds
            params += [Parameter(f"{e.effect}.{e.location}.{d.component}", e.effect, e.location, d.component,
                                 d.unit, d.scale, d.nominal, d.lower, d.upper) for d in ds]
        self.decls: tuple[Decl, ...] = tuple(decls)
        """What each effect declared, aligned with the registry (e.g. whether a parameter is a rotation)."""
        self.registry = Registry(params)
        for e in self.effects:
            for pen in e.kind.penalties(robot, e, self._index[(e.effect, e.location)]):
                self.registry.add_penalty(pen)
        self._tapes: list[tuple[tuple, Built]] = []
        """The last few tapes built (most recent first), with their keys."""
        self._recipes: dict[str, Recipe | None] = {}
        """Per frame: how the chain's tape follows from the joint values (None: it does not say)."""
        self.envelope: dict | None = None
        """What the data it was calibrated on cover (:func:`kinematics.envelope.envelope_of`, as JSON); None for
        a model never calibrated."""
        self.model_error: dict | None = None
        """Its own error inside and outside the envelope, measured on its training data
        (:func:`kinematics.model_error.estimate`); None: not measured."""

    def has(self, effect: str, location: str = "-") -> bool:
        return (effect, location) in self._index

    def indices(self, inst: EffectInstance) -> np.ndarray:
        """Indices of an instance's parameters in the registry, in its declare order."""
        return self._index[(inst.effect, inst.location)]

    def instances_at(self, stage: str, location: str) -> list[EffectInstance]:
        """The instances acting at ``stage`` of the chain at ``location``, in the vocabulary's order."""
        return self._at.get((stage, location), [])

    def payload_indices(self) -> tuple[int, tuple[int, ...]] | None:
        """Registry indices of the payload's mass and centre of mass, when an effect carries them."""
        for e in self.effects:
            names = e.kind.payload(e)
            if names is not None:
                at = {self.decls[i].component: int(i) for i in self.indices(e)}
                return at[names[0]], tuple(at[c] for c in names[1])
        return None

    def with_effects(self, extra: list[EffectInstance] | str) -> FlexibleModel:
        """A new model with more effects; values of the parameters both share are carried over."""
        add = parse_spec(self.robot, extra) if isinstance(extra, str) else list(extra)
        keep = {(e.effect, e.location) for e in add}
        merged = [e for e in self.effects if (e.effect, e.location) not in keep] + add
        out = FlexibleModel(self.robot, sort_instances(self.robot, merged))
        out.registry.take(self.registry)  # values, active flags, priors and penalties of the shared parameters
        out.envelope = self.envelope
        out.model_error = self.model_error if not add else None  # more effects: another model, another error
        return out

    # ------------------------------------------------------------------ evaluation
    def predict(self, q: Array, ctx: Context | None = None, *, frame: str = "tracker",
                values: Array | None = None, jacobian: bool = False, joint_jacobian: bool = False) -> Prediction:
        """Target and TCP positions for joint values ``q`` (N, dof) [rad, m].

        ``frame``: ``tracker`` (what the tracker measures) or ``world``. ``values``: full parameter vector
        [SI] (default: the registry's). ``jacobian``: also return the Jacobian for the active parameters.
        ``joint_jacobian``: also return the TCP's joint Jacobian (joint axes only: the slope of Θ(θ) and the
        pose dependence of the gravity load are left out — Newton steps on the full model converge with it).
        """
        q, x = self._inputs(q, values, frame)
        if len(q) == 0:
            return self._empty(jacobian, joint_jacobian)
        tape = self.tape(q, ctx or Context(), x, frame)
        ev = evaluate(tape, x, self.registry.active, jacobian=jacobian, joint_jacobian=joint_jacobian)
        return Prediction(ev.points, tape.names, ev.R_tcp, ev.J, ev.J_rot, ev.Jq)

    def observed(self, q: Array, ctx: Context | None, obs_pose: np.ndarray, obs_target: np.ndarray, *,
                 frame: str = "tracker", values: Array | None = None) -> Rows:
        """The points of poses ``q`` and the Jacobian (active parameters) at the observations (pose
        ``obs_pose[k]``, point ``obs_target[k]``) only, stacked as the residuals: (3·K, A). What a solver
        iterates on; equal to ``predict(..., jacobian=True).J[obs_pose, obs_target]``."""
        q, x = self._inputs(q, values, frame)
        a = int(self.registry.active.sum())
        if len(q) == 0:
            return Rows(np.zeros((0, len(self.robot.targets) + 1, 3)), np.zeros((3 * len(obs_pose), a)))
        tape = self.tape(q, ctx or Context(), x, frame)
        return evaluate_rows(tape, x, self.registry.active, obs_pose, obs_target)

    def _inputs(self, q: Array, values: Array | None, frame: str) -> tuple[Array, Array]:
        """Checked joint values (N, dof) and full parameter vector."""
        if frame not in ("tracker", "world"):
            raise ValueError(f"frame must be 'tracker' or 'world', got {frame!r}")
        r = self.robot
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.ndim != 2 or q.shape[1] != r.dof:
            raise ValueError(f"q must have shape (N, {r.dof}) for {r.name}, got {q.shape}")
        reg = self.registry
        x = reg.values if values is None else np.asarray(values, dtype=float)
        if x.shape != (len(reg),):
            raise ValueError(f"values must have shape ({len(reg)},), got {x.shape}")
        return q, x

    def _empty(self, jacobian: bool, joint_jacobian: bool) -> Prediction:
        """The prediction of no poses."""
        r, a = self.robot, int(self.registry.active.sum())
        m = len(r.targets) + 1
        return Prediction(np.zeros((0, m, 3)), r.target_names + ["TCP"], np.zeros((0, 3, 3)),
                          np.zeros((0, m, 3, a)) if jacobian else None, np.zeros((0, 3, a)) if jacobian else None,
                          np.zeros((0, 6, r.dof)) if joint_jacobian else None)

    def tape(self, q: Array, ctx: Context, x: Array, frame: str = "tracker") -> Tape:
        """The chain of poses ``q`` as a tape, kept for the next calls with the same poses and conditions (a
        solver evaluates the same poses with new values many times; a calibration or a diagnosis alternates
        between training and held-out poses: the last :data:`KEPT_TAPES` are kept). The tracker-frame tape of
        poses whose world-frame tape is kept (a registration's, just before the solve) is that tape with the
        tracker's factors in front (:func:`~kinematics.chain.in_tracker_frame`; equal to a build)."""
        key = (q, ctx.time_s, ctx.temp_c, ctx.payload_kg, ctx.direction, ctx.temp_joint_c)
        kept = self._kept(frame, key, x)
        if kept is not None:
            return kept.tape
        world = self._kept("world", key, x) if frame == "tracker" else None
        built = build(self, q, ctx, x, frame) if world is None else in_tracker_frame(self, world, q, ctx, x)
        copies = (frame,) + tuple(None if a is None else np.array(a, dtype=float) for a in key)
        self._tapes = [(copies, built)] + self._tapes[:KEPT_TAPES - 1]
        return built.tape

    def _kept(self, frame: str, key: tuple, x: Array) -> Built | None:
        """The kept tape of ``frame`` for the poses and conditions ``key`` (compared by value) whose
        :attr:`~kinematics.chain.Built.depends` values are those of ``x`` (moved to the front), or None."""
        for n, (k, built) in enumerate(self._tapes):
            if k[0] == frame and all(_same(a, b) for a, b in zip(k[1:], key, strict=True)) \
                    and np.array_equal(built.depends_values, x[built.depends]):
                if n:
                    self._tapes.insert(0, self._tapes.pop(n))
                return built
        return None

    def pose_tape(self, q: Array, ctx: Context | None, x: Array, frame: str = "tracker") -> Tape:
        """The tape of poses ``q`` for one use (an inverse kinematics' step): from the chain's
        :class:`~kinematics.chain.Recipe` in one compiled pass when the chain has one and no per-pose conditions
        are given, else built by the effects (:func:`kinematics.chain.build`); not kept."""
        from .tape import numba_enabled

        empty = ctx is None or all(a is None for a in (ctx.time_s, ctx.temp_c, ctx.payload_kg, ctx.direction,
                                                       ctx.temp_joint_c))
        if not (empty and numba_enabled()):
            return build(self, q, ctx or Context(), x, frame).tape
        if frame not in self._recipes:
            self._recipes[frame] = build(self, q[:1], Context(), x, frame).recipe
        recipe = self._recipes[frame]
        return build(self, q, Context(), x, frame).tape if recipe is None else recipe.tape_at(q)

    def clear_cache(self) -> None:
        """Forget the kept tapes (benchmarks that time a cold evaluation)."""
        self._tapes = []


def _same(a: Array | None, b: Array | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    b = np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))
