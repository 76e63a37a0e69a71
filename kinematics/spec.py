"""Model specs: which effects, at which locations, with which options.

Grammar::

    SPEC  := ITEM ("+" ITEM)*
    ITEM  := PRESET | EFFECT ["@" LOC ("," LOC)*] ["(" KEY "=" VALUE (";" KEY "=" VALUE)* ")"]

``LOC`` omitted or ``*`` means every location where the effect applies. Presets: ``rigid``, ``seed``, ``full``.
Examples: ``rigid``, ``seed+joint_harmonic@q2(orders=2,3,30)``, ``rigid+joint_error_map@q3(knots=13)``,
``link_compliance@q2(entries=ry_my,rx_mx)``, ``rail_local_anomaly(knots=21;components=y,z)``.

Which effects exist, where they sit and which options they take is each effect's own business
(:mod:`kinematics.effects`); an instance's options are parsed once, into its typed ``config``. A JSON spec file
(a list of ``{"effect", "location", "options"}``) is read only by :func:`parse_spec_file`, never by
:func:`parse_spec`: a spec string is never taken for a path.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import effects
from .effects.base import DEFLECTIONS, WRENCH, compliance_entries, parse_int_list
from .errors import SpecError
from .robot import Robot

EFFECTS = effects.EFFECTS
HIDDEN_EFFECTS = effects.HIDDEN_EFFECTS
PRESETS = ("rigid", "seed", "full")
OPTIONS: dict[str, dict[str, str]] = {e.name: dict(e.defaults) for e in effects.REGISTRY if e.defaults}
"""Each effect's options and their defaults."""

__all__ = ["DEFLECTIONS", "EFFECTS", "HIDDEN_EFFECTS", "OPTIONS", "PRESETS", "WRENCH", "EffectInstance",
           "compliance_entries", "locations", "make_instance", "parse_int_list", "parse_spec", "parse_spec_file",
           "preset", "sort_instances"]


def _effect(name: str) -> effects.Effect:
    try:
        return effects.get(name)
    except KeyError:
        raise SpecError(f"unknown effect {name!r}: effects are {', '.join(EFFECTS)}; presets "
                        f"{', '.join(PRESETS)}") from None


@dataclass(frozen=True)
class EffectInstance:
    """One effect at one location with its options (text, as in the spec) and ``config`` (typed, parsed once)."""

    effect: str
    location: str
    options: tuple[tuple[str, str], ...] = field(default=())
    config: Any = field(default=None, compare=False, repr=False)
    """The effect's typed options dataclass (filled from ``options`` and the defaults when not given)."""

    def __post_init__(self) -> None:
        if self.config is None:
            eff = _effect(self.effect)
            object.__setattr__(self, "config", eff.parse({**eff.defaults, **dict(self.options)}, self.label))

    @property
    def kind(self) -> effects.Effect:
        """The effect itself (its face: declare, emit, draw, candidates …)."""
        return effects.get(self.effect)

    def opt(self, key: str) -> str:
        return dict(self.options)[key]

    def to_json(self) -> dict:
        return {"effect": self.effect, "location": self.location, "options": dict(self.options)}

    @property
    def label(self) -> str:
        o = ";".join(f"{k}={v}" for k, v in self.options)
        return f"{self.effect}@{self.location}" + (f"({o})" if o else "")


def locations(robot: Robot, effect: str) -> list[str]:
    """Every location where ``effect`` applies on ``robot``."""
    return _effect(effect).locations(robot)


def _check_options(effect: str, opts: dict[str, str], where: str) -> tuple[tuple[tuple[str, str], ...], Any]:
    """The options' text with the defaults filled in, and the typed options."""
    eff = _effect(effect)
    allowed = eff.defaults
    for k in opts:
        if k not in allowed:
            ok = ", ".join(allowed) if allowed else "none"
            raise SpecError(f"{where}: option {k!r} is not known for {effect} (options: {ok})")
    full = {**allowed, **opts}
    return tuple(sorted(full.items())), eff.parse(full, where)


def make_instance(effect: str, location: str, options: dict[str, str] | None = None) -> EffectInstance:
    """An effect instance with its options checked and defaulted."""
    text, config = _check_options(effect, dict(options or {}), f"{effect}@{location}")
    return EffectInstance(effect, location, text, config)


def preset(robot: Robot, name: str) -> list[EffectInstance]:
    """The instances of a preset: ``rigid`` (every rigid effect), ``seed`` (rigid, the encoders and the seed
    paper's flexibility at q2, q3 / q1, q2) or ``full`` (the whole vocabulary)."""
    rigid = "+".join(e.name for e in effects.REGISTRY if e.rigid)
    if name == "rigid":
        text = rigid
    elif name == "seed":
        names = robot.joint_names
        rev = [j.name for j in robot.joints if j.kind == "revolute"]
        flex_j = [n for n in ("q2", "q3") if n in names] or rev[1:3]
        flex_l = [n for n in ("q1", "q2") if n in names] or rev[0:2]
        text = "rigid+encoder_eccentricity"
        if flex_j:
            text += "+joint_compliance@" + ",".join(flex_j)
        if flex_l:
            text += "+link_compliance@" + ",".join(flex_l)
    elif name == "full":
        text = "+".join(e.name for e in effects.REGISTRY if not e.hidden and e.in_full)
    else:
        raise SpecError(f"unknown preset {name!r}: presets are {', '.join(PRESETS)}")
    return parse_spec(robot, text)


def _item(robot: Robot, item: str) -> list[EffectInstance]:
    """The instances of one spec item ``EFFECT[@LOC,…][(key=value;…)]``."""
    m = re.fullmatch(r"([a-z_]+)(?:@([^()]+))?(?:\((.*)\))?", item)
    if not m:
        raise SpecError(f"spec item {item!r} is not EFFECT[@LOC,…][(key=value;…)]")
    effect, locs, opts_text = m.group(1), m.group(2), m.group(3)
    valid = locations(robot, effect)
    if locs is None or locs.strip() == "*":
        chosen = valid
    else:
        chosen = [s.strip() for s in locs.split(",")]
        for loc in chosen:
            if loc not in valid:
                raise SpecError(f"{effect} cannot sit at {loc!r} on {robot.name}: valid locations are "
                                f"{', '.join(valid) if valid else 'none'}")
    opts: dict[str, str] = {}
    if opts_text:
        for kv in opts_text.split(";"):
            k, eq, v = kv.partition("=")
            if not eq:
                raise SpecError(f"{item}: option {kv!r} is not key=value")
            opts[k.strip()] = v.strip()
    text, config = _check_options(effect, opts, item)
    return [EffectInstance(effect, loc, text, config) for loc in chosen]


def parse_spec(robot: Robot, text: str) -> list[EffectInstance]:
    """Parse a spec string into effect instances, in a stable order (the text is never read as a path)."""
    text = str(text).strip()
    if not text:
        raise SpecError("empty model spec: give a preset (rigid, seed, full) or effects joined by '+'")
    out: dict[tuple[str, str], EffectInstance] = {}
    for item in _split_items(text):
        for inst in preset(robot, item) if item in PRESETS else _item(robot, item):
            out[(inst.effect, inst.location)] = inst
    return sort_instances(robot, list(out.values()))


def sort_instances(robot: Robot, insts: list[EffectInstance]) -> list[EffectInstance]:
    """Instances in the vocabulary's order, then by location along the chain."""
    order = {n: i for i, n in enumerate(["-"] + robot.joint_names + robot.target_names)}
    rank = {e.name: i for i, e in enumerate(effects.REGISTRY)}
    return sorted(insts, key=lambda e: (rank.get(e.effect, 90), order.get(e.location, 999)))


def _split_items(text: str) -> list[str]:
    items, depth, cur = [], 0, ""
    for ch in text:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
        if ch == "+" and depth == 0:
            items.append(cur.strip())
            cur = ""
        else:
            cur += ch
    items.append(cur.strip())
    if any(not i for i in items):
        raise SpecError(f"spec {text!r} has an empty item between '+' signs")
    return items


def parse_spec_file(robot: Robot, path: str | Path) -> list[EffectInstance]:
    """Read a JSON spec file: a list of ``{"effect", "location", "options"}`` (or a document whose
    ``effects`` or ``model.effects`` is that list, like PARAMS.json)."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(f"{path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise SpecError(f"{path}: not valid JSON: {exc}") from exc
    if isinstance(raw, dict):
        raw = raw.get("effects", (raw.get("model") or {}).get("effects"))
    if not isinstance(raw, list):
        raise SpecError(f"{path}: a JSON spec is a list of {{effect, location, options}}")
    parts = []
    for i, e in enumerate(raw):
        if not isinstance(e, dict) or "effect" not in e:
            raise SpecError(f"{path}: item {i} needs an 'effect'")
        opts = ";".join(f"{k}={v}" for k, v in (e.get("options") or {}).items())
        parts.append(f"{e['effect']}@{e.get('location', '*')}" + (f"({opts})" if opts else ""))
    if not parts:
        raise SpecError(f"{path}: the JSON spec lists no effects")
    try:
        return parse_spec(robot, "+".join(parts))
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from None
