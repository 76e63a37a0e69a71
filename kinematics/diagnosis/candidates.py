"""Step 3, which: the candidates — every effect of the vocabulary not in the model, at every location, with
its sizes, and effects sized from the training data (fine tables over the exercised angles)."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..effects import BY_NAME, REGISTRY
from ..measurements import Dataset
from ..model import FlexibleModel
from ..spec import EFFECTS, EffectInstance, locations, make_instance
from .options import DiagnoseOptions


@dataclass
class Candidate:
    effect: str
    location: str
    """A location, or ``*``: the effect at every location at once (a robot-wide effect such as thermal growth)."""
    options: dict[str, str] = field(default_factory=dict)
    spread: tuple[str, ...] = ()
    """For ``*``: the locations it covers."""
    per_location: dict[str, dict[str, str]] = field(default_factory=dict)
    """For ``*``: options that differ by location (a table's range), over ``options``."""

    def options_at(self, loc: str) -> dict[str, str]:
        return {**self.options, **self.per_location.get(loc, {})}

    @property
    def instance(self) -> EffectInstance:
        return make_instance(self.effect, self.location, self.options)

    @property
    def instances(self) -> list[EffectInstance]:
        if self.location == "*":
            return [make_instance(self.effect, loc, self.options_at(loc)) for loc in self.spread]
        return [self.instance]

    @property
    def label(self) -> str:
        if self.location == "*":
            o = ";".join(f"{k}={v}" for k, v in sorted(self.options.items()))
            return f"{self.effect}@*" + (f"({o})" if o else "")
        return self.instance.label


def candidates(model: FlexibleModel, opts: DiagnoseOptions) -> list[Candidate]:
    """Every effect of the vocabulary not in ``model``, at every location, with its sizes."""
    r = model.robot
    have = {(e.effect, e.location) for e in model.effects}
    out: list[Candidate] = []
    for effect in EFFECTS:
        for loc in locations(r, effect):
            if (effect, loc) not in have:
                out += [Candidate(effect, loc, o) for o in BY_NAME[effect].candidates(r, loc, opts)]
    # robot-wide: an effect at every location at once (thermal growth of every link)
    for effect in (e.name for e in REGISTRY if e.robot_wide and not e.hidden):
        free = tuple(loc for loc in locations(r, effect) if (effect, loc) not in have)
        if len(free) > 1:
            out.append(Candidate(effect, "*", {}, free))
    return out


def data_candidates(model: FlexibleModel, train: Dataset) -> list[Candidate]:
    """Effects sized from the training data (:meth:`Effect.data_candidates`): at each free joint, and for each
    size the effect at every such joint at once (options that differ by joint, like a table's range, per joint)."""
    r = model.robot
    have = {(e.effect, e.location) for e in model.effects}
    out: list[Candidate] = []
    for eff in REGISTRY:
        if eff.hidden:
            continue
        valid = set(locations(r, eff.name))
        per_joint: dict[str, list[dict[str, str]]] = {}
        for k, j in enumerate(r.joints):
            if j.name in valid and (eff.name, j.name) not in have:
                sizes = eff.data_candidates(j, train.q[:, k])
                if sizes:
                    per_joint[j.name] = sizes
                    out += [Candidate(eff.name, j.name, o) for o in sizes]
        if len(per_joint) < 2:
            continue
        for i in range(max(len(v) for v in per_joint.values())):
            at = {loc: v[min(i, len(v) - 1)] for loc, v in per_joint.items()}
            shared = {k: v for k, v in next(iter(at.values())).items() if all(o.get(k) == v for o in at.values())}
            out.append(Candidate(eff.name, "*", shared, tuple(at),
                                 {loc: {k: v for k, v in o.items() if k not in shared} for loc, o in at.items()}))
    return out
