# The FlexibleModel.predict of before the tape (commit ad59df2), kept as the oracle of tests/test_chain_oracle.py.
# ruff: noqa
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
in the parameters (bilinear in compliance × payload). The derivative of a point ``p`` with respect to an
elementary value is ``a × (p − o)`` (rotation, world axis ``a`` through ``o``) or ``a`` (translation); the
parameter Jacobian is the sum over factors of these columns times ∂value/∂parameter — exact, batched over poses.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from kinematics.errors import SpecError
from kinematics.gravity import Wrench, gravity_wrench, nominal_chain
from kinematics.params import Parameter, Registry
from kinematics.robot import Robot
from kinematics.spec import DEFLECTIONS, WRENCH, EffectInstance, compliance_entries, parse_int_list, parse_spec
from kinematics.transforms import AXES, Array, rot_axis

DEG = float(np.degrees(1.0))
COMPONENTS = ("x", "y", "z", "rx", "ry", "rz")
_KIND = {"x": "T", "y": "T", "z": "T", "rx": "R", "ry": "R", "rz": "R"}
_ELEMENTARY = {(1.0, 0.0, 0.0): 0, (0.0, 1.0, 0.0): 1, (0.0, 0.0, 1.0): 2}
_AX = {"x": AXES["x"], "y": AXES["y"], "z": AXES["z"], "rx": AXES["x"], "ry": AXES["y"], "rz": AXES["z"]}


@dataclass
class Context:
    """Per-pose conditions beside the joint values (each (N,) or None)."""

    time_s: Array | None = None
    """Seconds since collection start."""
    temp_c: Array | None = None
    """Temperature [°C]."""
    payload_kg: Array | None = None
    """Payload mass [kg] per pose (NaN: the model's payload mass)."""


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


def _cross(a: Array, b: Array) -> Array:
    """Cross product over the last axis (cheaper than np.cross for many small vectors)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _unit(kind_is_rot: bool) -> tuple[str, float]:
    return ("deg", DEG) if kind_is_rot else ("mm", 1000.0)


def _hat(x: Array, lo: float, hi: float, k: int) -> Array:
    """Piecewise-linear hat basis (N, k) over k evenly spaced knots of [lo, hi]; constant outside."""
    u = (np.clip(x, lo, hi) - lo) / (hi - lo) * (k - 1)
    i = np.clip(np.floor(u).astype(int), 0, k - 2)
    f = u - i
    out = np.zeros((len(x), k))
    rows = np.arange(len(x))
    out[rows, i] = 1.0 - f
    out[rows, i + 1] += f
    return out


def _compliance_unit(d: int, w: int) -> tuple[str, float]:
    num, s_num = ("mm", 1000.0) if d < 3 else ("deg", DEG)
    den, s_den = ("kN", 1e-3) if w < 3 else ("kN·m", 1e-3)
    return f"{num}/{den}", s_num / s_den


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
        self._by_loc: dict[tuple[str, str], EffectInstance] = {(e.effect, e.location): e for e in self.effects}
        self.registry = Registry(self._declare())
        self._wrench_cache: tuple | None = None
        self._turned = [not np.allclose(j.R_prev_joint, np.eye(3)) for j in robot.joints]
        self._jidx = {j.name: k for k, j in enumerate(robot.joints)}

    # ------------------------------------------------------------------ parameters
    def _declare(self) -> list[Parameter]:
        r = self.robot
        out: list[Parameter] = []

        def add(e: EffectInstance, comp: str, unit: str, scale: float, nominal: float = 0.0,
                lower: float = -np.inf, upper: float = np.inf) -> None:
            out.append(Parameter(f"{e.effect}.{e.location}.{comp}", e.effect, e.location, comp, unit, scale,
                                 nominal, lower, upper))

        joints = {j.name: j for j in r.joints}
        for e in self.effects:
            j = joints.get(e.location)
            rot = j is not None and j.kind == "revolute"
            ju, js = _unit(rot)
            if e.effect in ("tracker_frame", "link_geometry", "rail_geometry"):
                for c in COMPONENTS:
                    add(e, c, *_unit(c.startswith("r")))
            elif e.effect == "tracker_drift":
                for c in ("vx", "vy", "vz"):
                    add(e, c, "mm/h", 1000.0 * 3600.0)
                for c in ("wx", "wy", "wz"):
                    add(e, c, "deg/h", DEG * 3600.0)
            elif e.effect == "smr_offset":
                for c in ("x", "y", "z"):
                    add(e, c, "mm", 1000.0)
            elif e.effect == "joint_offset":
                add(e, "offset", ju, js)
            elif e.effect == "encoder_eccentricity":
                add(e, "sin1", ju, js)
                add(e, "cos1", ju, js)
            elif e.effect == "joint_harmonic":
                for k in parse_int_list(e.opt("orders"), e.label):
                    add(e, f"sin{k}", ju, js)
                    add(e, f"cos{k}", ju, js)
            elif e.effect == "joint_error_map":
                for k in range(parse_int_list(e.opt("knots"), e.label)[0]):
                    add(e, f"k{k:02d}", ju, js)
            elif e.effect == "joint_compliance":
                add(e, "c", *(("deg/(kN·m)", DEG * 1e3) if rot else ("mm/kN", 1e6)), lower=0.0)
            elif e.effect == "link_compliance":
                for d, w in compliance_entries(e.opt("entries"), e.label):
                    add(e, f"{DEFLECTIONS[d]}_{WRENCH[w]}", *_compliance_unit(d, w))
            elif e.effect == "payload":
                add(e, "mass", "kg", 1.0, r.payload_mass, 0.0)
                for k, c in enumerate("xyz"):
                    add(e, c, "mm", 1000.0, float(r.payload_com[k]))
            elif e.effect == "thermal_expansion":
                add(e, "alpha", "ppm/K", 1e6)
            elif e.effect == "rail_straightness":
                for c in e.opt("components").split(","):
                    for p in range(1, parse_int_list(e.opt("order"), e.label)[0] + 1):
                        add(e, f"{c}{p}", *_unit(c.startswith("r")))
            elif e.effect == "axis_wobble":
                add(e, "a", "deg", DEG)
                add(e, "b", "deg", DEG)
            elif e.effect == "rail_local_anomaly":
                knots = parse_int_list(e.opt("knots"), e.label)[0]
                for c in e.opt("components").split(","):
                    for k in range(knots):
                        add(e, f"{c}.k{k:02d}", *_unit(c.startswith("r")))
            else:  # pragma: no cover - the spec parser admits only known effects
                raise SpecError(f"effect {e.effect!r} has no implementation")
        return out

    def has(self, effect: str, location: str = "-") -> bool:
        return (effect, location) in self._by_loc

    def with_effects(self, extra: list[EffectInstance] | str) -> FlexibleModel:
        """A new model with more effects; values of the parameters both share are carried over."""
        add = parse_spec(self.robot, extra) if isinstance(extra, str) else list(extra)
        keep = {(e.effect, e.location) for e in add}
        merged = [e for e in self.effects if (e.effect, e.location) not in keep] + add
        from .spec import sort_instances
        out = FlexibleModel(self.robot, sort_instances(self.robot, merged))
        for i, p in enumerate(out.registry.params):
            if p.name in self.registry:
                k = self.registry.index(p.name)
                out.registry.values[i] = self.registry.values[k]
                out.registry.active[i] = self.registry.active[k]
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
        if frame not in ("tracker", "world"):
            raise ValueError(f"frame must be 'tracker' or 'world', got {frame!r}")
        r = self.robot
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.ndim != 2 or q.shape[1] != r.dof:
            raise ValueError(f"q must have shape (N, {r.dof}) for {r.name}, got {q.shape}")
        n = q.shape[0]
        ctx = ctx or Context()
        reg = self.registry
        vals = reg.values if values is None else np.asarray(values, dtype=float)
        if vals.shape != (len(reg),):
            raise ValueError(f"values must have shape ({len(reg)},), got {vals.shape}")
        col = np.full(len(reg), -1)
        if jacobian:
            col[reg.active] = np.arange(int(reg.active.sum()))
        n_act = int(reg.active.sum()) if jacobian else 0

        def pidx(effect: str, loc: str, comp: str) -> int:
            return reg.index(f"{effect}.{loc}.{comp}")

        temp = np.full(n, 20.0) if ctx.temp_c is None else np.asarray(ctx.temp_c, dtype=float)
        time = np.zeros(n) if ctx.time_s is None else np.asarray(ctx.time_s, dtype=float)

        # Gravity wrench (only when a compliance effect is present).
        wrench = None
        pm, pc = r.payload_mass, r.payload_com
        has_payload = self.has("payload")
        if has_payload:
            i_m = pidx("payload", "-", "mass")
            i_c = [pidx("payload", "-", c) for c in "xyz"]
            pm, pc = vals[i_m], vals[i_c]
        mass = np.full(n, pm, dtype=float)
        payload_free = np.ones(n, dtype=bool)
        if ctx.payload_kg is not None:
            given = np.isfinite(ctx.payload_kg)
            mass[given] = np.asarray(ctx.payload_kg)[given]
            payload_free = ~given
        if any(e.effect in ("joint_compliance", "link_compliance") for e in self.effects):
            wrench = self._wrench(q, mass, np.asarray(pc, dtype=float), jacobian and has_payload)

        # Frame state and the elementary factors that carry derivatives.
        R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        p = np.zeros((n, 3))
        jac_ops: list[tuple[bool, Array, Array, list[tuple[int, Array]]]] = []
        joint_axes: list[tuple[bool, Array, Array]] = []

        def const(Rc: Array | None = None, tc: Array | None = None) -> None:
            nonlocal R, p
            if tc is not None:
                p = p + R @ tc
            if Rc is not None:
                R = R @ Rc

        def op(is_rot: bool, axis: Array, value: Array | float, grads: list[tuple[int, Array]]) -> None:
            nonlocal R, p
            v = np.asarray(value, dtype=float)
            grads = [(c, g) for c, g in grads if c >= 0]
            if not grads and not np.any(v):
                return
            ax_i = _ELEMENTARY.get(tuple(axis))
            a = R[:, :, ax_i] if ax_i is not None else R @ axis
            if grads:
                merged: dict[int, Array] = {}
                for c, g in grads:
                    merged[c] = merged.get(c, 0.0) + np.broadcast_to(g, (n,))
                jac_ops.append((is_rot, a.copy(), p.copy(), list(merged.items())))
            if not is_rot:
                p = p + a * (v[:, None] if v.ndim else v)
            elif ax_i is not None:
                # R · Rot(e_i, v) only mixes the two other columns
                j2, k2 = (ax_i + 1) % 3, (ax_i + 2) % 3
                cv, sv = np.cos(v), np.sin(v)
                if v.ndim:
                    cv, sv = cv[:, None], sv[:, None]
                Rj, Rk = R[:, :, j2], R[:, :, k2]
                R = R.copy()
                R[:, :, j2] = Rj * cv + Rk * sv
                R[:, :, k2] = Rk * cv - Rj * sv
            else:
                R = R @ rot_axis(axis, v)

        ones = np.ones(n)

        def six(effect: str, loc: str, comps: tuple[str, ...] = COMPONENTS) -> None:
            for c in comps:
                i = pidx(effect, loc, c)
                op(_KIND[c] == "R", _AX[c], vals[i], [(col[i], ones)])

        # --- tracker segment
        if frame == "tracker":
            Tn = np.asarray(np.linalg.inv(r.T_world_tracker), dtype=float)
            const(Tn[:3, :3], Tn[:3, 3])
            if self.has("tracker_frame"):
                six("tracker_frame", "-")
            if self.has("tracker_drift"):
                for c, comp in zip(("x", "y", "z", "rx", "ry", "rz"), ("vx", "vy", "vz", "wx", "wy", "wz"),
                                   strict=True):
                    i = pidx("tracker_drift", "-", comp)
                    op(_KIND[c] == "R", _AX[c], vals[i] * time, [(col[i], time)])
        const(r.T_world_base[:3, :3], r.T_world_base[:3, 3])

        # --- the chain
        for k, j in enumerate(r.joints):
            nm = j.name
            const(None, j.t_prev_joint)
            if self.has("thermal_expansion", nm):
                L = float(np.linalg.norm(j.t_prev_joint))
                if L > 0:
                    i = pidx("thermal_expansion", nm, "alpha")
                    dT = temp - 20.0
                    op(False, j.t_prev_joint / L, vals[i] * L * dT, [(col[i], L * dT)])
            if self._turned[k]:
                const(j.R_prev_joint, None)
            geo = "rail_geometry" if j.kind == "prismatic" else "link_geometry"
            if self.has(geo, nm):
                six(geo, nm)
            # joint motion Θ(θ)
            th = q[:, k]
            value = th.copy()
            grads: list[tuple[int, Array]] = []
            if self.has("joint_offset", nm):
                i = pidx("joint_offset", nm, "offset")
                value += vals[i]
                grads.append((col[i], np.ones(n)))
            orders: list[int] = []
            if self.has("encoder_eccentricity", nm):
                orders.append(1)
            hi_orders = (parse_int_list(self._by_loc[("joint_harmonic", nm)].opt("orders"), nm)
                         if self.has("joint_harmonic", nm) else [])
            for kk in orders + hi_orders:
                eff = "encoder_eccentricity" if kk == 1 else "joint_harmonic"
                sin_k, cos_k = np.sin(kk * th), np.cos(kk * th)
                ia, ib = pidx(eff, nm, f"sin{kk}"), pidx(eff, nm, f"cos{kk}")
                value += vals[ia] * sin_k + vals[ib] * cos_k
                grads += [(col[ia], sin_k), (col[ib], cos_k)]
            if self.has("joint_error_map", nm):
                inst = self._by_loc[("joint_error_map", nm)]
                K = parse_int_list(inst.opt("knots"), nm)[0]
                H = _hat(th, j.lower, j.upper, K)
                idx = [pidx("joint_error_map", nm, f"k{kk:02d}") for kk in range(K)]
                value += H @ vals[idx]
                grads += [(col[i], H[:, m]) for m, i in enumerate(idx)]
            if self.has("joint_compliance", nm) and wrench is not None:
                i = pidx("joint_compliance", nm, "c")
                coef = np.zeros((n, 6))
                if j.kind == "revolute":
                    coef[:, 3:] = j.axis
                else:
                    coef[:, :3] = j.axis
                wrench_j = self._wrench_at(wrench, k)
                tau = np.einsum("nb,nb->n", coef, wrench_j.F)
                value += vals[i] * tau
                grads.append((col[i], tau))
                grads += self._payload_grads(wrench_j, vals[i] * coef, col, has_payload, jacobian,
                                             payload_free, i_m if has_payload else -1,
                                             i_c if has_payload else [])
            if joint_jacobian:
                joint_axes.append((j.kind == "revolute", R @ j.axis, p.copy()))
            op(j.kind == "revolute", j.axis, value, grads)
            if self.has("axis_wobble", nm):
                # hidden effect (simulator only): the axis tilts, the tilt's direction turning at k·θ
                kk = parse_int_list(self._by_loc[("axis_wobble", nm)].opt("order"), nm)[0]
                ia, ib = pidx("axis_wobble", nm, "a"), pidx("axis_wobble", nm, "b")
                u = np.cross(j.axis, [1.0, 0.0, 0.0] if abs(j.axis[0]) < 0.9 else [0.0, 1.0, 0.0])
                u /= np.linalg.norm(u)
                u2 = np.cross(j.axis, u)
                ck, sk = np.cos(kk * th), np.sin(kk * th)
                op(True, u, vals[ia] * ck + vals[ib] * sk, [(col[ia], ck), (col[ib], sk)])
                op(True, u2, -vals[ia] * sk + vals[ib] * ck, [(col[ia], -sk), (col[ib], ck)])
            # rail shape as a function of the rail position
            if j.kind == "prismatic" and (self.has("rail_straightness", nm) or self.has("rail_local_anomaly", nm)):
                s_pos = 2.0 * (th - j.lower) / (j.upper - j.lower) - 1.0
                comp_val: dict[str, Array] = {c: np.zeros(n) for c in COMPONENTS}
                comp_grads: dict[str, list[tuple[int, Array]]] = {c: [] for c in COMPONENTS}
                if self.has("rail_straightness", nm):
                    inst = self._by_loc[("rail_straightness", nm)]
                    P = parse_int_list(inst.opt("order"), nm)[0]
                    for c in inst.opt("components").split(","):
                        for pw in range(1, P + 1):
                            i = pidx("rail_straightness", nm, f"{c}{pw}")
                            basis = s_pos ** pw
                            comp_val[c] = comp_val[c] + vals[i] * basis
                            comp_grads[c].append((col[i], basis))
                if self.has("rail_local_anomaly", nm):
                    inst = self._by_loc[("rail_local_anomaly", nm)]
                    K = parse_int_list(inst.opt("knots"), nm)[0]
                    H = _hat(th, j.lower, j.upper, K)
                    for c in inst.opt("components").split(","):
                        idx = [pidx("rail_local_anomaly", nm, f"{c}.k{kk:02d}") for kk in range(K)]
                        comp_val[c] = comp_val[c] + H @ vals[idx]
                        comp_grads[c] += [(col[i], H[:, m]) for m, i in enumerate(idx)]
                for c in COMPONENTS:
                    op(_KIND[c] == "R", _AX[c], comp_val[c], comp_grads[c])
            # link deflection D(F) = C F
            if self.has("link_compliance", nm) and wrench is not None:
                inst = self._by_loc[("link_compliance", nm)]
                wrench_j = self._wrench_at(wrench, k)
                for d_i, dname in enumerate(DEFLECTIONS):
                    value_d = np.zeros(n)
                    grads = []
                    coef = np.zeros((n, 6))
                    for d, w in compliance_entries(inst.opt("entries"), inst.label):
                        if d != d_i:
                            continue
                        i = pidx("link_compliance", nm, f"{dname}_{WRENCH[w]}")
                        value_d += vals[i] * wrench_j.F[:, w]
                        grads.append((col[i], wrench_j.F[:, w]))
                        coef[:, w] += vals[i]
                    if not grads:
                        continue
                    grads += self._payload_grads(wrench_j, coef, col, has_payload, jacobian, payload_free,
                                                 i_m if has_payload else -1, i_c if has_payload else [])
                    c = COMPONENTS[d_i]
                    op(_KIND[c] == "R", _AX[c], value_d, grads)

        # --- targets on the flange, then the TCP
        names = r.target_names + ["TCP"]
        local = np.stack([t.p_flange for t in r.targets] + [r.T_flange_tcp[:3, 3]])  # (M, 3)
        local = np.broadcast_to(local, (n,) + local.shape).copy()
        smr_cols: list[tuple[int, int, int]] = []
        for m, t in enumerate(r.targets):
            if self.has("smr_offset", t.name):
                for k3, c in enumerate("xyz"):
                    i = pidx("smr_offset", t.name, c)
                    local[:, m, k3] += vals[i]
                    if col[i] >= 0:
                        smr_cols.append((m, k3, col[i]))
        pts = np.einsum("nij,nmj->nmi", R, local) + p[:, None, :]
        R_tcp = R @ r.T_flange_tcp[:3, :3]
        Jq = None
        if joint_jacobian:
            Jq = np.zeros((n, 6, r.dof))
            tcp = pts[:, -1]
            for k, (is_rot, a, o) in enumerate(joint_axes):
                if is_rot:
                    Jq[:, :3, k] = np.cross(a, tcp - o)
                    Jq[:, 3:, k] = a
                else:
                    Jq[:, :3, k] = a
        if not jacobian:
            return Prediction(pts, names, R_tcp, None, None, Jq)

        # Each elementary factor moves the points by a twist (ω, v) in the root frame: a rotation about axis a
        # through o is (a, o × a), a translation along a is (0, a). A parameter's twist is Σ_op ∂value/∂θ · twist,
        # one batched product; its point columns are ω × p + v, its rotation column ω.
        M = len(names)
        J = np.zeros((n, M, 3, n_act))
        Jr = np.zeros((n, 3, n_act))
        if jac_ops:
            A = np.stack([a for _, a, _, _ in jac_ops], axis=1)  # (N, ops, 3)
            O = np.stack([o for _, _, o, _ in jac_ops], axis=1)
            rot = np.array([is_rot for is_rot, _, _, _ in jac_ops])
            S = np.concatenate([A * rot[None, :, None], np.where(rot[None, :, None], _cross(O, A), A)], axis=-1)
            Xi = np.zeros((n, n_act, 6))
            for k, (_, _, _, gl) in enumerate(jac_ops):
                for ci, g in gl:
                    Xi[:, ci, :] += (g[:, None] if np.ndim(g) else g) * S[:, k, :]
            wx, wy, wz = (Xi[:, None, :, i] for i in range(3))  # (N, 1, P)
            vx, vy, vz = (Xi[:, None, :, 3 + i] for i in range(3))
            px, py, pz = (pts[:, :, None, i] for i in range(3))  # (N, M, 1)
            J[:, :, 0] = wy * pz - wz * py + vx
            J[:, :, 1] = wz * px - wx * pz + vy
            J[:, :, 2] = wx * py - wy * px + vz
            Jr = np.swapaxes(Xi[:, :, :3], 1, 2)
        for m, k3, ci in smr_cols:
            J[:, m, :, ci] += R[:, :, k3]
        return Prediction(pts, names, R_tcp, J, Jr, Jq)

    def clear_cache(self) -> None:
        """Forget the cached gravity wrench (benchmarks that time a cold evaluation)."""
        self._wrench_cache = None

    def _wrench(self, q: Array, mass: Array, com: Array, derivatives: bool) -> Wrench:
        """Gravity wrench of the poses, kept for the next call with the same poses and payload (a solver
        evaluates the same poses again and again)."""
        c = self._wrench_cache
        if c is not None and c[0].shape == q.shape and np.array_equal(c[0], q) and np.array_equal(c[1], mass) \
                and np.array_equal(c[2], com) and (c[3] or not derivatives):
            return c[4]
        w = gravity_wrench(self.robot, nominal_chain(self.robot, q), mass, com, derivatives=derivatives)
        self._wrench_cache = (q.copy(), mass.copy(), com.copy(), derivatives, w)
        return w

    @staticmethod
    def _wrench_at(wrench: Wrench, k: int) -> Wrench:
        """The wrench of link ``k`` alone: F (N, 6), dF_dmass (N, 6), dF_dcom (N, 6, 3)."""
        return Wrench(wrench.F[:, k], wrench.dF_dmass[:, k], wrench.dF_dcom[:, k])

    @staticmethod
    def _payload_grads(wj: Wrench, coef: Array, col: np.ndarray, has_payload: bool, jacobian: bool,
                       payload_free: np.ndarray, i_m: int, i_c: list[int]) -> list[tuple[int, Array]]:
        """∂(Σ_b coef_b F_b)/∂payload for a value that is linear in the wrench."""
        if not (has_payload and jacobian):
            return []
        out = []
        if col[i_m] >= 0:
            out.append((int(col[i_m]), np.einsum("nb,nb->n", coef, wj.dF_dmass) * payload_free))
        for k in range(3):
            if col[i_c[k]] >= 0:
                out.append((int(col[i_c[k]]), np.einsum("nb,nb->n", coef, wj.dF_dcom[:, :, k])))
        return out
