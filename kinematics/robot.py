"""Robots: a serial chain from a URDF plus a cell file (targets, TCP, payload, tracker).

A robot is the serial chain between a named base link and tool link of a URDF (revolute and prismatic
joints; every other joint of the tree is held at zero). Each chain joint ``i`` has a nominal placement
``T_prev_i`` (in the frame of the link before it, at zero joint values) and an axis in its own frame; the link
frame is the joint frame turned by the joint. Masses of every body that rides rigidly on link ``i`` (other
joints held at zero) are lumped into one mass and centre of mass in link ``i``'s frame.

Units: SI inside (m, rad, kg); cell files are in mm and degrees.
"""

from __future__ import annotations

import functools
import importlib.metadata
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import RobotError
from .tcps import Tcp, parse_tcps
from .transforms import Array, pose_to_T

ROBOTS_DIR = Path(__file__).parent / "robots"
BUILTIN = ("kr360-rail", "ur10-tmac", "tiago-hand")
ERD_PREFIX = "example-robot-data:"


def _freeze_fields(obj: object) -> None:
    """Array fields as read-only copies: a cached robot is shared between threads and callers."""
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray):
            v = np.array(v, dtype=float)
            v.setflags(write=False)
            object.__setattr__(obj, f.name, v)


class _Frozen:
    """Unpickled (a robot built in another process) as read-only as built: pickle restores arrays writable."""

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        _freeze_fields(self)


@dataclass(frozen=True)
class Joint(_Frozen):
    """One actuated joint of the chain and the link it moves."""

    name: str
    kind: str
    """``revolute`` or ``prismatic``."""
    axis: Array
    """Unit axis (3,) in the joint frame."""
    R_prev_joint: Array
    """Nominal rotation (3, 3) of the joint frame in the previous link frame."""
    t_prev_joint: Array
    """Nominal origin (3,) [m] of the joint frame in the previous link frame."""
    lower: float
    """Lower limit [rad] or [m]."""
    upper: float
    """Upper limit [rad] or [m]."""
    velocity: float
    """Speed limit [rad/s] or [m/s]."""
    mass: float
    """Mass [kg] of the link this joint moves (bodies rigidly attached included)."""
    com: Array
    """Centre of mass (3,) [m] of that link in the joint (link) frame."""

    def __post_init__(self) -> None:
        _freeze_fields(self)

    @property
    def unit(self) -> str:
        """File unit of the joint value: ``deg`` or ``mm``."""
        return "deg" if self.kind == "revolute" else "mm"

    @property
    def file_scale(self) -> float:
        """File units per SI unit."""
        return float(np.degrees(1.0)) if self.kind == "revolute" else 1000.0


@dataclass(frozen=True)
class Target(_Frozen):
    """A measured point on the end effector (SMR, T-Mac point, marker)."""

    name: str
    p_flange: Array
    """Nominal position (3,) [m] in the flange (tool link) frame."""
    axis: Array
    """Nest axis (3,) in the flange frame: the direction the target faces."""
    known: bool
    """False when the position is only a rough guess to be solved."""

    def __post_init__(self) -> None:
        _freeze_fields(self)


@dataclass(frozen=True)
class Robot(_Frozen):
    """A serial robot with its cell: chain, targets, TCP, payload, default tracker placement."""

    name: str
    description: str
    joints: tuple[Joint, ...]
    targets: tuple[Target, ...]
    T_world_base: Array
    """Placement (4, 4) of the chain's base link in the world frame (identity: the base link is the world)."""
    T_flange_tcp: Array
    payload_mass: float
    """[kg]"""
    payload_com: Array
    """(3,) [m] in the flange frame."""
    T_world_tracker: Array
    """Default tracker placement (4, 4)."""
    tracker_known: bool
    gravity: Array
    """(3,) [m/s²] in the world frame."""
    smr_acceptance: float
    """Half-angle [rad] of an SMR's acceptance cone."""
    urdf_path: str
    cell_path: str
    base_link: str
    tool_link: str
    meta: dict = field(default_factory=dict, compare=False)
    tcps: tuple[Tcp, ...] = ()
    """Named TCPs (:mod:`kinematics.tcps`); the first is ``T_flange_tcp``."""
    nest_sigma: tuple[float, ...] = ()
    """Per target: σ per axis [m] of its nest position relative to the TCPs (NaN: not stated)."""
    urdf_text: str = field(default="", repr=False, compare=False)
    """The URDF itself (read once; a robot loaded from text has no ``urdf_path``)."""
    urdf_spec: str = ""
    """The cell file's ``urdf`` entry as written (what users are shown instead of an install path)."""

    def __post_init__(self) -> None:
        _freeze_fields(self)

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def target_names(self) -> list[str]:
        return [t.name for t in self.targets]

    @property
    def dof(self) -> int:
        return len(self.joints)

    @property
    def lower(self) -> Array:
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> Array:
        return np.array([j.upper for j in self.joints])

    def file_scale(self) -> Array:
        """Per-joint file units per SI unit (deg/rad or mm/m), shape (dof,)."""
        return np.array([j.file_scale for j in self.joints])

    def to_si(self, q_file: Array) -> Array:
        """Joint values (N, dof) from file units (deg, mm) to SI (rad, m)."""
        return np.asarray(q_file, dtype=float) / self.file_scale()

    def to_file(self, q_si: Array) -> Array:
        """Joint values (N, dof) from SI to file units (deg, mm)."""
        return np.asarray(q_si, dtype=float) * self.file_scale()

    def summary(self) -> dict:
        """A JSON-ready description for ``cockpit robots`` and the API."""
        return {
            "name": self.name,
            "description": self.description,
            "joints": [
                {"name": j.name, "type": j.kind, "unit": j.unit,
                 "lower": round(j.lower * j.file_scale, 6), "upper": round(j.upper * j.file_scale, 6)}
                for j in self.joints
            ],
            "targets": [{"name": t.name, "position_mm": (t.p_flange * 1000).round(4).tolist(), "known": t.known}
                        for t in self.targets],
            "tcp_mm": (self.T_flange_tcp[:3, 3] * 1000).round(4).tolist(),
            "tcps": [t.summary() for t in self.tcps],
            "nest_tolerance_mm": [None if not np.isfinite(s) else round(s * 1000, 6) for s in self.nest_sigma],
            "payload": {"mass_kg": self.payload_mass, "com_mm": (self.payload_com * 1000).round(4).tolist()},
            "base_link": self.base_link,
            "tool_link": self.tool_link,
            "urdf": self.urdf_spec,
            "cell": Path(self.cell_path).name,
        }


MAX_CELL_BYTES = 64 << 10
"""A cell file is a few hundred bytes to a few KiB."""
MAX_KEY_PARTS = 8
"""Dotted parts of one TOML key (``a.b.c`` has 3): tomllib's time grows with the square of a key's depth (a 60 KB
``a.a.a…`` took 280 s and 3.5 GB)."""
MAX_KEY_CHARS = 128
"""Characters of one TOML key (all its parts)."""
MAX_NESTING = 16
"""Arrays and inline tables nested in a cell file (tomllib recurses: 5,000 deep is a RecursionError)."""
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


@functools.cache
def erd_share() -> Path | None:
    """The share directory of the example-robot-data package (meshes, robots), or None when it is not installed."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return None
    root = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data"))).resolve()
    return root if root.is_dir() else None


def _erd_root() -> Path:
    share = erd_share()
    if share is None:
        raise RobotError("the package example-robot-data is not installed")
    return share / "robots"


def resolve_urdf(spec: str, cell_dir: Path | None, where: str = "cell.toml") -> Path:
    """Path of a cell file's ``urdf`` entry: relative to the cell file, absolute, or ``example-robot-data:REL``
    (a URDF inside that package's robots folder: nothing outside it is opened, looked at or named)."""
    if spec.startswith(ERD_PREFIX):
        root = _erd_root()
        rel = spec[len(ERD_PREFIX):]
        path = (root / rel).resolve() if rel and not Path(rel).is_absolute() else root
        if not path.is_relative_to(root) or path.suffix.lower() not in (".urdf", ".xml") or not path.is_file():
            raise RobotError(f"{where}: urdf = {spec!r}: not a URDF of the example-robot-data package")
        return path
    if cell_dir is None:
        raise RobotError(f"{where}: names the URDF {spec!r}: give its text too")
    path = Path(spec)
    if not path.is_absolute():
        path = cell_dir / path
    if not path.is_file():
        raise RobotError(f"{where}: URDF not found: {spec!r} (relative to the cell file's folder)")
    return path


def _read_limited(path: Path, limit: int, what: str, where: str) -> str:
    try:
        with open(path, "rb") as fh:
            raw = fh.read(limit + 1)
    except OSError as exc:
        raise RobotError(f"{where}: cannot read the {what} ({exc.strerror})") from None
    if len(raw) > limit:
        raise RobotError(f"{where}: the {what} is larger than {limit >> 20} MiB")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RobotError(f"{where}: the {what} is not UTF-8 text ({exc.reason})") from None


def _vec(cell: dict, key: str, default: list[float], where: str) -> Array:
    v = np.asarray(cell.get(key, default), dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise RobotError(f"{where}: '{key}' must be three finite numbers, got {cell.get(key)!r}")
    return v


def load_robot(name_or_path: str | Path) -> Robot:
    """Load a built-in robot by name (``kr360-rail``, ``ur10-tmac``, ``tiago-hand``) or a cell file (.toml)."""
    key = str(name_or_path)
    if key in BUILTIN:
        path = ROBOTS_DIR / f"{key}.toml"
    else:
        path = Path(key)
        if path.suffix != ".toml" or not path.is_file():
            raise RobotError(
                f"unknown robot {key!r}: give one of {', '.join(BUILTIN)} or the path of a cell file (.toml) "
                "that names its URDF, base_link, tool_link and targets")
    text = _read_limited(path, MAX_CELL_BYTES, "cell file", key)
    return load_robot_text(text, cell_name=str(path), base_dir=path.resolve().parent)


def load_robot_text(cell: str, urdf: str | None = None, *, cell_name: str = "cell.toml",
                    base_dir: str | Path | None = None) -> Robot:
    """A robot from the text of its cell file and (optionally) of its URDF, e.g. an upload held in memory.

    Without ``urdf`` the cell's ``urdf`` entry is read: ``example-robot-data:REL`` from that package, a path
    relative to ``base_dir`` when given. Robots are cached by content: the same texts give the same (read-only)
    robot, a changed file a new one.
    """
    doc = parse_cell(cell, cell_name)
    spec = str(doc["urdf"])
    urdf_path = ""
    if urdf is None:
        path = resolve_urdf(spec, None if base_dir is None else Path(base_dir), cell_name)
        urdf = _read_limited(path, MAX_URDF_BYTES, "URDF", spec)
        urdf_path = str(path)
    return _build(cell, cell_name, urdf, urdf_path)


def check_toml_shape(text: str, where: str) -> None:
    """Bounds on a cell file checked before tomllib reads it (its time and depth grow with them): size
    (:data:`MAX_CELL_BYTES`), dotted parts and characters of a key (:data:`MAX_KEY_PARTS`,
    :data:`MAX_KEY_CHARS`), nesting of arrays and inline tables (:data:`MAX_NESTING`). Strings and comments are
    skipped; the message names the line."""
    size = len(text.encode("utf-8", "surrogatepass"))
    if size > MAX_CELL_BYTES:
        raise RobotError(f"{where}: the cell file has {size} bytes, more than the limit of {MAX_CELL_BYTES >> 10} KiB")
    stack: list[str] = []  # open '[' / '{' of values
    line, i, n = 1, 0, len(text)
    in_key, header, parts, chars = True, False, 1, 0

    def key_char(count: int = 1) -> None:
        nonlocal chars
        chars += count
        if chars > MAX_KEY_CHARS:
            raise RobotError(f"{where}:{line}: a key longer than the limit of {MAX_KEY_CHARS} characters")

    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            if not stack:
                in_key, header, parts, chars = True, False, 1, 0
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        elif c in "\"'":
            q = c * 3 if text.startswith(c * 3, i) else c
            j = i + len(q)
            while j < n and not text.startswith(q, j) and (len(q) == 3 or text[j] != "\n"):
                j += 2 if c == '"' and text[j] == "\\" else 1
            line += text.count("\n", i, j)
            if in_key:
                key_char(j - i)
            i = j + len(q)
            continue
        elif in_key:
            if c == "=":
                in_key = False
            elif c == "[" and not header and chars == 0 and parts == 1 and not stack:
                pass  # a table header [a.b] / [[a.b]]
            elif c == "]" and not stack:
                in_key, header = False, True
            elif c == ".":
                parts += 1
                if parts > MAX_KEY_PARTS:
                    raise RobotError(f"{where}:{line}: a key of more than the limit of {MAX_KEY_PARTS} dotted parts")
            elif not c.isspace():
                key_char()
        elif c in "[{":
            stack.append(c)
            if len(stack) > MAX_NESTING:
                raise RobotError(f"{where}:{line}: arrays and inline tables nested deeper than the limit of "
                                 f"{MAX_NESTING}")
            if c == "{":
                in_key, parts, chars = True, 1, 0
        elif c in "]}":
            if stack:
                stack.pop()
        elif c == "," and stack and stack[-1] == "{":
            in_key, parts, chars = True, 1, 0
        i += 1


_Number = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_URDF_NUMBER * 1e3, le=MAX_URDF_NUMBER * 1e3)]
_Vec3 = Annotated[list[_Number], Field(min_length=3, max_length=3)]
_Angles = Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-360, le=360)]],
                    Field(min_length=3, max_length=3)]


class _Table(BaseModel):
    model_config = ConfigDict(strict=True, extra="allow")


class TargetEntry(_Table):
    name: str
    position_mm: _Vec3 = [0.0, 0.0, 0.0]
    axis: _Vec3 = [0.0, 0.0, 1.0]
    known: bool = True

    @field_validator("axis")
    @classmethod
    def _nonzero(cls, v: list[float]) -> list[float]:
        if math.hypot(*v) < 1e-9:
            raise ValueError("the nest axis must not be zero")
        return v


class PayloadEntry(_Table):
    mass_kg: Annotated[float, Field(allow_inf_nan=False, ge=0, le=1e5)] = 0.0
    com_mm: _Vec3 = [0.0, 0.0, 0.0]


class TrackerEntry(_Table):
    position_mm: _Vec3 = [0.0, 0.0, 0.0]
    rpy_deg: _Angles = [0.0, 0.0, 0.0]
    known: bool = True


class CellFile(_Table):
    """The schema of a cell file (TOML): every refusal names the key. ``tcp``/``tcps`` and the nest tolerances are
    checked by :func:`kinematics.tcps.parse_tcps`."""

    name: str
    description: str = ""
    urdf: str
    base_link: str
    tool_link: str
    joints: list[str] | None = None
    gravity: _Vec3 = [0.0, 0.0, -9.80665]
    smr_acceptance_deg: Annotated[float, Field(allow_inf_nan=False, gt=0, le=180)] = 30.0
    payload: PayloadEntry = PayloadEntry()
    tracker: TrackerEntry = TrackerEntry()
    targets: list[TargetEntry]

    @field_validator("gravity")
    @classmethod
    def _gravity(cls, v: list[float]) -> list[float]:
        if math.hypot(*v) > 100:
            raise ValueError("gravity must be at most 100 m/s² long")
        return v

    @model_validator(mode="after")
    def _links(self) -> CellFile:
        if self.base_link == self.tool_link:
            raise ValueError(f"base_link and tool_link are both {self.base_link!r}: the chain has no joint")
        return self


def _schema_message(exc: ValidationError, where: str) -> str:
    e = exc.errors(include_url=False)[0]
    loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in e["loc"]).lstrip(".")
    if e["type"] == "missing":
        head, _, last = loc.rpartition(".")
        return f"{where}: {head + ': ' if head else ''}missing '{last}'"
    msg = str(e["msg"]).removeprefix("Value error, ")
    got = repr(e.get("input"))
    got = got if len(got) <= 60 else got[:57] + "..."
    return f"{where}: {loc + ': ' if loc else ''}{msg}" + ("" if e["type"] == "value_error" else f", got {got}")


def read_toml(text: str, where: str) -> dict:
    """A cell file's TOML read within bounds (:func:`check_toml_shape` first), not yet checked."""
    check_toml_shape(text, where)
    try:
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise RobotError(f"{where}: not a valid TOML cell file: {exc}") from None


def parse_cell(text: str, where: str) -> dict:
    """A cell file's text read (:func:`read_toml`) and checked against :class:`CellFile`."""
    cell = read_toml(text, where)
    try:
        CellFile.model_validate(cell)
    except ValidationError as exc:
        raise RobotError(_schema_message(exc, where)) from None
    return cell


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


def _base_to_tool(model, cell: dict, where: str, urdf_name: str) -> tuple[int, int, list[int]]:
    """The base and tool frame ids and the joint ids from the base link down to the tool link."""
    def frame_id(name: str) -> int:
        if not model.existFrame(name):
            raise RobotError(f"{where}: link {name!r} is not in {urdf_name}")
        return model.getFrameId(name)

    base_f = frame_id(cell["base_link"])
    tool_f = frame_id(cell["tool_link"])
    base_joint = model.frames[base_f].parentJoint
    # Walk from the tool up to the base link's joint.
    chain: list[int] = []
    j = model.frames[tool_f].parentJoint
    while j != base_joint:
        if j == 0:
            raise RobotError(f"{where}: tool link {cell['tool_link']!r} is not below base link {cell['base_link']!r}")
        chain.append(j)
        j = model.parents[j]
    chain.reverse()
    return base_f, tool_f, chain


def _lumped_inertias(model, data, chain: list[int]) -> dict:
    """Every body's inertia lumped onto its nearest chain ancestor, per chain joint."""
    import pinocchio as pin

    chain_set = set(chain)
    # Lump every body onto its nearest chain ancestor.
    lumped = {c: pin.Inertia.Zero() for c in chain}
    for k in range(1, model.njoints):
        a = k
        while a != 0 and a not in chain_set:
            a = model.parents[a]
        if a == 0:
            continue
        placement = data.oMi[a].actInv(data.oMi[k])
        lumped[a] += placement.act(model.inertias[k])
    return lumped


def _chain_joints(model, data, chain: list[int], prev, lumped: dict) -> tuple[list[Joint], Any]:
    """The chain's joints (placement relative to the previous one, limits, lumped mass); and the last placement."""
    joints: list[Joint] = []
    for jid in chain:
        jm = model.joints[jid]
        short = jm.shortname()
        kind, axis = _joint_kind_axis(jm, short, model.names[jid])
        M = prev.actInv(data.oMi[jid])
        iq, iv = jm.idx_q, jm.idx_v
        lo, hi = float(model.lowerPositionLimit[iq]), float(model.upperPositionLimit[iq])
        if "RUB" in short or not np.isfinite(lo) or not np.isfinite(hi) or hi <= lo or hi - lo > 1e6:
            lo, hi = (-np.pi, np.pi) if kind == "revolute" else (-1.0, 1.0)
        inertia = lumped[jid]
        joints.append(Joint(
            name=model.names[jid], kind=kind, axis=axis,
            R_prev_joint=np.array(M.rotation), t_prev_joint=np.array(M.translation),
            lower=lo, upper=hi, velocity=float(model.velocityLimit[iv]) or 1.0,
            mass=float(inertia.mass), com=np.array(inertia.lever)))
        prev = data.oMi[jid]
    return joints, prev


def _cell_targets(cell: dict, where: str, R_lt: Array, t_lt: Array) -> list[Target]:
    """The cell file's targets, moved from the tool link's frame into the flange frame."""
    targets = []
    names_seen: set[str] = set()
    for i, t in enumerate(cell["targets"]):
        tw = f"{where}: targets[{i}]"
        if "name" not in t:
            raise RobotError(f"{tw}: missing 'name'")
        nm = str(t["name"])
        if nm in names_seen or nm == "TCP":
            raise RobotError(f"{tw}: target name {nm!r} is used twice or reserved")
        names_seen.add(nm)
        p = _vec(t, "position_mm", [0, 0, 0], tw) / 1000.0
        ax = _vec(t, "axis", [0, 0, 1], tw)
        ax = ax / np.linalg.norm(ax)
        targets.append(Target(nm, R_lt @ p + t_lt, R_lt @ ax, bool(t.get("known", True))))
    return targets


@lru_cache(maxsize=16)
def _build(cell_text: str, cell_path: str, urdf_text: str, urdf_path: str) -> Robot:
    import pinocchio as pin  # imported here: keeps `import kinematics` light

    where = cell_path
    cell = parse_cell(cell_text, where)
    urdf_name = str(cell["urdf"])
    check_urdf(urdf_text, urdf_name, str(cell["base_link"]), str(cell["tool_link"]), where)
    try:
        model = pin.buildModelFromXML(urdf_text)
    except Exception as exc:  # pinocchio raises plain RuntimeError / ValueError
        raise RobotError(f"{urdf_name}: pinocchio cannot parse the URDF: {exc}") from None
    data = model.createData()
    q0 = pin.neutral(model)
    pin.forwardKinematics(model, data, q0)
    pin.updateFramePlacements(model, data)

    base_f, tool_f, chain = _base_to_tool(model, cell, where, urdf_name)
    oM_base = data.oMf[base_f]
    joints, prev = _chain_joints(model, data, chain, oM_base, _lumped_inertias(model, data, chain))
    listed = cell.get("joints")
    if listed is not None and list(listed) != [jt.name for jt in joints]:
        raise RobotError(f"{where}: 'joints' lists {listed} but the chain {cell['base_link']} → "
                         f"{cell['tool_link']} of {urdf_name} has {[jt.name for jt in joints]}")
    T_last_tool = np.array(prev.actInv(data.oMf[tool_f]).homogeneous)
    # The model's flange frame is the last joint's link frame; a tool link offset from it is folded into
    # the targets, the TCP and the payload, which the cell file gives in the tool link's frame.
    R_lt, t_lt = T_last_tool[:3, :3], T_last_tool[:3, 3]

    targets = _cell_targets(cell, where, R_lt, t_lt)
    tcps, nest_sigma = parse_tcps(cell, where, T_last_tool, [(t.name, t.p_flange) for t in targets])
    pl = cell.get("payload", {})
    tr = cell.get("tracker", {})
    T_wt = pose_to_T(_vec(tr, "position_mm", [0, 0, 0], f"{where}: tracker") / 1000.0,
                     np.radians(_vec(tr, "rpy_deg", [0, 0, 0], f"{where}: tracker")))
    return Robot(
        name=str(cell["name"]), description=str(cell.get("description", "")),
        joints=tuple(joints), targets=tuple(targets),
        T_world_base=np.array(oM_base.homogeneous),
        T_flange_tcp=tcps[0].T_flange_tcp, payload_mass=float(pl.get("mass_kg", 0.0)),
        payload_com=R_lt @ (_vec(pl, "com_mm", [0, 0, 0], f"{where}: payload") / 1000.0) + t_lt,
        T_world_tracker=T_wt, tracker_known=bool(tr.get("known", True)),
        gravity=_vec(cell, "gravity", [0, 0, -9.80665], where),
        smr_acceptance=float(np.radians(cell.get("smr_acceptance_deg", 30.0))),
        urdf_path=urdf_path, cell_path=cell_path,
        base_link=str(cell["base_link"]), tool_link=str(cell["tool_link"]),
        urdf_text=urdf_text, urdf_spec=urdf_name,
        tcps=tcps, nest_sigma=nest_sigma,
    )


def _joint_kind_axis(jm, short: str, name: str) -> tuple[str, Array]:
    unit = {"X": [1.0, 0, 0], "Y": [0, 1.0, 0], "Z": [0, 0, 1.0]}
    if short.startswith("JointModelR") and short[-1] in unit and "Unaligned" not in short:
        return "revolute", np.array(unit[short[-1]])
    if short.startswith("JointModelP") and short[-1] in unit and "Unaligned" not in short:
        return "prismatic", np.array(unit[short[-1]])
    if short in ("JointModelRevoluteUnaligned", "JointModelRevoluteUnboundedUnaligned"):
        return "revolute", np.array(jm.extract().axis, dtype=float)
    if short == "JointModelPrismaticUnaligned":
        return "prismatic", np.array(jm.extract().axis, dtype=float)
    raise RobotError(f"joint {name!r} is a {short}: only revolute and prismatic joints can be in the chain")
