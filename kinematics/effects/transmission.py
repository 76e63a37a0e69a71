"""A joint's transmission error as a fine table: Θ(θ) moves by θ + Σ_k m_k h_k(θ), ``h_k`` piecewise-linear
hats over knots every ``step`` over the range the data exercise, with a smoothness prior on the table.

Real gear error (harmonic drives, cycloids, spur trains) is many cycles per turn plus local defects: more than
a few harmonics or a 17-knot map over the joint limits can hold. A table with knots every 1–5° over the angles
the poses actually cover can, when its neighbouring knots are tied by a Gaussian prior on the second
difference ``m_{k−1} − 2 m_k + m_{k+1}`` (σ = ``smooth``): the prior keeps knots between sparse poses from
fitting noise, and its weight is what the diagnosis chooses by cross-validation. Outside ``range`` the table
holds its end values.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SpecError
from ..params import Penalty, second_difference
from .base import MM, Decl, Effect, World, hat_basis, joint_of, joint_unit, revolute

if TYPE_CHECKING:
    from ..robot import Joint, Robot
    from ..spec import EffectInstance

MAX_KNOTS = 400
STEPS = (5.0, 2.5, 1.5)
"""Knot spacings the diagnosis tries [deg | mm] (finest only where the data are dense enough)."""
MIN_POSES_PER_KNOT = 6
PRIOR = {"revolute": 0.1, "prismatic": 0.5}
"""σ of the physical prior on each knot's value [deg | mm]: half the plausible range (a gear's error is
hundredths of a degree; the table's mean goes to the joint offset, which has none)."""


@dataclass(frozen=True)
class TableOptions:
    step: float
    """Knot spacing [deg | mm]."""
    lo: float | None
    """First knot [deg | mm]; None: the joint's lower limit."""
    hi: float | None
    """Last knot at or beyond this [deg | mm]; None: the joint's upper limit."""
    smooth: float
    """σ of the second difference of the table [deg | mm]; 0: no smoothness prior."""


def _number(text: str, what: str, key: str) -> float:
    if not re.fullmatch(r"-?\d+(\.\d*)?", text.strip()):
        raise SpecError(f"{what}: {key} must be a decimal number, got {text!r}")
    return float(text)


class TransmissionError(Effect):
    """m_k: the joint's error at knot k of a fine table over the exercised range, smoothness-penalised."""

    name = "transmission_error"
    plausible = {"deg": (-0.2, 0.2), "mm": (-1.0, 1.0)}
    plausible_about_mean = True
    stage = "motion"
    defaults = {"step": "2.5", "range": "", "smooth": "0.002"}
    in_full = False
    prior_grid = ("smooth", ("0.0005", "0.002", "0.008", "0.03"))
    test_options = "step=20;range=-60:80;smooth=0.01"
    locations_doc = "revolute joints"
    params_doc = ("`k000 …` (deg or mm): a table with knots every `step` (default 2.5) over `range` (`LO:HI`, "
                  "default the joint limits), second differences tied by a prior of σ `smooth` (default 0.002)")

    def locations(self, robot: Robot) -> list[str]:
        return revolute(robot)

    def parse(self, opts: dict[str, str], where: str) -> TableOptions:
        step = _number(opts["step"], where, "step")
        if step <= 0:
            raise SpecError(f"{where}: step must be > 0")
        lo = hi = None
        if opts["range"].strip():
            parts = opts["range"].split(":")
            if len(parts) != 2:
                raise SpecError(f"{where}: range must be LO:HI (deg or mm), got {opts['range']!r}")
            lo, hi = (_number(p, where, "range") for p in parts)
            if hi <= lo:
                raise SpecError(f"{where}: range {opts['range']!r} runs backwards")
        smooth = _number(opts["smooth"], where, "smooth")
        if smooth < 0:
            raise SpecError(f"{where}: smooth must be ≥ 0 (0: no smoothness prior)")
        return TableOptions(step, lo, hi, smooth)

    def grid(self, joint: Joint, cfg: TableOptions) -> tuple[float, float, int]:
        """(first knot, last knot [SI], number of knots) of the table on ``joint``."""
        scale = math.degrees(1.0) if joint.kind == "revolute" else 1000.0
        lo = joint.lower if cfg.lo is None else cfg.lo / scale
        hi = joint.upper if cfg.hi is None else cfg.hi / scale
        step = cfg.step / scale
        n = int(math.ceil((hi - lo) / step - 1e-9)) + 1
        if n > MAX_KNOTS:
            raise SpecError(f"{self.name}@{joint.name}: {n} knots (step {cfg.step:g} over the range) is more than "
                            f"{MAX_KNOTS}: give a larger step or a narrower range")
        return lo, lo + (n - 1) * step, max(n, 2)

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        n = self.grid(joint_of(robot, inst.location), inst.config)[2]
        return [joint_unit(robot, inst.location, f"k{k:03d}") for k in range(n)]

    def penalties(self, robot: Robot, inst: EffectInstance, idx: np.ndarray) -> list[Penalty]:
        cfg: TableOptions = inst.config
        j = joint_of(robot, inst.location)
        unit = math.degrees(1.0) if j.kind == "revolute" else 1000.0
        out = [Penalty(f"physical.{self.name}.{inst.location}", idx, np.eye(len(idx)), (unit / PRIOR[j.kind]) ** 2)]
        if cfg.smooth <= 0 or len(idx) < 3:
            return out
        s = cfg.smooth / unit
        return out + [Penalty(f"smooth.{self.name}.{inst.location}", idx, second_difference(len(idx)), 1.0 / s**2)]

    def emit(self, chain, inst: EffectInstance) -> None:
        lo, hi, n = self.grid(chain.joint, inst.config)
        H = hat_basis(chain.th, lo, hi, n)
        for m, i in enumerate(chain.index(inst)):
            chain.motion_term(i, H[:, m])

    # -- the simulator: several orders per turn plus a local defect ------------------------------------------
    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 1.0  # only a source of randomness: finish_truth replaces the drawn values

    def finish_truth(self, world: World, inst: EffectInstance, values: np.ndarray) -> None:
        j = joint_of(world.robot, inst.location)
        lo, hi, n = self.grid(j, inst.config)
        th = np.linspace(lo, hi, n)
        rng = np.random.default_rng(int(np.abs(values).sum() * 1e6) % 2**32)  # from the simulator's draws
        unit = np.radians(1.0) if j.kind == "revolute" else MM
        amp = world.magnitude * unit
        err = np.zeros(n)
        for k, a in ((2, 0.002), (int(rng.integers(8, 20)), 0.0015), (int(rng.integers(20, 40)), 0.001)):
            err += amp * a * np.sin(k * th + rng.uniform(0, 2 * np.pi))
        c = rng.uniform(lo, hi)
        err += amp * 0.003 * np.exp(-0.5 * ((th - c) / (np.radians(4.0) if j.kind == "revolute" else 0.05)) ** 2)
        values[:] = err

    # -- the diagnosis ---------------------------------------------------------------------------------------
    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        return []  # sized from the data: see data_candidates

    def data_candidates(self, joint: Joint, values: np.ndarray) -> list[dict[str, str]]:
        """Tables for the joint values the training data cover: each spacing of :data:`STEPS` where there are
        at least :data:`MIN_POSES_PER_KNOT` poses per knot on average; the range the data span."""
        if joint.kind != "revolute" or len(values) < 20:
            return []
        deg = np.degrees(values)
        lo, hi = float(np.floor(deg.min())), float(np.ceil(deg.max()))
        if hi - lo < 10:
            return []
        out = []
        for step in STEPS:
            n = int(math.ceil((hi - lo) / step)) + 1
            if n <= MAX_KNOTS and len(values) >= MIN_POSES_PER_KNOT * n:
                out.append({"step": f"{step:g}", "range": f"{lo:g}:{hi:g}"})
        return out

    def fd_step(self, d: Decl) -> float:
        return 1e-6
