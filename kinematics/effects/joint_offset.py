"""The joint's zero: Θ(θ) turns (or slides) by θ + offset."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..transforms import Array, make_T, rot_axis
from .base import MM, Decl, Effect, World, joint_of, joint_unit

if TYPE_CHECKING:
    from ..chain import Stage
    from ..robot import Robot
    from ..spec import EffectInstance


class JointOffset(Effect):
    """A constant added to the joint value."""

    name = "joint_offset"
    plausible = {"deg": (-5.0, 5.0), "mm": (-20.0, 20.0)}
    stage = "motion"
    rigid = True
    urdf = "folded"
    selection = "no"
    keep_first = 1
    locations_doc = "every joint"
    params_doc = "`offset` (deg or mm)"

    def locations(self, robot: Robot) -> list[str]:
        return robot.joint_names

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return [joint_unit(robot, inst.location, "offset")]

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        chain.motion_term(chain.index(inst)[0], 1.0)

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 0.02 * np.radians(1.0) if d.rotation else 0.2 * MM

    def urdf_transform(self, robot: Robot, inst: EffectInstance, values: Array) -> Array:
        j = joint_of(robot, inst.location)
        off = float(values[0])
        if j.kind == "revolute":
            return make_T(rot_axis(j.axis, np.array(off)), np.zeros(3))
        return make_T(np.eye(3), j.axis * off)
