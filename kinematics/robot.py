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
from dataclasses import dataclass, field, fields
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from .cell_file import MAX_CELL_BYTES, parse_cell
from .errors import RobotError
from .tcps import Tcp, parse_tcps
from .transforms import Array, pose_to_T
from .urdf_checks import MAX_URDF_BYTES, check_urdf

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
