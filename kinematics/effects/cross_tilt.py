"""A hidden effect for the simulator only (outside the model vocabulary): a joint's axis tilts with *another*
joint's angle — a dress pack (the hose package from the base along the arm) that pulls on the first axis' bearing
as the forearm folds. The diagnosis must call a gap it makes ``unexplained`` or at best partly explained, and place
what is left at the joint whose angle carries it (``by``).

    after Θ_i(θ_i):  Rot(x, a cos kθ_j + b sin kθ_j) · Rot(y, −a sin kθ_j + b cos kθ_j)      j = ``by``, k = ``order``

x, y ⊥ joint i's axis (the error-motion frame of :mod:`kinematics.effects.error_motion`). Why no effect of the
vocabulary holds it: a function of θ_j right before joint j is an error motion of j (or its transmission error),
but joint i < j sits upstream, with the joints between them moving in between; and a tilt at twice θ_j is not a
form of the gravity load that a compliance at i reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import SpecError
from .base import DEG, Decl, Effect, World, parse_count, revolute
from .error_motion import frame
from .wobble import turning_tilt

if TYPE_CHECKING:
    from ..chain import Stage
    from ..robot import Robot
    from ..spec import EffectInstance


@dataclass(frozen=True)
class CrossOptions:
    by: str
    """The joint whose angle drives the tilt."""
    order: int
    """Cycles of the tilt per turn of that joint."""


class CrossTilt(Effect):
    name = "cross_tilt"
    stage = "after"
    hidden = True
    defaults = {"by": "", "order": "2"}
    test_options = "by=q3;order=2"
    locations_doc = "revolute joints"
    params_doc = "`a b` (deg): tilt of the axis at `order` × the angle of joint `by` (simulator only)"

    def locations(self, robot: Robot) -> list[str]:
        return revolute(robot)

    def parse(self, opts: dict[str, str], where: str) -> CrossOptions:
        return CrossOptions(opts["by"].strip(), parse_count(opts["order"], where, "order", 1))

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        by = inst.config.by
        if by not in robot.joint_names:
            raise SpecError(f"{self.name}@{inst.location}: by must name a joint of {robot.name} "
                            f"({', '.join(robot.joint_names)}), got {by!r}")
        return [Decl("a", "deg", DEG, True), Decl("b", "deg", DEG, True)]

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        x, y, _ = frame(chain.joint.axis)
        th = inst.config.order * chain.q[:, chain.robot.joint_names.index(inst.config.by)]
        turning_tilt(chain, 6, x, y, chain.index(inst), np.cos(th), np.sin(th))

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 0.004 * np.radians(1.0)
