"""The payload: its mass and centre of mass, which load every link (it acts through the gravity wrench only)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .base import MM, Decl, Effect, World

if TYPE_CHECKING:
    from ..robot import Robot
    from ..spec import EffectInstance


class Payload(Effect):
    """Mass [kg] and centre of mass (flange frame) of what the robot carries, starting at the cell's values."""

    name = "payload"
    plausible = {"kg": (-2000.0, 2000.0), "mm": (-2000.0, 2000.0)}
    stage = "load"
    urdf = "cell"
    selection = "no"
    locations_doc = "`-`"
    params_doc = "`mass` (kg), `x y z` centre of mass (mm) in the flange frame"

    def locations(self, robot: Robot) -> list[str]:
        return ["-"]

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return [Decl("mass", "kg", 1.0, nominal=robot.payload_mass, lower=0.0)] + [
            Decl(c, "mm", 1000.0, nominal=float(robot.payload_com[k])) for k, c in enumerate("xyz")]

    def payload(self, inst: EffectInstance) -> tuple[str, tuple[str, str, str]]:
        return "mass", ("x", "y", "z")

    def draw(self, world: World, inst: EffectInstance, d: Decl, rng: np.random.Generator) -> float:
        if d.component == "mass":
            return d.nominal * (1 + world.magnitude * rng.normal(0, 0.02))
        return d.nominal + world.magnitude * rng.normal(0, 5 * MM)

    def fd_step(self, d: Decl) -> float:
        return 1e-3
