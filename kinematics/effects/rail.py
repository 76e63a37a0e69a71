"""The rail's shape as a function of its position: Tx..Rz of Σ_p a_cp s^p + Σ_k m_ck h_k(e1).

``s`` is the rail position scaled to [−1, 1], ``h_k`` piecewise-linear hats over evenly spaced knots of the
rail: a smooth bow (straightness) and local steps or bumps (a joint between rail sections).

The local table's knots are tied to zero by a Gaussian prior of σ ``sigma`` [mm] (rotations: the angle that moves a
point 1 m away by σ), which the diagnosis chooses by cross-validation: a rail is straight but where it is not, and
a 126-unknown table over 200 poses fitted free (σ = 0) loses on new poses what it gains on a bump the data show
clearly (the 0.15 mm bump over 400 mm of issue 24: log10 p = −40, and a cross-validated RMS 2 % worse than none).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SpecError
from ..params import Penalty
from .base import (
    COMPONENTS,
    MM,
    Decl,
    Effect,
    World,
    axis_of,
    hat_basis,
    offset_decls,
    parse_components,
    parse_count,
    prismatic,
)
from .transmission import _number

if TYPE_CHECKING:
    from ..chain import Stage
    from ..robot import Robot
    from ..spec import EffectInstance


class _RailShape(Effect):
    stage = "after"
    locations_doc = "prismatic joints"

    def locations(self, robot: Robot) -> list[str]:
        return prismatic(robot)

    def basis(self, chain: Stage, inst: EffectInstance) -> np.ndarray:
        """(N, b) the shape's basis per component at the poses."""
        raise NotImplementedError

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        B = self.basis(chain, inst)
        idx = chain.index(inst).reshape(len(inst.config.components), B.shape[1])
        for c, row in zip(inst.config.components, idx, strict=True):
            ci = COMPONENTS.index(c)
            for m, i in enumerate(row):
                # both rail shapes add to one factor per component (key shared on purpose)
                chain.term((0, ci), ci >= 3, axis_of(ci), i, B[:, m])


@dataclass(frozen=True)
class StraightnessOptions:
    order: int
    """Polynomial order (≥ 1)."""
    components: tuple[str, ...]


class RailStraightness(_RailShape):
    """a_cp: a polynomial in the rail position per component."""

    name = "rail_straightness"
    plausible = {"mm": (-2.0, 2.0), "deg": (-0.2, 0.2)}
    defaults = {"order": "3", "components": "x,y,z,rx,ry,rz"}
    test_options = "order=3"
    params_doc = ("`{c}{p}` (mm or deg): polynomial ΔA(e1) in s ∈ [−1, 1] of `order` (default 3) per component "
                  "`c` of `components`")

    def parse(self, opts: dict[str, str], where: str) -> StraightnessOptions:
        return StraightnessOptions(parse_count(opts["order"], where, "order", 1),
                                   parse_components(opts["components"], where))

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        o = inst.config
        return [d for c in o.components for p in range(1, o.order + 1)
                for d in offset_decls(components=(c,), suffix=str(p))]

    def basis(self, chain: Stage, inst: EffectInstance) -> np.ndarray:
        j = chain.joint
        s = 2.0 * (chain.th - j.lower) / (j.upper - j.lower) - 1.0
        return np.stack([s**p for p in range(1, inst.config.order + 1)], axis=1)

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 0.005 * np.radians(1.0) if d.rotation else 0.1 * MM

    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        return [{"order": str(k)} for k in (1, 2, 3)]

    def probe(self, joint) -> tuple[str, dict[str, str]] | None:
        if joint.kind != "prismatic":
            return None
        return f"{joint.name} position, smooth (rail straightness)", {}

    def merge(self, options: list[dict[str, str]]) -> dict[str, str]:
        return {"order": str(max(int(o.get("order", self.defaults["order"])) for o in options))}


@dataclass(frozen=True)
class AnomalyOptions:
    knots: int
    components: tuple[str, ...]
    sigma: float = 0.0
    """σ of each knot's prior [mm] (0: none)."""


class RailLocalAnomaly(_RailShape):
    """m_ck: a piecewise-linear table over the rail per component."""

    name = "rail_local_anomaly"
    plausible = {"mm": (-2.0, 2.0), "deg": (-0.2, 0.2)}
    defaults = {"knots": "21", "components": "x,y,z,rx,ry,rz", "sigma": "0"}
    prior_grid = ("sigma", ("0.003", "0.01", "0.03", "0.1", "0.3"))
    test_options = "knots=9;sigma=0.1"
    params_doc = ("`{c}.k{i}` (mm or deg): piecewise-linear table over `knots` (default 21) for local or "
                  "discontinuous error, each knot under a prior of σ `sigma` mm (rotations: σ per metre; default 0: "
                  "none; the diagnosis chooses it by cross-validation)")

    def parse(self, opts: dict[str, str], where: str) -> AnomalyOptions:
        sigma = _number(opts["sigma"], where, "sigma")
        if sigma < 0:
            raise SpecError(f"{where}: sigma must be ≥ 0 (0: no prior)")
        return AnomalyOptions(parse_count(opts["knots"], where, "knots", 2),
                              parse_components(opts["components"], where), sigma)

    def penalties(self, robot: Robot, inst: EffectInstance, idx: np.ndarray) -> list[Penalty]:
        cfg: AnomalyOptions = inst.config
        if not len(idx):
            return []
        # σ [m]; a rotation's σ [rad]: the angle moving a point 1 m away by σ. Weight 0 (σ = 0: no prior) keeps
        # the penalty in the registry, where the diagnosis sets the weights of its grid.
        weight = 1.0 / (cfg.sigma * MM) ** 2 if cfg.sigma > 0 else 0.0
        return [Penalty(f"ridge.{self.name}.{inst.location}", idx, np.eye(len(idx)), weight)]

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        o = inst.config
        return [d for c in o.components for k in range(o.knots)
                for d in offset_decls(components=(c,), suffix=f".k{k:02d}")]

    def basis(self, chain: Stage, inst: EffectInstance) -> np.ndarray:
        j = chain.joint
        return hat_basis(chain.th, j.lower, j.upper, inst.config.knots)

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 0.001 * np.radians(1.0) if d.rotation else 0.015 * MM

    def finish_truth(self, world: World, inst: EffectInstance, values: np.ndarray) -> None:
        # one local bump (a rail joint) on top of the small random map
        o = inst.config
        if "z" in o.components:
            z0 = o.components.index("z") * o.knots
            values[z0 + o.knots // 2 + 1] += world.magnitude * 0.08 * MM

    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        return [{"knots": str(k)} for k in opts.anomaly_knots]

    def probe(self, joint) -> tuple[str, dict[str, str]] | None:
        if joint.kind != "prismatic":
            return None
        return f"{joint.name} position, local (rail anomaly)", {}
