"""The effect vocabulary: one module per effect (or small family), one registry list.

To add an effect, write its :class:`~kinematics.effects.base.Effect` subclass in a module of its own and add
one instance to :data:`REGISTRY` below; the spec parser, the parameter registry, the chain, the simulator,
the diagnosis, the finite-difference test and the README's table pick it up from here.
"""

from __future__ import annotations

from .backlash import Backlash
from .base import COMPONENTS, DEFLECTIONS, STAGES, WRENCH, Decl, Effect, World
from .compliance import JointCompliance, LinkCompliance
from .cross_tilt import CrossTilt
from .error_motion import JointErrorMotion
from .geometry import LinkGeometry, RailGeometry
from .harmonics import EncoderEccentricity, JointHarmonic
from .joint_error_map import JointErrorMap
from .joint_offset import JointOffset
from .payload import Payload
from .rail import RailLocalAnomaly, RailStraightness
from .smr_offset import SmrOffset
from .spectrum import HarmonicSpectrum
from .thermal import ThermalExpansion
from .thermal_gradient import ThermalGradient
from .tracker import T_world_tracker, TrackerDrift, TrackerFrame
from .transmission import TransmissionError
from .wobble import AxisWobble

REGISTRY: tuple[Effect, ...] = (
    TrackerFrame(),
    SmrOffset(),
    RailGeometry(),
    LinkGeometry(),
    JointOffset(),
    EncoderEccentricity(),
    JointHarmonic(),
    JointErrorMap(),
    JointErrorMotion(),
    Backlash(),
    JointCompliance(),
    LinkCompliance(),
    Payload(),
    ThermalExpansion(),
    ThermalGradient(),
    TrackerDrift(),
    RailStraightness(),
    RailLocalAnomaly(),
    TransmissionError(),
    HarmonicSpectrum(),
    AxisWobble(),
    CrossTilt(),
)
"""Every effect, in the vocabulary's order (the order of instances in a model and of ties in the diagnosis)."""

BY_NAME: dict[str, Effect] = {e.name: e for e in REGISTRY}
EFFECTS: tuple[str, ...] = tuple(e.name for e in REGISTRY if not e.hidden)
"""The model vocabulary (what presets and the diagnosis use)."""
HIDDEN_EFFECTS: tuple[str, ...] = tuple(e.name for e in REGISTRY if e.hidden)
"""Effects the simulator can give a hidden robot but that are outside the model vocabulary."""


def get(name: str) -> Effect:
    """The effect called ``name`` (KeyError if there is none)."""
    return BY_NAME[name]


def docs_table() -> str:
    """The README's table of the vocabulary (markdown)."""
    rows = ["| effect | locations | parameters (display unit) |", "|---|---|---|"]
    rows += [f"| `{e.name}` | {e.locations_doc} | {e.params_doc} |" for e in REGISTRY if not e.hidden]
    return "\n".join(rows)


__all__ = ["BY_NAME", "COMPONENTS", "DEFLECTIONS", "EFFECTS", "HIDDEN_EFFECTS", "REGISTRY", "STAGES", "WRENCH",
           "Decl", "Effect", "T_world_tracker", "World", "docs_table", "get"]
