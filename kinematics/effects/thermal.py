"""Thermal growth of a link: the joint's nominal origin offset t_i grows by α_i (T − 20 °C)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .base import Decl, Effect, World, too_short

if TYPE_CHECKING:
    from ..chain import Stage
    from ..measurements import Dataset
    from ..robot import Robot
    from ..spec import EffectInstance

T_REF_C = 20.0
"""Temperature of the nominal geometry [°C]."""
MIN_TEMP_SPAN_K = 1.0
"""The least span of the training data's temperature that identifies an expansion coefficient: steel's 11.7 ppm/K
over 1 K grows a 1 m link by 12 µm, the tracker's noise."""


class ThermalExpansion(Effect):
    """α_i: the linear expansion coefficient of link i, read with the pose's ``temp_c``."""

    name = "thermal_expansion"
    plausible = {"ppm/K": (0.0, 40.0)}
    stage = "placement"
    robot_wide = True
    reads = "temp_c"
    locations_doc = "every joint"
    params_doc = "`alpha` (ppm/K): the joint origin offset grows by α (T − 20 °C), `temp_c` of the pose"

    def locations(self, robot: Robot) -> list[str]:
        return robot.joint_names

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return [Decl("alpha", "ppm/K", 1e6)]

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        t = chain.joint.t_prev_joint
        L = float(np.linalg.norm(t))
        if L > 0:
            chain.term((0, 0), False, t / L, chain.index(inst)[0], L * (chain.temp - T_REF_C))

    def unidentified(self, robot: Robot, inst: EffectInstance, train: Dataset) -> str | None:
        return too_short(train.temp_c, MIN_TEMP_SPAN_K, "the temperature", "{:.2f} K",
                         f"a thermal expansion needs at least {MIN_TEMP_SPAN_K:g} K")

    def draw(self, world: World, inst: EffectInstance, d: Decl, rng: np.random.Generator) -> float:
        return (11.5 + world.magnitude * rng.normal(0, 1.0)) * 1e-6  # steel

    def fd_step(self, d: Decl) -> float:
        return 1e-6
