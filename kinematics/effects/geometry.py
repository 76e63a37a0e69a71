"""ΔA_i: a small rigid offset of a joint's placement, ``Tx(x) Ty(y) Tz(z) Rx(rx) Ry(ry) Rz(rz)``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..transforms import Array, make_T, rot_axis
from .base import COMPONENTS, MM, Decl, Effect, World, axis_of, emit_offset, offset_decls, prismatic, revolute

if TYPE_CHECKING:
    from ..chain import Stage
    from ..robot import Robot
    from ..spec import EffectInstance


class _Geometry(Effect):
    stage = "geometry"
    rigid = True
    urdf = "folded"
    selection = "no"

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return offset_decls()

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        emit_offset(chain, inst)

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 0.02 * np.radians(1.0) if d.rotation else 0.3 * MM

    def urdf_transform(self, robot: Robot, inst: EffectInstance, values: Array) -> Array:
        C = np.eye(4)
        for c in range(3):
            C[:3, 3] += C[:3, :3] @ axis_of(c) * values[c]
        for c in range(3, 6):
            C[:3, :3] = C[:3, :3] @ rot_axis(axis_of(c), np.array(values[c]))
        return make_T(C[:3, :3], C[:3, 3])


class LinkGeometry(_Geometry):
    """ΔA of a revolute joint's link."""

    name = "link_geometry"
    plausible = {"mm": (-10.0, 10.0), "deg": (-1.0, 1.0)}
    keep_first = 3
    locations_doc = "revolute joints"
    params_doc = "`x y z` (mm), `rx ry rz` (deg): ΔA, applied `Tx Ty Tz Rx Ry Rz`"

    def locations(self, robot: Robot) -> list[str]:
        return revolute(robot)


class RailGeometry(_Geometry):
    """ΔA of a prismatic joint (the rail's placement)."""

    name = "rail_geometry"
    plausible = {"mm": (-10.0, 10.0), "deg": (-1.0, 1.0)}
    keep_first = 2
    locations_doc = "prismatic joints (`e1`)"
    params_doc = "`x y z` (mm), `rx ry rz` (deg): ΔA of the rail"

    def locations(self, robot: Robot) -> list[str]:
        return prismatic(robot)


__all__ = ["COMPONENTS", "LinkGeometry", "RailGeometry"]
