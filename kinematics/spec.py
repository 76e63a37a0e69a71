"""Model specs: which effects, at which locations, with which options.

Grammar (also accepted: a JSON file holding a list of ``{"effect", "location", "options"}``)::

    SPEC  := ITEM ("+" ITEM)*
    ITEM  := PRESET | EFFECT ["@" LOC ("," LOC)*] ["(" KEY "=" VALUE (";" KEY "=" VALUE)* ")"]

``LOC`` omitted or ``*`` means every location where the effect applies. Presets: ``rigid``, ``seed``, ``full``.
Examples: ``rigid``, ``seed+joint_harmonic@q2(orders=2,3,30)``, ``rigid+joint_error_map@q3(knots=13)``,
``link_compliance@q2(entries=ry_my,rx_mx)``, ``rail_local_anomaly(knots=21;components=y,z)``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from .errors import SpecError
from .robot import Robot

EFFECTS = (
    "tracker_frame", "smr_offset", "rail_geometry", "link_geometry", "joint_offset", "encoder_eccentricity",
    "joint_harmonic", "joint_error_map", "joint_compliance", "link_compliance", "payload", "thermal_expansion",
    "tracker_drift", "rail_straightness", "rail_local_anomaly",
)
HIDDEN_EFFECTS = ("axis_wobble",)
"""Effects the simulator can give a hidden robot but that are outside the model vocabulary (never a preset,
never a diagnosis candidate): ``axis_wobble`` tilts a joint's axis by a tilt whose direction turns at ``order``
times the joint angle (an elliptical bearing race), to test that the diagnosis says ``unexplained``."""
PRESETS = ("rigid", "seed", "full")
DEFLECTIONS = ("tx", "ty", "tz", "rx", "ry", "rz")
WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")
OPTIONS: dict[str, dict[str, str]] = {
    "joint_harmonic": {"orders": "2,3"},
    "joint_error_map": {"knots": "9"},
    "link_compliance": {"entries": "diag"},
    "rail_straightness": {"order": "3", "components": "x,y,z,rx,ry,rz"},
    "rail_local_anomaly": {"knots": "21", "components": "x,y,z,rx,ry,rz"},
    "axis_wobble": {"order": "2"},
}


@dataclass(frozen=True)
class EffectInstance:
    """One effect at one location with its options (already validated and defaulted)."""

    effect: str
    location: str
    options: tuple[tuple[str, str], ...] = field(default=())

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
    rev = [j.name for j in robot.joints if j.kind == "revolute"]
    pri = [j.name for j in robot.joints if j.kind == "prismatic"]
    alln = robot.joint_names
    table = {
        "tracker_frame": ["-"], "tracker_drift": ["-"], "payload": ["-"],
        "smr_offset": robot.target_names,
        "rail_geometry": pri, "rail_straightness": pri, "rail_local_anomaly": pri,
        "link_geometry": rev, "joint_offset": alln,
        "encoder_eccentricity": rev, "joint_harmonic": rev, "joint_error_map": alln,
        "joint_compliance": alln, "link_compliance": alln, "thermal_expansion": alln,
        "axis_wobble": rev,
    }
    return table[effect]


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


def _check_options(effect: str, opts: dict[str, str], where: str) -> tuple[tuple[str, str], ...]:
    allowed = OPTIONS.get(effect, {})
    for k in opts:
        if k not in allowed:
            ok = ", ".join(allowed) if allowed else "none"
            raise SpecError(f"{where}: option {k!r} is not known for {effect} (options: {ok})")
    full = {**allowed, **opts}
    if "orders" in full:
        orders = parse_int_list(full["orders"], where)
        if not orders or min(orders) < 2:
            raise SpecError(f"{where}: harmonic orders start at 2 (order 1 is encoder_eccentricity)")
    if "knots" in full:
        n = parse_int_list(full["knots"], where)
        if len(n) != 1 or n[0] < 2:
            raise SpecError(f"{where}: knots must be one whole number ≥ 2")
    if "order" in full:
        n = parse_int_list(full["order"], where)
        if len(n) != 1 or n[0] < 1:
            raise SpecError(f"{where}: order must be one whole number ≥ 1")
    if "entries" in full:
        compliance_entries(full["entries"], where)
    if "components" in full:
        for c in full["components"].split(","):
            if c.strip() not in ("x", "y", "z", "rx", "ry", "rz"):
                raise SpecError(f"{where}: component {c!r} is not one of x, y, z, rx, ry, rz")
    return tuple(sorted(full.items()))


def make_instance(effect: str, location: str, options: dict[str, str] | None = None) -> EffectInstance:
    """An effect instance with its options checked and defaulted."""
    label = f"{effect}@{location}"
    return EffectInstance(effect, location, _check_options(effect, dict(options or {}), label))


def preset(robot: Robot, name: str) -> list[EffectInstance]:
    """The instances of a preset: ``rigid``, ``seed`` or ``full``."""
    names = robot.joint_names
    if name == "rigid":
        text = "tracker_frame+smr_offset+rail_geometry+link_geometry+joint_offset"
    elif name == "seed":
        flex_j = [n for n in ("q2", "q3") if n in names] or [j.name for j in robot.joints
                                                             if j.kind == "revolute"][1:3]
        flex_l = [n for n in ("q1", "q2") if n in names] or [j.name for j in robot.joints
                                                             if j.kind == "revolute"][0:2]
        text = "rigid+encoder_eccentricity"
        if flex_j:
            text += "+joint_compliance@" + ",".join(flex_j)
        if flex_l:
            text += "+link_compliance@" + ",".join(flex_l)
    elif name == "full":
        text = "+".join(e for e in EFFECTS)
    else:
        raise SpecError(f"unknown preset {name!r}: presets are {', '.join(PRESETS)}")
    return parse_spec(robot, text)


def parse_spec(robot: Robot, text: str) -> list[EffectInstance]:
    """Parse a spec string (or the path of a JSON spec file) into effect instances, in a stable order."""
    text = str(text).strip()
    if text.endswith(".json") and Path(text).is_file():
        return _from_json(robot, Path(text))
    if not text:
        raise SpecError("empty model spec: give a preset (rigid, seed, full) or effects joined by '+'")
    out: dict[tuple[str, str], EffectInstance] = {}
    for item in _split_items(text):
        if item in PRESETS:
            for inst in preset(robot, item):
                out[(inst.effect, inst.location)] = inst
            continue
        m = re.fullmatch(r"([a-z_]+)(?:@([^()]+))?(?:\((.*)\))?", item)
        if not m:
            raise SpecError(f"spec item {item!r} is not EFFECT[@LOC,…][(key=value;…)]")
        effect, locs, opts_text = m.group(1), m.group(2), m.group(3)
        if effect not in EFFECTS and effect not in HIDDEN_EFFECTS:
            raise SpecError(f"unknown effect {effect!r}: effects are {', '.join(EFFECTS)}; presets {', '.join(PRESETS)}")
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
        checked = _check_options(effect, opts, item)
        for loc in chosen:
            out[(effect, loc)] = EffectInstance(effect, loc, checked)
    return sort_instances(robot, list(out.values()))


def sort_instances(robot: Robot, insts: list[EffectInstance]) -> list[EffectInstance]:
    order = {n: i for i, n in enumerate(["-"] + robot.joint_names + robot.target_names)}
    return sorted(insts, key=lambda e: (EFFECTS.index(e.effect) if e.effect in EFFECTS else 90,
                                        order.get(e.location, 999)))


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


def _from_json(robot: Robot, path: Path) -> list[EffectInstance]:
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise SpecError(f"{path}: not valid JSON: {exc}") from exc
    if isinstance(raw, dict):
        raw = raw.get("effects", raw.get("model", {}).get("effects"))
    if not isinstance(raw, list):
        raise SpecError(f"{path}: a JSON spec is a list of {{effect, location, options}}")
    parts = []
    for i, e in enumerate(raw):
        if not isinstance(e, dict) or "effect" not in e:
            raise SpecError(f"{path}: item {i} needs an 'effect'")
        opts = ";".join(f"{k}={v}" for k, v in (e.get("options") or {}).items())
        parts.append(f"{e['effect']}@{e.get('location', '*')}" + (f"({opts})" if opts else ""))
    return parse_spec(robot, "+".join(parts))
