"""The face every effect shows: where it sits, its options, its parameters, what it adds to the chain, how the
simulator draws it and how the diagnosis proposes it.

An effect is to the model what a task is to mink's solver: :class:`Effect` subclasses in their own modules, one
instance of each in :data:`kinematics.effects.REGISTRY`. The model never branches on an effect's name; it asks
the effect.

Chain stages (in the order of the chain, see :mod:`kinematics.chain`)::

    tracker     T_tracker_world(t)                       before the robot's base (frame "tracker" only)
    placement   along the joint's nominal origin offset  between A_i's translation and its rotation
    geometry    ΔA_i                                     after the joint placement, before the motion
    motion      terms of Θ_i(θ)'s value                  added to θ about / along the joint axis
    after       factors after the motion                 (rail shape, axis tilt)
    deflection  D_i(F_i)                                 after everything else of link i
    target      offsets of the target points             in the flange frame
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..errors import SpecError
from ..spans import GAP_DEG, exercised
from ..transforms import AXES, Array

if TYPE_CHECKING:
    from ..chain import Stage
    from ..gravity import Wrench
    from ..measurements import Dataset
    from ..params import Penalty
    from ..robot import Joint, Robot
    from ..spec import EffectInstance

DEG = float(np.degrees(1.0))
MM = 1e-3
COMPONENTS = ("x", "y", "z", "rx", "ry", "rz")
"""The six components of a small rigid offset, applied ``Tx Ty Tz Rx Ry Rz``."""
DEFLECTIONS = ("tx", "ty", "tz", "rx", "ry", "rz")
"""The six components of a link deflection (a compliance row)."""
WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")
"""The six components of the gravity wrench (a compliance column)."""
STAGES = ("tracker", "placement", "geometry", "motion", "after", "deflection", "target")


def axis_of(c: int) -> Array:
    """Unit axis (3,) of component ``c`` of :data:`COMPONENTS` (or :data:`DEFLECTIONS`)."""
    return AXES["xyz"[c % 3]]


@dataclass(frozen=True)
class Decl:
    """One parameter an effect declares (the model turns it into a :class:`~kinematics.params.Parameter`)."""

    component: str
    unit: str
    """Display unit."""
    scale: float
    """Display units per SI unit."""
    rotation: bool = False
    """Whether the parameter is an angle (or an angle rate or angular compliance)."""
    nominal: float = 0.0
    """[SI]"""
    lower: float = -np.inf
    upper: float = np.inf


def length_or_angle(component: str, rotation: bool) -> Decl:
    """A parameter in mm, or in deg when ``rotation``."""
    return Decl(component, "deg", DEG, True) if rotation else Decl(component, "mm", 1000.0)


def emit_offset(chain: Stage, inst: EffectInstance, rank: int = 0) -> None:
    """Emit the six factors ``Tx Ty Tz Rx Ry Rz`` of a small rigid offset (keys ``(rank, 0…5)``)."""
    for c, i in enumerate(chain.index(inst)):
        chain.term((rank, c), c >= 3, axis_of(c), i, 1.0)


def offset_decls(prefix: str = "", components: tuple[str, ...] = COMPONENTS, suffix: str = "") -> list[Decl]:
    """Decls of small offsets ``{prefix}{c}{suffix}``: mm for x, y, z and deg for rx, ry, rz."""
    return [length_or_angle(f"{prefix}{c}{suffix}", c.startswith("r")) for c in components]


# ---------------------------------------------------------------------------------------------- option parsing
def parse_int_list(text: str, what: str) -> list[int]:
    """``2,3,5-8`` → [2, 3, 5, 6, 7, 8]."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise SpecError(f"{what}: {part!r} is not a whole number or a range a-b")
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if b < a:
            raise SpecError(f"{what}: range {part!r} runs backwards")
        out.extend(range(a, b + 1))
    return sorted(set(out))


def parse_count(text: str, what: str, key: str, least: int) -> int:
    """One whole number ≥ ``least`` (``knots=9``, ``order=3``)."""
    n = parse_int_list(text, what)
    if len(n) != 1 or n[0] < least:
        raise SpecError(f"{what}: {key} must be one whole number ≥ {least}")
    return n[0]


def parse_components(text: str, what: str) -> tuple[str, ...]:
    """``y,z`` → ('y', 'z'), each one of :data:`COMPONENTS`."""
    out = []
    for c in text.split(","):
        if c.strip() not in COMPONENTS:
            raise SpecError(f"{what}: component {c!r} is not one of x, y, z, rx, ry, rz")
        out.append(c.strip())
    return tuple(out)


def compliance_entries(text: str, what: str) -> list[tuple[int, int]]:
    """``diag`` | ``all`` | ``ry_my,rx_mx`` → (deflection index, wrench index) pairs."""
    if text == "diag":
        return [(i, i) for i in range(6)]
    if text == "all":
        return [(i, j) for i in range(6) for j in range(6)]
    pairs = []
    for e in text.split(","):
        d, _, w = e.strip().partition("_")
        if d not in DEFLECTIONS or w not in WRENCH:
            raise SpecError(f"{what}: entry {e!r} is not DEFLECTION_WRENCH with deflection in "
                            f"{', '.join(DEFLECTIONS)} and wrench in {', '.join(WRENCH)} (or use diag / all)")
        pairs.append((DEFLECTIONS.index(d), WRENCH.index(w)))
    return pairs


def hat_basis(x: Array, lo: float, hi: float, k: int) -> Array:
    """Piecewise-linear hat basis (N, k) over k evenly spaced knots of [lo, hi]; constant outside."""
    u = (np.clip(x, lo, hi) - lo) / (hi - lo) * (k - 1)
    i = np.clip(np.floor(u).astype(int), 0, k - 2)
    f = u - i
    out = np.zeros((len(x), k))
    rows = np.arange(len(x))
    out[rows, i] = 1.0 - f
    out[rows, i + 1] += f
    return out


@dataclass(frozen=True)
class NoOptions:
    """An effect without options."""


# ---------------------------------------------------------------------------------------------- simulator
@dataclass
class World:
    """What the simulator knows when it draws a hidden robot's true values."""

    robot: Robot
    magnitude: float
    """Scale of every random effect size."""
    typical_wrench: Array | None
    """(dof, 6) RMS gravity wrench per link over random poses [N, N·m] (when a compliance is drawn)."""


# ---------------------------------------------------------------------------------------------- the effect
class Effect:
    """One effect of the vocabulary. Subclasses set the class attributes and override what applies."""

    name: ClassVar[str]
    stage: ClassVar[str]
    """Where in the chain it acts: one of :data:`STAGES` (or ``load`` for the payload, which acts through the
    gravity wrench only)."""
    defaults: ClassVar[dict[str, str]] = {}
    """Its options and their default text (the spec grammar's ``key=value``)."""
    hidden: ClassVar[bool] = False
    in_full: ClassVar[bool] = True
    """Part of the ``full`` preset (False for effects sized from the data, like the fine transmission table)."""
    """Simulator only: never a preset, never a diagnosis candidate."""
    rigid: ClassVar[bool] = False
    """Part of the ``rigid`` preset (and never dropped by term selection)."""
    urdf: ClassVar[str] = "no"
    """``folded`` into the URDF's joint origins, ``cell`` (named in the export note: not the robot's), or ``no``."""
    needs_wrench: ClassVar[bool] = False
    """Its contribution depends on the gravity wrench."""
    robot_wide: ClassVar[bool] = False
    """The diagnosis also proposes it at every location at once."""
    selection: ClassVar[str] = "instance"
    """What term selection (BIC) may drop: the ``instance`` as a whole, each ``parameter`` on its own, or ``no``
    (rigid effects and the payload stay)."""
    keep_first: ClassVar[int | None] = None
    """Rank among the effects whose parameters the identifiability analysis keeps first when parameters
    cannot be told apart (None: after those)."""
    test_options: ClassVar[str] = ""
    """Options used by the generic finite-difference test (``orders=2,3,31``)."""
    locations_doc: ClassVar[str]
    params_doc: ClassVar[str]
    """One line each for the README's effects table."""
    plausible: ClassVar[dict[str, tuple[float, float]]] = {}
    """What real robots have: per display unit, [low, high] of a parameter's value less its nominal (empty: any
    value, like the tracker's placement). A fit outside it is not a robot (:mod:`kinematics.plausibility`):
    series C's diagnosis fitted thermal α of +698,737 and −363,386 ppm/K to a temperature that moved 0.44 K."""
    reads: ClassVar[str | None] = None
    """The context column it is a function of (``temp_c``, ``time_s``), if any: a prediction without it is
    refused (:func:`kinematics.prediction.context_for`)."""
    plausible_about_mean: ClassVar[bool] = False
    """Tables: the range bounds each value less the table's mean (the mean trades against the joint offset)."""

    # -- where and with what ------------------------------------------------------------------
    def locations(self, robot: Robot) -> list[str]:
        """Every location where the effect may sit on ``robot``."""
        raise NotImplementedError

    def parse(self, opts: dict[str, str], where: str) -> Any:
        """The typed options from their text (``opts`` holds every key of :attr:`defaults`)."""
        return NoOptions()

    def declare(self, robot: Robot, inst: EffectInstance) -> list[Decl]:
        """The parameters of one instance, in their order."""
        raise NotImplementedError

    # -- the chain ------------------------------------------------------------------------------
    def emit(self, chain: Stage, inst: EffectInstance) -> None:
        """Add this instance's elementary factors or terms to the chain at :attr:`stage` (see
        :class:`kinematics.model.Stage`)."""

    def penalties(self, robot: Robot, inst: EffectInstance, idx: np.ndarray) -> list[Penalty]:
        """Priors on combinations of the instance's parameters (registry indices ``idx``), e.g. a smoothness
        prior on a table; the model adds them to its registry."""
        return []

    def payload(self, inst: EffectInstance) -> tuple[str, tuple[str, str, str]] | None:
        """For the effect that carries the payload: its mass and centre-of-mass component names."""
        return None

    def urdf_transform(self, robot: Robot, inst: EffectInstance, values: Array) -> Array | None:
        """For ``folded`` effects: the 4×4 correction of the joint's origin, from the instance's values [SI]."""
        return None

    # -- the simulator --------------------------------------------------------------------------
    def truth_scale(self, world: World, inst: EffectInstance, d: Decl) -> float:
        """σ of a realistic true value [SI] about the nominal."""
        raise NotImplementedError

    def draw(self, world: World, inst: EffectInstance, d: Decl, rng: np.random.Generator) -> float:
        """A realistic true value [SI] of one parameter."""
        return d.nominal + world.magnitude * rng.normal(0.0, self.truth_scale(world, inst, d))

    def finish_truth(self, world: World, inst: EffectInstance, values: Array) -> None:
        """Adjust the drawn values (in declare order) of one instance in place, e.g. add a local bump."""

    # -- the diagnosis --------------------------------------------------------------------------
    def candidates(self, robot: Robot, location: str, opts: Any) -> list[dict[str, str]]:
        """The options (sizes) the diagnosis tries at ``location``; ``opts`` are its DiagnoseOptions."""
        return [{}]

    prior_grid: ClassVar[tuple[str, tuple[str, ...]] | None] = None
    """(option, values): the option that sets the weight of the effect's prior (:meth:`penalties`) and the values
    the diagnosis tries, choosing by cross-validation over the training poses."""

    def data_candidates(self, joint: Joint, values: Array) -> list[dict[str, str]]:
        """Options the diagnosis tries at ``joint`` sized from the training data's values there (N,) [rad | m]
        (for effects whose size depends on what the data exercise, like a fine table over their range)."""
        return []

    def plausible_range(self, robot: Robot, inst: EffectInstance, d: Decl) -> tuple[float, float] | None:
        """[low, high] of a parameter's value less its nominal [display unit] in real robots; None: any value."""
        return self.plausible.get(d.unit)

    def unidentified(self, robot: Robot, inst: EffectInstance, train: Dataset) -> str | None:
        """Why ``train`` cannot determine this instance — the variable it is a function of does not vary enough
        (the temperature's span, the time's, a period of a harmonic's order over the exercised angles) — or None."""
        return None

    def not_for_use(self, robot: Robot, inst: EffectInstance, train: Dataset) -> str | None:
        """Why a calibration written for use leaves this instance out (:func:`kinematics.guard.held_unidentified`):
        what :meth:`unidentified` says, and for a term that a calibration would carry over a whole turn from a
        stretch of it, that stretch being too short — or None. The diagnosis may still try such a term (its size
        against the noise shows it); a calibration used on the rest of the turn may not."""
        return self.unidentified(robot, inst, train)

    def probe(self, joint: Joint) -> tuple[str, dict[str, str]] | None:
        """The diagnosis' "where" probe at a joint: (what it looks for, the options probed), or None."""
        return None

    def merge(self, options: list[dict[str, str]]) -> dict[str, str] | None:
        """One instance's options that hold every candidate of ``options`` at one location, or None when
        candidates do not merge (each needs an instance of its own)."""
        return None

    # -- tests ----------------------------------------------------------------------------------
    def fd_step(self, d: Decl) -> float:
        """A finite-difference step [SI] that moves points by ~1 µm–0.1 mm."""
        return 1e-6


def joint_of(robot: Robot, location: str) -> Joint:
    """The joint named ``location``."""
    return robot.joints[robot.joint_names.index(location)]


def too_short(values: Array | None, least: float, what: str, shown: str, need: str) -> str | None:
    """Why training ``values`` (a context column) vary too little to identify an effect of them — their span below
    ``least`` — or None: '``what`` spans ``shown`` (the span's format with its unit) in the training data;
    ``need``'."""
    span = 0.0 if values is None else float(np.ptp(values))
    return f"{what} spans {shown.format(span)} in the training data; {need}" if span < least else None


ORDER1_SPAN_DEG = 90.0
"""The least a joint must be exercised over in the training data to tell a term once per turn (an error motion of
order 1; for a calibration written for use, an encoder's eccentricity) from the rigid geometry, the joint offset and
a gravity load that is itself a sinusoid of the angle [deg]: a quarter turn. Orders k ≥ 2 need a whole period,
360°/k. (UR10 series C: an eccentricity fitted over shoulder_lift's 64° predicts series D, the joint over 151°, at
1.15 mm where rigid predicts 0.80; on a simulated KR360 over 75° of q1, leaving the eccentricity there out moves the
held-out RMS by 0.3 µm.)"""


def short_of_turn(robot: Robot, location: str, train: Dataset, order: int, what: str) -> str | None:
    """Why ``train`` exercises the joint at ``location`` too little for a periodic term of ``order`` (``what``)
    — the total length of its exercised intervals (:func:`kinematics.spans.exercised`: the gaps of more than
    :data:`kinematics.spans.GAP_DEG` left out) below :data:`ORDER1_SPAN_DEG` for order 1, one period for more —
    or None."""
    need = ORDER1_SPAN_DEG if order == 1 else 360.0 / order
    k = robot.joint_names.index(location)
    span = exercised(np.degrees(train.q[:, k]), GAP_DEG) if train.n_poses else 0.0
    if span < need:
        return (f"{location} is exercised over {span:.1f}° in the training data, less than the {need:.1f}° "
                f"{what} of order {order} needs")
    return None


def joint_unit(robot: Robot, location: str, component: str) -> Decl:
    """A parameter in deg on a revolute joint, in mm on a prismatic one."""
    return length_or_angle(component, joint_of(robot, location).kind == "revolute")


def revolute(robot: Robot) -> list[str]:
    return [j.name for j in robot.joints if j.kind == "revolute"]


def prismatic(robot: Robot) -> list[str]:
    return [j.name for j in robot.joints if j.kind == "prismatic"]


def load_wrench(w: Wrench, k: int) -> Wrench:
    """The wrench of link ``k`` alone: F (N, 6), dF_dmass (N, 6), dF_dcom (N, 6, 3)."""
    from ..gravity import Wrench

    return Wrench(w.F[:, k], w.dF_dmass[:, k], w.dF_dcom[:, k])
