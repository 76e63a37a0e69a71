"""A harmonic spectrum of one revolute joint as ONE effect: Θ(θ) turns by θ + Σ_k (a_k sin kθ + b_k cos kθ) for
every order k of a range (``orders=2-40``), each coefficient tied to zero by a Gaussian prior of σ ``sigma``.

Real gear error is many orders at once (the mesh frequency of each stage, its side bands, the wave generator's
twice per turn), and adding them one order per diagnosis step cannot find it: the spectrum proposes them all as
one instance. With 2·(number of orders) parameters it would fit noise without a prior; the prior's weight
(1/σ² of every coefficient, a ridge penalty with L = identity) is what the diagnosis chooses by cross-validation
over the training poses (:attr:`prior_grid`), so a large spectrum costs only the effective parameters the data
can carry. Order 1 is the encoder's eccentricity (its own effect).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SpecError
from ..params import Penalty
from .base import Decl, World, joint_of, parse_int_list
from .harmonics import _Harmonics
from .transmission import _number

if TYPE_CHECKING:
    from ..robot import Robot
    from ..spec import EffectInstance

MAX_ORDER = 200
"""Highest order the spectrum accepts (cycles per turn)."""
TRUTH_DEG = 0.002
"""σ [deg] of a simulated coefficient of order 2; higher orders fall off as 2/k (plus one mesh order)."""


@dataclass(frozen=True)
class SpectrumOptions:
    orders: tuple[int, ...]
    """Harmonic orders k ≥ 2 (cycles per turn)."""
    sigma: float
    """σ of each coefficient's prior [deg]; 0: no prior."""


class HarmonicSpectrum(_Harmonics):
    """a_k sin kθ + b_k cos kθ for every order of a range, each coefficient under a Gaussian prior of σ ``sigma``."""

    name = "harmonic_spectrum"
    plausible = {"deg": (-0.1, 0.1), "mm": (-0.5, 0.5)}
    defaults = {"orders": "2-40", "sigma": "0.002"}
    in_full = False  # 78 parameters per joint by default: proposed by the diagnosis, not part of the full preset
    prior_grid = ("sigma", ("0.0005", "0.002", "0.008", "0.03"))
    test_options = "orders=2-4,31;sigma=0.01"
    params_doc = ("`sin{k} cos{k}` (deg) for every order of `orders` (default `2-40`), each under a Gaussian prior "
                  "of σ `sigma` (default 0.002; the diagnosis chooses it by cross-validation)")

    def parse(self, opts: dict[str, str], where: str) -> SpectrumOptions:
        orders = parse_int_list(opts["orders"], where)
        if not orders or min(orders) < 2:
            raise SpecError(f"{where}: harmonic orders start at 2 (order 1 is encoder_eccentricity)")
        if max(orders) > MAX_ORDER:
            raise SpecError(f"{where}: harmonic orders end at {MAX_ORDER}, got {max(orders)}")
        sigma = _number(opts["sigma"], where, "sigma")
        if sigma < 0:
            raise SpecError(f"{where}: sigma must be ≥ 0 (0: no prior)")
        return SpectrumOptions(tuple(orders), sigma)

    def orders(self, inst: EffectInstance) -> tuple[int, ...]:
        return inst.config.orders

    def penalties(self, robot: Robot, inst: EffectInstance, idx: np.ndarray) -> list[Penalty]:
        cfg: SpectrumOptions = inst.config
        if cfg.sigma <= 0 or not len(idx):
            return []
        s = math.radians(cfg.sigma)
        return [Penalty(f"ridge.{self.name}.{inst.location}", idx, np.eye(len(idx)), 1.0 / s**2)]

    # -- the simulator: a decaying spectrum plus one strong mesh order ------------------------------------------
    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        k = int(d.component[3:])
        return math.radians(TRUTH_DEG) * min(1.0, 2.0 / k)

    def finish_truth(self, world: World, inst: EffectInstance, values: np.ndarray) -> None:
        orders = inst.config.orders
        if len(orders) < 3:
            return
        rng = np.random.default_rng(int(np.abs(values).sum() * 1e9) % 2**32)  # from the simulator's draws
        n = int(rng.integers(len(orders) // 3, len(orders)))  # a mesh order in the upper two thirds of the range
        ph = rng.uniform(0, 2 * np.pi)
        amp = world.magnitude * math.radians(0.0015)
        values[2 * n] += amp * np.cos(ph)
        values[2 * n + 1] += amp * np.sin(ph)

    # -- the diagnosis ---------------------------------------------------------------------------------------
    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        if joint_of(robot, location).kind != "revolute":
            return []
        h0, h1 = opts.harmonic_orders
        lo = max(h0, 2)
        out = [{"orders": f"{lo}-{k}"} for k in sorted({min(20, h1), h1}) if k > lo]
        return out
