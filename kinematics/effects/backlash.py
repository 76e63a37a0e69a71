"""Backlash and lost motion: a joint without an output-side encoder lands half its backlash short of the command,
on the side it came from.

    Θ_i(θ) turns (slides) by … − d_i · b_i / 2        d_i = sign of the joint's last move before the pose

The motor-side encoder reaches the commanded value; the gear's output lags behind the motor by half the play
(measured from the middle of the band, which the joint offset holds): coming from below (``d = +1``) it stops
``b/2`` low, coming from above (``d = −1``) ``b/2`` high. ``b`` [deg, or mm on a prismatic joint (a rail's rack and
pinion)] is the whole lost motion: the gear's play plus the hysteresis of its flanks and bearings under a small
load (a torsional hysteresis, the "lost motion" of reducer data sheets, shows as the same two-sided step).

The direction ``d`` comes from the collection order (:func:`approach`): each pose's joint value against the
previous pose's, in the order of the pose set — the file's order of poses, or ``time_s`` where the file has it;
a joint that does not move between two poses keeps the direction of its last move. The first pose has no pose
before it unless the simulator is told the configuration before it (``q_before``): its direction is unknown
(``d = 0``, the middle of the band) for the model and for the simulator alike, and so is any joint's until it first
moves. A prediction without a collection order (a pose file to predict or compensate) is the middle of the band.

Sizes (the simulator's truth): b ≈ 0.008° (0.5 arcmin) at every revolute joint — the lost motion of a KR360's RV
reducers and of a UR10's harmonic drives is specified at ≤ 1 arcmin —, 0.02 mm on a rail. A joint under a steady
gravity torque keeps its gear on one flank and shows less (the model does not know: the diagnosis decides).
The seed paper's robots add output-side (secondary) encoders for exactly this; a robot without them needs it.

Not in the ``full`` preset: a pose set designed for a model (``cockpit poses --model full``) has no collection
order yet, and the effect's Jacobian is zero without one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..transforms import Array
from .base import MM, Decl, Effect, World, joint_unit

if TYPE_CHECKING:
    from ..chain import Stage
    from ..measurements import Dataset
    from ..robot import Joint, Robot
    from ..spec import EffectInstance

MIN_MOVE = 1e-9
"""A smaller change of a joint's value between two poses [rad | m] is no move (the file's values repeat exactly)."""
MIN_EACH_SIDE = 5
"""Training poses approached from each side that identify a joint's backlash."""


def approach(q: Array, order: np.ndarray | None = None, q_before: Array | None = None) -> Array:
    """(N, dof) per pose and joint the sign of the joint's last move before the pose (+1 up, −1 down, 0 unknown),
    the poses ``q`` (N, dof) [rad | m] visited in ``order`` (indices into ``q``; default as given), after the
    configuration ``q_before`` (dof,) when it is known (else the first pose's direction is unknown)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n, dof = q.shape
    seq_idx = np.arange(n) if order is None else np.asarray(order, dtype=int)
    seq = q[seq_idx]
    if n == 0:
        return np.zeros((0, dof))
    first = seq[:1] if q_before is None else np.asarray(q_before, dtype=float).reshape(1, dof)
    step = seq - np.vstack([first, seq[:-1]])
    sign = np.where(np.abs(step) > MIN_MOVE, np.sign(step), 0.0)
    # a joint that does not move keeps the direction of its last move: carry the last nonzero sign forward
    last = np.maximum.accumulate(np.where(sign != 0, np.arange(n)[:, None], -1), axis=0)
    carried = np.where(last >= 0, sign[np.maximum(last, 0), np.arange(dof)], 0.0)
    out = np.empty_like(carried)
    out[seq_idx] = carried
    return out


class Backlash(Effect):
    """b_i: the lost motion of joint i, the joint landing ∓ b/2 off by the direction of its last move."""

    name = "backlash"
    plausible = {"deg": (0.0, 0.1), "mm": (0.0, 0.5)}
    """Up to 6 arcmin (a worn spur train). Never negative: a joint that lands past the command on the side it moved
    to is not playing in its gear (UR10 series C fitted −0.002° ± 0.00004° at the shoulder: a stand-in, refused)."""
    stage = "motion"
    in_full = False
    locations_doc = "every joint"
    params_doc = ("`b` (deg or mm): lost motion; the joint lands −d·b/2 off, d = ±1 the direction of its last "
                  "move in the collection order (`time_s`, else the file's order; 0 for the first pose)")

    def locations(self, robot: Robot) -> list[str]:
        return robot.joint_names

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return [joint_unit(robot, inst.location, "b")]

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        d = chain.direction
        chain.motion_term(chain.index(inst)[0], -0.5 * d if np.any(d) else 0.0)

    def draw(self, world: World, inst: EffectInstance, d: Decl, rng: np.random.Generator) -> float:
        size = np.radians(0.008) if d.rotation else 0.02 * MM
        return world.magnitude * rng.uniform(0.5, 1.5) * size

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return np.radians(0.008) if d.rotation else 0.02 * MM

    def unidentified(self, robot: Robot, inst: EffectInstance, train: Dataset) -> str | None:
        """The training poses must reach the joint from both sides, at least :data:`MIN_EACH_SIDE` times each
        (else the step is a constant the joint offset takes)."""
        k = robot.joint_names.index(inst.location)
        d = None if train.direction is None else train.direction[:, k]
        up, down = (0, 0) if d is None else (int(np.sum(d > 0)), int(np.sum(d < 0)))
        if min(up, down) < MIN_EACH_SIDE:
            return (f"{inst.location} is approached {up} times from below and {down} times from above in the "
                    f"training data (in their collection order); backlash needs at least {MIN_EACH_SIDE} of each")
        return None

    def probe(self, joint: Joint) -> tuple[str, dict[str, str]] | None:
        return f"{joint.name} direction of approach (backlash)", {}

    def fd_step(self, d: Decl) -> float:
        return 1e-6


__all__ = ["Backlash", "approach"]
