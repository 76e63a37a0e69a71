"""Checks of a URDF before pinocchio parses it: size, no DOCTYPE, joints, links and degrees of freedom (the
model's memory), a tree, finite numbers, the chain between the base and the tool link; each refusal names the
limit or the element."""

from __future__ import annotations

import math
import re
from typing import Any

from .errors import RobotError

MAX_URDF_BYTES = 4 << 20
"""The largest URDF of example-robot-data is 0.2 MB."""
MAX_URDF_JOINTS = 1000
"""Joints in a URDF (the largest of example-robot-data, TIAGo dual, has 129); pinocchio's parser recurses
along the tree and crashes the process on chains of a few thousand. Links: at most one more."""
MAX_URDF_DOF = 128
"""Degrees of freedom (moving joints: revolute, continuous, prismatic 1, planar 3, floating 6) in the whole URDF.
pinocchio's model data grows with their cube, about 64·n³ bytes (measured: 100 → 65 MB, 128 → 136 MB and 0.2 s,
150 → 217 MB, 400 → 4.1 GB); the most of example-robot-data is 101 (TIAGo dual)."""
MAX_CHAIN_DOF = 32
"""Moving (revolute, prismatic) joints between the base and the tool link."""
MAX_URDF_NUMBER = 1e6
"""Largest magnitude of a URDF number (lengths in m, angles in rad, masses in kg)."""
_MOVING = ("revolute", "continuous", "prismatic")
_DOF = {"revolute": 1, "continuous": 1, "prismatic": 1, "planar": 3, "floating": 6}


def _refuse_doctype(text: str, name: str) -> None:
    """Parse (never pattern-match) for a DOCTYPE or an entity declaration anywhere, comments and all: expat
    reports them before anything they declare is used or fetched."""
    import xml.parsers.expat

    def refuse(*_: object) -> None:
        raise RobotError(f"{name}: a URDF must not have a DOCTYPE or declare entities")

    p = xml.parsers.expat.ParserCreate()
    p.StartDoctypeDeclHandler = refuse
    p.EntityDeclHandler = refuse
    try:
        p.Parse(text, True)
    except xml.parsers.expat.ExpatError:
        pass  # not well-formed: said by the tree's parse, with its line and column


def _numbers(el: Any, attr: str, count: int, name: str, what: str, bound: float = MAX_URDF_NUMBER
             ) -> list[float] | None:
    """``count`` finite numbers within ``bound`` from the attribute (None when it is absent)."""
    raw = el.get(attr)
    if raw is None:
        return None
    try:
        v = [float(x) for x in raw.split()]
    except ValueError:
        v = []
    if len(v) != count or not all(math.isfinite(x) and abs(x) <= bound for x in v):
        shown = raw if len(raw) <= 40 else raw[:37] + "..."
        within = "" if bound == math.inf else f" within ±{bound:g}"
        raise RobotError(f"{name}: {what} <{el.tag} {attr}={shown!r}>: must be {count} finite number"
                         f"{'s' if count > 1 else ''}{within}")
    return v


def _check_urdf_numbers(root: Any, name: str) -> None:
    """The numbers the model is built from: joint origins, axes and limits, link masses and inertias."""
    for j in root.findall("joint"):
        what = f"joint {j.get('name')!r}"
        for o in j.findall("origin"):
            _numbers(o, "xyz", 3, name, what)
            _numbers(o, "rpy", 3, name, what)
        moving = j.get("type") in _MOVING
        for a in j.findall("axis"):
            axis = _numbers(a, "xyz", 3, name, what)
            if moving and axis is not None and math.hypot(*axis) < 1e-9:
                raise RobotError(f"{name}: {what} <axis xyz={a.get('xyz')!r}>: the axis must not be zero")
        for lim in j.findall("limit"):
            lo, hi = (_numbers(lim, k, 1, name, what, math.inf) for k in ("lower", "upper"))  # ±1e16: no limit
            for k in ("velocity", "effort"):
                _numbers(lim, k, 1, name, what, math.inf)
            if moving and lo is not None and hi is not None and lo[0] > hi[0]:
                raise RobotError(f"{name}: {what} <limit>: lower {lo[0]:g} is above upper {hi[0]:g}")
    for lk in root.findall("link"):
        what = f"link {lk.get('name')!r}"
        for inertial in lk.findall("inertial"):
            for o in inertial.findall("origin"):
                _numbers(o, "xyz", 3, name, what)
                _numbers(o, "rpy", 3, name, what)
            for m in inertial.findall("mass"):
                mass = _numbers(m, "value", 1, name, what)
                if mass is not None and mass[0] < 0:
                    raise RobotError(f"{name}: {what} <mass value={m.get('value')!r}>: a mass must not be negative")
            for i in inertial.findall("inertia"):
                for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                    _numbers(i, k, 1, name, what)


def check_urdf(text: str, name: str, base_link: str, tool_link: str, where: str) -> None:
    """Checks of a URDF before pinocchio parses it: size, no DOCTYPE / entities, well-formed, joints and links
    within :data:`MAX_URDF_JOINTS`, degrees of freedom within :data:`MAX_URDF_DOF` (the model's memory), links
    forming a tree, finite numbers (origins, axes, limits, masses), the base and tool links in it, the chain between
    them within :data:`MAX_CHAIN_DOF` moving joints. Raises :class:`RobotError` naming the limit or the element."""
    import xml.etree.ElementTree as ET

    size = len(text.encode("utf-8"))
    if size > MAX_URDF_BYTES:
        raise RobotError(f"{name}: {size} bytes, more than the limit of {MAX_URDF_BYTES >> 20} MiB")
    _refuse_doctype(text, name)
    n_joints = len(re.findall(r"<joint[\s>/]", text))
    if n_joints > MAX_URDF_JOINTS:  # before building a tree of them
        raise RobotError(f"{name}: {n_joints} joints, more than the limit of {MAX_URDF_JOINTS} joints in a URDF")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise RobotError(f"{name}: not well-formed XML ({exc})") from None
    if root.tag != "robot":
        raise RobotError(f"{name}: the root element is <{root.tag}>, not <robot>")
    link_elements = root.findall("link")
    if len(link_elements) > MAX_URDF_JOINTS + 1:
        raise RobotError(f"{name}: {len(link_elements)} links, more than the limit of {MAX_URDF_JOINTS + 1} links "
                         "in a URDF")
    links = {lk.get("name") for lk in link_elements}
    parent: dict[str, tuple[str, str, str]] = {}  # child link → (parent link, joint name, joint type)
    for j in root.findall("joint"):
        jn = str(j.get("name"))
        pl, cl = j.find("parent"), j.find("child")
        p = None if pl is None else pl.get("link")
        c = None if cl is None else cl.get("link")
        for lk in (p, c):
            if lk not in links:
                raise RobotError(f"{name}: joint {jn!r} names link {lk!r}, which is not in the URDF")
        if c in parent:
            raise RobotError(f"{name}: link {c!r} is the child of two joints ({parent[c][1]!r} and {jn!r})")
        parent[str(c)] = (str(p), jn, str(j.get("type")))
    for lk in parent:
        seen, a = 0, lk
        while a in parent:
            a = parent[a][0]
            seen += 1
            if seen > len(parent):
                raise RobotError(f"{name}: the links do not form a tree (link {lk!r} has a loop above it)")
    dof = sum(_DOF.get(kind, 0) for _, _, kind in parent.values())
    if dof > MAX_URDF_DOF:
        raise RobotError(f"{name}: {dof} degrees of freedom (moving joints), more than the limit of {MAX_URDF_DOF} "
                         "in a URDF (the model's memory grows with their cube)")
    _check_urdf_numbers(root, name)
    for lk in (base_link, tool_link):
        if lk not in links:
            raise RobotError(f"{where}: link {lk!r} is not in {name}")
    moving, a = 0, tool_link
    while a != base_link:
        if a not in parent:
            raise RobotError(f"{where}: tool link {tool_link!r} is not below base link {base_link!r}")
        a, _, kind = parent[a]
        moving += kind in _MOVING
    if moving == 0:
        raise RobotError(f"{where}: no moving joint between base link {base_link!r} and tool link {tool_link!r}: "
                         "a robot needs at least one")
    if moving > MAX_CHAIN_DOF:
        raise RobotError(f"{where}: {moving} moving joints between base link {base_link!r} and tool link "
                         f"{tool_link!r}, more than the limit of {MAX_CHAIN_DOF}")
