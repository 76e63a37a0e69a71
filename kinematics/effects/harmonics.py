"""Periodic errors of a revolute joint's transmission: Θ(θ) turns by θ + Σ_k (a_k sin kθ + b_k cos kθ).

Order 1 is the encoder's eccentricity (its own effect, in the ``seed``); orders ≥ 2 the gear's harmonics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SpecError
from .base import Decl, Effect, World, joint_unit, parse_int_list, revolute, short_of_turn

if TYPE_CHECKING:
    from ..chain import Stage
    from ..measurements import Dataset
    from ..robot import Joint, Robot
    from ..spec import EffectInstance


class _Harmonics(Effect):
    """Σ a_k sin kθ + b_k cos kθ over :meth:`orders` (declare and emit shared by the harmonic effects)."""

    stage = "motion"
    locations_doc = "revolute joints"

    def locations(self, robot: Robot) -> list[str]:
        return revolute(robot)

    def orders(self, inst: EffectInstance) -> tuple[int, ...]:
        raise NotImplementedError

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        return [joint_unit(robot, inst.location, f"{f}{k}") for k in self.orders(inst) for f in ("sin", "cos")]

    def unidentified(self, robot: Robot, inst: EffectInstance, train: Dataset) -> str | None:
        """Orders ≥ 2 (gear harmonics): the joint must be exercised over at least one period of the lowest order in
        the training data (:func:`kinematics.effects.base.short_of_turn`), else the harmonic is a curve fitted to a
        stretch of the turn. Order 1, the encoder's eccentricity, is a circle's offset: its range bounds it, and a
        calibration that extrapolates worse with it holds it (:mod:`kinematics.guard`)."""
        low = min(self.orders(inst), default=1)
        return None if low < 2 else short_of_turn(robot, inst.location, train, low, "a harmonic")

    def not_for_use(self, robot: Robot, inst: EffectInstance, train: Dataset) -> str | None:
        """Order 1 too: a calibration carries the eccentricity fitted over a stretch of the turn to the whole of it —
        a quarter turn at least (:data:`kinematics.effects.base.ORDER1_SPAN_DEG`)."""
        return short_of_turn(robot, inst.location, train, min(self.orders(inst), default=1), "a harmonic")

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        idx = chain.index(inst)
        for n, k in enumerate(self.orders(inst)):
            chain.motion_harmonic(idx[2 * n], k, False)
            chain.motion_harmonic(idx[2 * n + 1], k, True)


class EncoderEccentricity(_Harmonics):
    """a₁ sin θ + b₁ cos θ: the encoder disc off its axis."""

    name = "encoder_eccentricity"
    plausible = {"deg": (-0.1, 0.1), "mm": (-0.5, 0.5)}
    params_doc = "`sin1 cos1` (deg): a₁ sin θ + b₁ cos θ"

    def orders(self, inst: EffectInstance) -> tuple[int, ...]:
        return (1,)

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 0.004 * np.radians(1.0)

    def probe(self, joint: Joint) -> tuple[str, dict[str, str]] | None:
        if joint.kind != "revolute":
            return None
        return f"{joint.name} angle, once per turn (eccentricity)", {}


@dataclass(frozen=True)
class HarmonicOptions:
    orders: tuple[int, ...]
    """Harmonic orders k ≥ 2 (cycles per turn)."""


class JointHarmonic(_Harmonics):
    """a_k sin kθ + b_k cos kθ for the chosen orders."""

    name = "joint_harmonic"
    plausible = {"deg": (-0.1, 0.1), "mm": (-0.5, 0.5)}
    defaults = {"orders": "2,3"}
    test_options = "orders=2,3,31"
    params_doc = "`sin{k} cos{k}` (deg) for `orders` (default `2,3`; any order, e.g. `2-5,30`)"

    def parse(self, opts: dict[str, str], where: str) -> HarmonicOptions:
        orders = parse_int_list(opts["orders"], where)
        if not orders or min(orders) < 2:
            raise SpecError(f"{where}: harmonic orders start at 2 (order 1 is encoder_eccentricity)")
        return HarmonicOptions(tuple(orders))

    def orders(self, inst: EffectInstance) -> tuple[int, ...]:
        return inst.config.orders

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 0.0015 * np.radians(1.0)

    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        h0, h1 = opts.harmonic_orders
        return [{"orders": str(k)} for k in range(h0, h1 + 1)]

    def probe(self, joint: Joint) -> tuple[str, dict[str, str]] | None:
        if joint.kind != "revolute":
            return None
        return f"{joint.name} angle, 2–8 cycles per turn", {"orders": "2-8"}

    def merge(self, options: list[dict[str, str]]) -> dict[str, str]:
        orders = {v for o in options for v in o.get("orders", self.defaults["orders"]).split(",")}
        return {"orders": ",".join(sorted(orders, key=lambda s: (len(s), s)))}
