"""A joint's error table: Θ(θ) moves by θ + Σ_k m_k h_k(θ), ``h_k`` piecewise-linear hats over evenly spaced
knots of the joint range (a transmission error that is local, not periodic)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .base import MM, Decl, Effect, World, hat_basis, joint_unit, parse_count

if TYPE_CHECKING:
    from ..chain import Stage
    from ..robot import Joint, Robot
    from ..spec import EffectInstance


@dataclass(frozen=True)
class MapOptions:
    knots: int
    """Number of knots (≥ 2) evenly spaced over the joint range."""


class JointErrorMap(Effect):
    """m_k: the joint's error at knot k, interpolated linearly between knots."""

    name = "joint_error_map"
    plausible = {"deg": (-0.2, 0.2), "mm": (-1.0, 1.0)}
    plausible_about_mean = True
    stage = "motion"
    defaults = {"knots": "9"}
    test_options = "knots=7"
    locations_doc = "every joint"
    params_doc = ("`k00 …` (deg or mm): piecewise-linear table over `knots` (default 9) evenly spaced over the "
                  "joint range")

    def locations(self, robot: Robot) -> list[str]:
        return robot.joint_names

    def parse(self, opts: dict[str, str], where: str) -> MapOptions:
        return MapOptions(parse_count(opts["knots"], where, "knots", 2))

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return [joint_unit(robot, inst.location, f"k{k:02d}") for k in range(inst.config.knots)]

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        j = chain.joint
        H = hat_basis(chain.th, j.lower, j.upper, inst.config.knots)
        for m, i in enumerate(chain.index(inst)):
            chain.motion_term(i, H[:, m])

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 0.002 * np.radians(1.0) if d.rotation else 0.02 * MM

    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        return [{"knots": str(k)} for k in opts.map_knots]

    def probe(self, joint: Joint) -> tuple[str, dict[str, str]] | None:
        if joint.kind != "revolute":
            return None
        return f"{joint.name} angle, local (9-knot map)", {"knots": "9"}
