"""The offset of a target (SMR in its nest) from its nominal point in the flange frame."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .base import MM, Decl, Effect, World, length_or_angle

if TYPE_CHECKING:
    from ..chain import Stage
    from ..robot import Robot
    from ..spec import EffectInstance


class SmrOffset(Effect):
    """δp_s: the target point ``p_s + δp_s`` in the flange frame."""

    name = "smr_offset"
    plausible = {"mm": (-25.0, 25.0)}
    stage = "target"
    rigid = True
    urdf = "cell"
    selection = "no"
    keep_first = 4
    locations_doc = "each target"
    params_doc = "`x y z` (mm) in the flange frame"

    def locations(self, robot: Robot) -> list[str]:
        return robot.target_names

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return [length_or_angle(c, False) for c in "xyz"]

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        m = chain.robot.target_names.index(inst.location)
        for k, i in enumerate(chain.index(inst)):
            chain.local(m, k, i)

    def plausible_range(self, robot: Robot, inst: EffectInstance, d: Decl) -> tuple[float, float] | None:
        """A known nest: within 25 mm of its drawing; an unknown target (solved) may sit anywhere."""
        known = next(t.known for t in robot.targets if t.name == inst.location)
        return super().plausible_range(robot, inst, d) if known else None

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        known = next(t.known for t in world.robot.targets if t.name == inst.location)
        return 0.05 * MM if known else 5 * MM
