"""A hidden effect for the simulator only (outside the model vocabulary): the joint's axis tilts by a small
angle whose direction turns at ``order`` times the joint angle (an elliptical bearing race). The diagnosis
must call a gap it makes ``unexplained`` or at best partly explained — never a vocabulary effect at the floor.

    after Θ(θ):  Rot(u, a cos kθ + b sin kθ) · Rot(u₂, −a sin kθ + b cos kθ)     u ⊥ axis, u₂ = axis × u
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .base import Decl, Effect, World, parse_count, revolute

if TYPE_CHECKING:
    from ..chain import Stage
    from ..robot import Robot
    from ..spec import EffectInstance


def turning_tilt(chain: Stage, rank: int, u: np.ndarray, u2: np.ndarray, idx: np.ndarray, c: np.ndarray,
                 s: np.ndarray) -> None:
    """Rot(u, a c + b s) · Rot(u₂, −a s + b c), keys ``(rank, 0)`` and ``(rank, 1)``, (a, b) the parameters ``idx``:
    a tilt (a, b) whose direction turns with the angle whose cos and sin (N,) are ``c`` and ``s``."""
    ia, ib = idx
    chain.term((rank, 0), True, u, ia, c)
    chain.term((rank, 0), True, u, ib, s)
    chain.term((rank, 1), True, u2, ia, -s)
    chain.term((rank, 1), True, u2, ib, c)


@dataclass(frozen=True)
class WobbleOptions:
    order: int
    """Turns of the tilt's direction per turn of the joint."""


class AxisWobble(Effect):
    name = "axis_wobble"
    stage = "after"
    hidden = True
    defaults = {"order": "2"}
    locations_doc = "revolute joints"
    params_doc = "`a b` (deg): tilt of the axis turning at `order` × θ (simulator only)"

    def locations(self, robot: Robot) -> list[str]:
        return revolute(robot)

    def parse(self, opts: dict[str, str], where: str) -> WobbleOptions:
        return WobbleOptions(parse_count(opts["order"], where, "order", 1))

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return [Decl("a", "deg", float(np.degrees(1.0)), True), Decl("b", "deg", float(np.degrees(1.0)), True)]

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        axis = chain.joint.axis
        u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        u2 = np.cross(axis, u)
        k = inst.config.order
        turning_tilt(chain, 5, u, u2, chain.index(inst), np.cos(k * chain.th), np.sin(k * chain.th))

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 0.004 * np.radians(1.0)
