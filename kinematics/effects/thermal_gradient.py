"""Temperature gradients: a link warmed unevenly, from its motor, grows with its own temperature — not the shop's.

The link is the one ``thermal_expansion`` grows at the same joint: the nominal origin offset t_i (length L_i)
that ends at joint i, whose motor warms it from that end while its other end stays near the air's temperature.
With a linear profile along the link its growth is α L_i ΔT_i / 2 (ΔT_i the motor end's excess over the air);
the coefficient holds α and the profile's shape, so the growth along t_i is::

    motor (``tau=motor``):  α_i L_i (T_motor,i − T_air)                  the file's temp_<joint>_c and temp_c
    warm-up (``tau=τ``):     ε_i L_i (1 − exp(−t / τ))                     t = time_s since the collection's start

``alpha`` [ppm/K] per kelvin of the motor side's excess over the air (``temp_c``; 20 °C without it) where the file
has a motor-side temperature per axis (columns ``temp_q1_c`` … named after the joints); else ``strain`` [ppm], the
link's strain once warm, reached as a first-order warm-up with time constant ``tau`` [s] (60 … 36 000; 10 min to
3 h is typical: a motor and its gear housing in 10–30 min, a cast arm in hours). The diagnosis tries τ = 10 min,
30 min and 1.5 h and the motor columns at each joint, and τ = 30 min at every joint at once.

How it differs from ``thermal_expansion`` (:mod:`kinematics.effects.thermal`): that one grows every link by its
material's α with the shop's air temperature ``temp_c`` (uniform: the whole robot at the air's temperature, slow
and alike for all links); this one grows each link with its own motor's heat — its own curve in time, unrelated
to the air (a robot that starts cold in a shop at constant temperature still warms up), uneven along the link.
Bending from a gradient across the link's section is not modelled (its direction is the link's design).

Sizes (the simulator's truth): ε ≈ 40 ppm once warm (steel, 11.5 ppm/K, its motor end ~7 K above the air: a
KR360's 1.3 m arm grows by 50 µm; a UR10's aluminium links, 23 ppm/K and cooler motors, much the same strain:
25 µm on its 0.6 m links); in motor mode α ≈ 6 ppm/K (half the material's).

Not in the ``full`` preset: a pose set designed for a model has no collection time yet.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SpecError
from .base import Decl, Effect, World, too_short

if TYPE_CHECKING:
    from ..chain import Stage
    from ..measurements import Dataset
    from ..robot import Joint, Robot
    from ..spec import EffectInstance

TAU_RANGE_S = (60.0, 36000.0)
"""Time constants a spec may give [s]."""
TAUS = ("600", "1800", "5400")
"""Time constants the diagnosis tries [s]."""
T_AIR_C = 20.0
"""The air's temperature without a ``temp_c`` column [°C]."""
MIN_WARMUP = 0.2
"""The least change of the warm-up curve 1 − exp(−t/τ) over the training data's times that identifies it (less:
a constant the geometry takes)."""
MIN_MOTOR_SPAN_K = 1.0


@dataclass(frozen=True)
class GradientOptions:
    tau: float | None
    """Warm-up time constant [s]; None: read the motor-side temperature."""


def motor_column(joint: str) -> str:
    """The measurement file's column of a joint's motor-side temperature [°C]."""
    return f"temp_{joint}_c"


class ThermalGradient(Effect):
    """ε_i (or α_i): the growth of the link ending at joint i with its own motor's warm-up."""

    name = "thermal_gradient"
    plausible = {"ppm": (-100.0, 300.0), "ppm/K": (0.0, 30.0)}
    """A steel link's motor end 50 K above the air; a collection that starts warm cools (negative strain)."""
    stage = "placement"
    defaults = {"tau": "1800"}
    in_full = False
    robot_wide = True
    reads = "time_s"
    test_options = "tau=900"
    locations_doc = "every joint with a link before it (a nonzero origin offset)"
    params_doc = ("`strain` (ppm): the link to the joint grows by ε L (1 − exp(−`time_s`/τ)), `tau` τ [s] (default "
                  "1800); with `tau=motor` `alpha` (ppm/K): α L (`temp_<joint>_c` − `temp_c`)")

    def locations(self, robot: Robot) -> list[str]:
        return [j.name for j in robot.joints if np.any(j.t_prev_joint)]

    def parse(self, opts: dict[str, str], where: str) -> GradientOptions:
        text = opts["tau"].strip()
        if text == "motor":
            return GradientOptions(None)
        lo, hi = TAU_RANGE_S
        if not re.fullmatch(r"\d+(\.\d*)?", text) or not lo <= float(text) <= hi:
            raise SpecError(f"{where}: tau must be a time constant in s from {lo:g} to {hi:g} (10 min to 3 h is "
                            f"typical), or 'motor' to read the column {motor_column('JOINT')}; got {text!r}")
        return GradientOptions(float(text))

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        if inst.config.tau is None:
            return [Decl("alpha", "ppm/K", 1e6)]
        return [Decl("strain", "ppm", 1e6)]

    def drive(self, inst: EffectInstance, time_s: np.ndarray, temp_c: np.ndarray, motor_c: np.ndarray) -> np.ndarray:
        """(N,) what the growth is proportional to: the warm-up 1 − exp(−t/τ), or the motor's excess [K]."""
        tau = inst.config.tau
        if tau is None:
            return np.nan_to_num(motor_c - temp_c)  # no motor temperature: no excess
        return 1.0 - np.exp(-np.maximum(time_s, 0.0) / tau)

    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        t = chain.joint.t_prev_joint
        L = float(np.linalg.norm(t))
        if L > 0:
            chain.term((0, 0), False, t / L, chain.index(inst)[0],
                       L * self.drive(inst, chain.time, chain.temp, chain.temp_joint))

    def draw(self, world: World, inst: EffectInstance, d: Decl, rng: np.random.Generator) -> float:
        size = 40e-6 if inst.config.tau is not None else 6e-6
        return world.magnitude * rng.uniform(0.5, 1.5) * size

    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        return 40e-6 if inst.config.tau is not None else 6e-6

    def unidentified(self, robot: Robot, inst: EffectInstance, train: Dataset) -> str | None:
        tau = inst.config.tau
        if tau is None:
            k = robot.joint_names.index(inst.location)
            col = None if train.temp_joint_c is None else train.temp_joint_c[:, k]
            if col is None or not np.all(np.isfinite(col)):
                return f"the training data have no column {motor_column(inst.location)} on every pose"
            air = np.full(len(col), T_AIR_C) if train.temp_c is None else train.temp_c
            return too_short(col - air, MIN_MOTOR_SPAN_K, f"{inst.location}'s motor excess over the air",
                             "{:.2f} K", f"a motor-side gradient needs at least {MIN_MOTOR_SPAN_K:g} K")
        if train.time_s is None:
            return "the training data have no time_s (a warm-up needs the time since the collection's start)"
        w = 1.0 - np.exp(-np.maximum(train.time_s, 0.0) / tau)
        t0, t1 = float(np.min(train.time_s)), float(np.max(train.time_s))
        return too_short(w, MIN_WARMUP, f"the warm-up curve (τ = {tau:g} s over t = {t0:.0f} … {t1:.0f} s)", "{:.2f}",
                         f"a warm-up needs at least {MIN_WARMUP:g}: its growth is a constant the geometry takes")

    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        return [{"tau": t} for t in TAUS] + [{"tau": "motor"}]

    def probe(self, joint: Joint) -> tuple[str, dict[str, str]] | None:
        if not np.any(joint.t_prev_joint):
            return None
        return f"link to {joint.name} warming up (τ = 30 min)", {"tau": "1800"}

    def fd_step(self, d: Decl) -> float:
        return 1e-6
