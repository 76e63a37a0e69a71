"""The tracker's placement in the cell and its slow drift over a collection.

    T_tracker_world(t) = T_nominal · ΔT(x, y, z, rx, ry, rz) · exp(t · ξ_drift)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..transforms import Array, pose_to_T
from .base import COMPONENTS, DEG, MM, Decl, Effect, World, axis_of, emit_offset, offset_decls, too_short

MIN_TIME_SPAN_S = 600.0
"""The least span of the training data's clock that identifies a tracker drift."""

if TYPE_CHECKING:
    from ..chain import Stage
    from ..measurements import Dataset
    from ..model import FlexibleModel
    from ..robot import Robot
    from ..spec import EffectInstance


class TrackerFrame(Effect):
    """ΔT: the offset of T_tracker_world from the cell's placement, applied ``Tx Ty Tz Rx Ry Rz``."""

    name = "tracker_frame"
    stage = "tracker"
    rigid = True
    urdf = "cell"
    selection = "no"
    keep_first = 0
    locations_doc = "`-`"
    params_doc = "`x y z` (mm), `rx ry rz` (deg): offset of T_tracker_world from the cell's placement"

    def locations(self, robot: Robot) -> list[str]:
        return ["-"]

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return offset_decls()

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        emit_offset(chain, inst)

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        big = not world.robot.tracker_known  # a tracker set up anywhere, found by registration
        if d.rotation:
            return (10 if big else 0.5) * np.radians(1.0)
        return (200 if big else 20) * MM


class TrackerDrift(Effect):
    """The tracker frame drifting at a constant twist ξ over the collection's clock ``time_s``."""

    name = "tracker_drift"
    plausible = {"mm/h": (-1.0, 1.0), "deg/h": (-0.05, 0.05)}
    stage = "tracker"
    reads = "time_s"
    locations_doc = "`-`"
    params_doc = "`vx vy vz` (mm/h), `wx wy wz` (deg/h): tracker frame drift × `time_s`"

    def locations(self, robot: Robot) -> list[str]:
        return ["-"]

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return ([Decl(c, "mm/h", 1000.0 * 3600.0) for c in ("vx", "vy", "vz")]
                + [Decl(c, "deg/h", DEG * 3600.0, True) for c in ("wx", "wy", "wz")])

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        for c, i in enumerate(chain.index(inst)):
            chain.term((1, c), c >= 3, axis_of(c), i, chain.time)

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return (0.0005 * np.radians(1.0) if d.rotation else 0.03 * MM) / 3600.0

    def unidentified(self, robot: Robot, inst: EffectInstance, train: Dataset) -> str | None:
        return too_short(train.time_s, MIN_TIME_SPAN_S, "the time", "{:.0f} s",
                         f"a drift needs at least {MIN_TIME_SPAN_S / 60:g} min")

    def fd_step(self, d: Decl) -> float:
        return 1e-8


def T_world_tracker(model: FlexibleModel) -> Array:
    """``T_world_tracker`` (4, 4) of the model's tracker frame (drift at t = 0)."""
    r = model.robot
    T_tw = np.linalg.inv(r.T_world_tracker)
    if model.has(TrackerFrame.name):
        reg = model.registry
        it = reg.select(TrackerFrame.name, "-")
        T_tw = T_tw @ pose_to_T(reg.values[it[:3]], reg.values[it[3:]])
    return np.asarray(np.linalg.inv(T_tw), dtype=float)


__all__ = ["COMPONENTS", "TrackerDrift", "TrackerFrame", "T_world_tracker"]
