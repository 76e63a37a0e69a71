"""Gravity deflections: a joint turning under its load torque, a link bending under the wrench it carries.

    Θ_i(θ) turns by … + c_i τ_i                  τ_i the wrench component about (along) the joint axis
    D_i(F_i) = Tx Ty Tz Rx Ry Rz of d = C_i F_i   C_i a 6×6 compliance (any entries)

F_i is the gravity wrench link i carries (:mod:`kinematics.gravity`), so both are bilinear in the compliance
and the payload: the chain linearises the payload's part at the current values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .base import DEFLECTIONS, DEG, MM, WRENCH, Decl, Effect, World, axis_of, compliance_entries, joint_of

if TYPE_CHECKING:
    from ..chain import Stage
    from ..robot import Joint, Robot
    from ..spec import EffectInstance


def _load_axis(joint: Joint) -> np.ndarray:
    """(6,) the wrench component a joint's compliance reads: the moment about, or force along, its axis."""
    coef = np.zeros(6)
    if joint.kind == "revolute":
        coef[3:] = joint.axis
    else:
        coef[:3] = joint.axis
    return coef


class JointCompliance(Effect):
    """c_i: the joint's deflection per unit load torque (or force, on a prismatic joint)."""

    name = "joint_compliance"
    plausible = {"deg/(kN·m)": (0.0, 200.0), "mm/kN": (0.0, 50.0)}
    """Up to a small cobot's wrist (3e-3 rad/(N·m)); a KR360's joints: ~0.05 deg/(kN·m)."""
    stage = "motion"
    needs_wrench = True
    locations_doc = "every joint"
    params_doc = ("`c` (deg/(kN·m), or mm/kN on a prismatic joint): deflection about the axis ∝ the load "
                  "torque")

    def locations(self, robot: Robot) -> list[str]:
        return robot.joint_names

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        if joint_of(robot, inst.location).kind == "revolute":
            return [Decl("c", "deg/(kN·m)", DEG * 1e3, True, lower=0.0)]
        return [Decl("c", "mm/kN", 1e6, lower=0.0)]

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        chain.load_terms(chain.MOTION, [(chain.index(inst)[0], _load_axis(chain.joint))])

    def draw(self, world: World, inst: EffectInstance, d: Decl, rng: np.random.Generator) -> float:
        j = joint_of(world.robot, inst.location)
        assert world.typical_wrench is not None
        w = world.typical_wrench[world.robot.joint_names.index(j.name)]
        tau = float(w @ _load_axis(j))
        target = 0.6e-3 if j.kind == "revolute" else 0.05 * MM  # deflection at typical load
        # a joint whose axis carries (almost) no gravity load (a vertical first axis, a rail along the floor, a
        # flange axis through the payload) is drawn as stiff as if it carried a tenth of its link's typical load:
        # not target / ~0, which twisted the TCP by tens of degrees under any small load that axis did get
        floor = 0.1 * float(np.linalg.norm(w[3:] if j.kind == "revolute" else w[:3]))
        return world.magnitude * rng.uniform(0.5, 1.5) * target / max(abs(tau), floor, 1e-6)

    def fd_step(self, d: Decl) -> float:
        return 1e-3 / d.scale

    def probe(self, joint: Joint) -> tuple[str, dict[str, str]] | None:
        return f"gravity torque at {joint.name}", {}


_EYE6 = np.eye(6)
_EYE6.flags.writeable = False
_UNIT = tuple(_EYE6)
"""The unit wrench components (fx … mz), read-only."""


def _compliance_unit(d: int, w: int) -> tuple[str, float]:
    num, s_num = ("mm", 1000.0) if d < 3 else ("deg", DEG)
    den, s_den = ("kN", 1e-3) if w < 3 else ("kN·m", 1e-3)
    return f"{num}/{den}", s_num / s_den


@dataclass(frozen=True)
class ComplianceOptions:
    entries: tuple[tuple[int, int], ...]
    """(deflection index, wrench index) of each entry of C_i."""


class LinkCompliance(Effect):
    """C_i's chosen entries: the link deflection ``d = C_i F_i``."""

    name = "link_compliance"
    plausible = {"mm/kN": (-50.0, 50.0), "deg/(kN·m)": (-200.0, 200.0), "deg/kN": (-200.0, 200.0),
                 "mm/(kN·m)": (-50.0, 50.0)}
    stage = "deflection"
    defaults = {"entries": "diag"}
    needs_wrench = True
    selection = "parameter"
    test_options = "entries=all"
    locations_doc = "every joint"
    params_doc = ("`{tx..rz}_{fx..mz}` entries of the 6×6 compliance: `entries=diag` (default), `all`, or a list "
                  "like `ry_my,rx_mx`; units mm/kN, mm/(kN·m), deg/kN, deg/(kN·m)")

    def locations(self, robot: Robot) -> list[str]:
        return robot.joint_names

    def parse(self, opts: dict[str, str], where: str) -> ComplianceOptions:
        return ComplianceOptions(tuple(compliance_entries(opts["entries"], where)))

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        out = []
        for d, w in inst.config.entries:
            unit, scale = _compliance_unit(d, w)
            out.append(Decl(f"{DEFLECTIONS[d]}_{WRENCH[w]}", unit, scale, d >= 3))
        return out

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        idx = chain.index(inst)
        for d_i in range(6):
            pairs = [(idx[n], _UNIT[w]) for n, (d, w) in enumerate(inst.config.entries) if d == d_i]
            if pairs:
                chain.load_terms((0, d_i), pairs, d_i >= 3, axis_of(d_i))

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        assert world.typical_wrench is not None
        d_name, w_name = d.component.split("_")
        target = 0.1e-3 if DEFLECTIONS.index(d_name) >= 3 else 0.05 * MM
        k = world.robot.joint_names.index(inst.location)
        w = world.typical_wrench[k]
        c = WRENCH.index(w_name)
        # a wrench component the nominal load never has (a moment about the flange axis through the payload, a
        # force along a vertical first axis) is drawn as if it carried 1 % of its kind's load on that link, not
        # target / ~0: a truth's payload or other effects give it some load, and the TCP turned by tens of degrees
        floor = 0.01 * float(np.linalg.norm(w[3:] if c >= 3 else w[:3]))
        return target / max(w[c], floor, 1e-6)

    def fd_step(self, d: Decl) -> float:
        return 1e-3 / d.scale

    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        return [{"entries": f"{d}_{w}"} for d in DEFLECTIONS for w in WRENCH]

    def probe(self, joint: Joint) -> tuple[str, dict[str, str]] | None:
        return f"gravity load on link {joint.name} (any direction)", {"entries": "all"}

    def merge(self, options: list[dict[str, str]]) -> dict[str, str]:
        entries = {v for o in options for v in o.get("entries", self.defaults["entries"]).split(",")}
        if "all" in entries or len(entries) >= 36:
            return {"entries": "all"}
        return {"entries": ",".join(sorted(entries, key=lambda s: (len(s), s)))}
