"""Joint error motions (ISO 230-7): a revolute joint's bearing moves its axis radially and axially and tilts it,
each error motion a function of the joint angle with a few orders per turn.

In the joint's fixed (stator) frame — after its placement ΔA, before it turns::

    Tx(δx(θ)) · Ty(δy(θ)) · Tz(δz(θ)) · Rx(εa(θ)) · Ry(εb(θ)) · Θ(θ)        axes of the error-motion frame

The error-motion frame: z along the joint axis, x the first axis of the joint frame perpendicular to it, y = z × x
(a joint turning about its frame's z: the frame's own x, y). δx, δy [m] are the radial error motion, δz [m] the
axial, εa, εb [rad] the tilt about x and y. Each is a sum over the ``orders`` k (cycles per turn, ≥ 1)::

    k ≥ 2:  δx = x_sin{k} sin kθ + x_cos{k} cos kθ, and likewise y, z, a (εa), b (εb)       10 parameters
    k = 1:  radial and tilt keep only their counter-rotating part,
            δx = x_cos1 cos θ + x_sin1 sin θ,   δy = x_sin1 cos θ − x_cos1 sin θ   (a_… likewise εa, εb),
            axial δz = z_sin1 sin θ + z_cos1 cos θ                                                6 parameters

Parameters in mm (x, y, z) and deg (a, b); ``motions`` (default ``radial,axial,tilt``) selects which are modelled.

What the rest of the vocabulary already says, so left out (the fit could not tell them apart):

- order 0, a constant offset or tilt of the axis: the joint's rigid placement (``link_geometry`` at the joint);
- the co-rotating part of radial and tilt order 1, δ(θ) = Rot(θ) v: a constant offset in the turning frame,
  which the next link's geometry (or, after the last joint, the targets' offsets) holds exactly.

What stays: the counter-rotating part of order 1 (δ = Rot(−θ) v; the simulator's ``axis_wobble`` at order 2 — a
tilt whose direction turns at twice the joint angle in the turning frame turns back once per turn in the fixed
one — is exactly this tilt), the axial order 1, and both parts of every order ≥ 2. The encoder's eccentricity
(``encoder_eccentricity``: order 1 of the motion *about* the axis) and the gear's harmonics (``joint_harmonic``)
turn the joint; these move and tilt its axis: other directions, which the tests check are told apart.

Sizes (the simulator's truth, σ of each order-1 coefficient, 1/k of it at order k): radial 5 µm, axial 2.5 µm
and tilt 0.003° on a UR10 (harmonic drives on small cross-roller bearings), scaled with the robot's reach
(radial and axial ∝ reach, tilt ∝ 1/reach): a KR360's slewing and wrist bearings 11 µm, 5 µm and 0.0014°.

Not in the ``full`` preset: 16 parameters per joint at the default orders, of µm size — a model of every effect at
every joint would carry 96 of them; the diagnosis proposes it where the data show it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SpecError
from ..transforms import Array
from .base import DEG, Decl, Effect, World, parse_int_list, revolute, short_of_turn

if TYPE_CHECKING:
    from ..chain import Stage
    from ..measurements import Dataset
    from ..robot import Joint, Robot
    from ..spec import EffectInstance

MOTIONS = {"radial": ("x", "y"), "axial": ("z",), "tilt": ("a", "b")}
"""Each error motion and its directions in the error-motion frame."""
DIRECTIONS = ("x", "y", "z", "a", "b")
REF_REACH = 1.8
"""[m] the reach (sum of the joints' origin offsets) the sizes are given for: a UR10's."""


@dataclass(frozen=True)
class MotionOptions:
    orders: tuple[int, ...]
    """Cycles per turn k ≥ 1."""
    directions: tuple[str, ...]
    """The modelled directions of :data:`DIRECTIONS` (from ``motions``)."""


def frame(axis: Array) -> tuple[Array, Array, Array]:
    """The error-motion frame's x, y, z (3,) each, in the joint frame: z the axis, x the first of the joint frame's
    axes perpendicular to it (made exactly so), y = z × x."""
    z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    e = next(v for v in np.eye(3) if abs(v @ z) < 0.9)
    x = e - (e @ z) * z
    x /= np.linalg.norm(x)
    return x, np.cross(z, x), z


def _components(cfg: MotionOptions) -> list[tuple[str, int]]:
    """(direction, order) of every coefficient pair, in declare order (order 1 of y and b ride on x and a)."""
    return [(d, k) for k in cfg.orders for d in cfg.directions if not (k == 1 and d in ("y", "b"))]


class JointErrorMotion(Effect):
    """Radial, axial and tilt error motions of a revolute joint's axis, orders per turn as set."""

    name = "joint_error_motion"
    plausible = {"mm": (-0.1, 0.1), "deg": (-0.03, 0.03)}
    """A precision bearing's run-out is µm; 0.1 mm or 0.03° is a damaged or loose one."""
    stage = "geometry"
    in_full = False
    defaults = {"orders": "1,2", "motions": "radial,axial,tilt"}
    test_options = "orders=1,2,3"
    locations_doc = "revolute joints"
    params_doc = ("`{x,y,z}_{sin,cos}{k}` (mm): radial (x, y ⊥ the axis) and axial (z) error motion, "
                  "`{a,b}_{sin,cos}{k}` (deg): tilt, for `orders` (default `1,2`; order 1 only its "
                  "counter-rotating part, y and b following x and a) of `motions` (default `radial,axial,tilt`)")

    def locations(self, robot: Robot) -> list[str]:
        return revolute(robot)

    def parse(self, opts: dict[str, str], where: str) -> MotionOptions:
        orders = parse_int_list(opts["orders"], where)
        if not orders or min(orders) < 1:
            raise SpecError(f"{where}: error-motion orders start at 1 (order 0 is the joint's link_geometry)")
        chosen = [m.strip() for m in opts["motions"].split(",")]
        for m in chosen:
            if m not in MOTIONS:
                raise SpecError(f"{where}: motion {m!r} is not one of {', '.join(MOTIONS)}")
        dirs = tuple(d for d in DIRECTIONS if any(d in MOTIONS[m] for m in chosen))
        return MotionOptions(tuple(orders), dirs)

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        out = []
        for d, k in _components(inst.config):
            rot = d in ("a", "b")
            unit, scale = ("deg", DEG) if rot else ("mm", 1000.0)
            out += [Decl(f"{d}_{f}{k}", unit, scale, rot) for f in ("sin", "cos")]
        return out

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        x, y, z = frame(chain.joint.axis)
        axes = {"x": (0, False, x), "y": (1, False, y), "z": (2, False, z), "a": (3, True, x), "b": (4, True, y)}
        idx = iter(chain.index(inst))
        for d, k in _components(inst.config):
            i_sin, i_cos = next(idx), next(idx)
            c, rot, ax = axes[d]
            chain.harmonic((1, c), rot, ax, i_sin, k, False)
            chain.harmonic((1, c), rot, ax, i_cos, k, True)
            if k == 1 and d in ("x", "a"):  # the counter-rotating partner: y (b) = sin1 · cos θ − cos1 · sin θ
                c2, _, ax2 = axes["y" if d == "x" else "b"]
                chain.harmonic((1, c2), rot, ax2, i_sin, 1, True)
                chain.harmonic((1, c2), rot, ax2, i_cos, -1, False)

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        r = world.robot
        s = sum(float(np.linalg.norm(j.t_prev_joint)) for j in r.joints) / REF_REACH
        k = int(d.component.split("_")[1][3:])
        size = {"x": 5e-6 * s, "y": 5e-6 * s, "z": 2.5e-6 * s}.get(d.component[0], np.radians(0.003) / s)
        return size / k

    def unidentified(self, robot: Robot, inst: EffectInstance, train: Dataset) -> str | None:
        """The joint must be exercised over one period of the lowest order ≥ 2 in the training data, or a quarter
        turn for order 1 (:func:`kinematics.effects.base.short_of_turn`), else the motion is a curve on a stretch
        of the turn that the geometry and the joint offset take."""
        return short_of_turn(robot, inst.location, train, min(inst.config.orders), "an error motion")

    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        return [{"orders": str(k)} for k in (1, 2, 3)]

    def probe(self, joint: Joint) -> tuple[str, dict[str, str]] | None:
        if joint.kind != "revolute":
            return None
        return f"{joint.name} angle, its axis moving or tilting (error motion, orders 1–2)", {"orders": "1,2"}

    def merge(self, options: list[dict[str, str]]) -> dict[str, str]:
        orders = {k for o in options for k in parse_int_list(o.get("orders", self.defaults["orders"]), self.name)}
        motions = {v.strip() for o in options for v in o.get("motions", self.defaults["motions"]).split(",")}
        return {"orders": ",".join(map(str, sorted(orders))), "motions": ",".join(m for m in MOTIONS if m in motions)}

    def fd_step(self, d: Decl) -> float:
        return 1e-6
