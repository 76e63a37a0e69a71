"""Named tool centre points and the nest tolerance of a cell file.

A cell file may define several TCPs on the end effector, in the tool link's frame like the targets (the seed
validates "two TCP locations 150 mm apart")::

    nest_tolerance_mm = 0.02        # σ per axis [mm] of every nest position relative to the TCPs (e.g. CMM)
    [tcp]                           # the TCP named "TCP" (kept for existing cell files)
    position_mm = [450, 0, 0]
    rpy_deg = [0, 0, 0]
    [[tcps]]                        # more named TCPs
    name = "drill"
    position_mm = [450, 150, 0]
    rpy_deg = [0, 0, 0]
    target = "S4"                   # optional: a target sits at this tool point (a direct TCP measurement)

A target may override the tolerance with its own ``tolerance_mm``. The TCPs and the nests are rigid parts of
one end effector: the calibration moves them together wherever the data cannot tell a nest from the flange
(:mod:`kinematics.validation` reports those directions); a TCP with a ``target`` takes that target's calibrated
position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import RobotError
from .transforms import Array, pose_to_T, xyz_from_rot

DEFAULT_TCP = "TCP"


@dataclass(frozen=True)
class Tcp:
    """A named tool centre point on the end effector."""

    name: str
    T_flange_tcp: Array
    """(4, 4) placement in the flange (last link) frame [m]."""
    target: str | None = None
    """Name of a target that sits at this tool point (measured directly), or None."""

    def __post_init__(self) -> None:
        T = np.array(self.T_flange_tcp, dtype=float)
        T.setflags(write=False)
        object.__setattr__(self, "T_flange_tcp", T)

    def summary(self) -> dict:
        """JSON-ready: position [mm] and x-y-z angles [deg] in the flange frame, the target at it."""
        return {"name": self.name, "position_mm": (self.T_flange_tcp[:3, 3] * 1000).round(4).tolist(),
                "rpy_deg": np.degrees(xyz_from_rot(self.T_flange_tcp[:3, :3])).round(6).tolist(),
                "target": self.target}


def _vec(d: dict, key: str, default: list[float] | None, where: str) -> Array:
    if key not in d and default is None:
        raise RobotError(f"{where}: missing '{key}'")
    v = np.asarray(d.get(key, default), dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise RobotError(f"{where}: '{key}' must be three finite numbers, got {d.get(key)!r}")
    return v


def _tolerance(d: dict, key: str, where: str) -> float:
    v = d.get(key)
    if v is None:
        return float("nan")
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
        raise RobotError(f"{where}: '{key}' must be a positive number of mm, got {v!r}")
    return float(v) / 1000.0


def parse_tcps(cell: dict, where: str, T_last_tool: Array, targets: list[tuple[str, Array]]
               ) -> tuple[tuple[Tcp, ...], tuple[float, ...]]:
    """The TCPs (``[tcp]`` → "TCP", then ``[[tcps]]``) and every target's nest σ [m] (NaN: not stated).

    ``T_last_tool``: the tool link in the flange frame; ``targets``: (name, position in the flange frame).
    """
    names = [n for n, _ in targets]
    out: list[Tcp] = []
    entries: list[tuple[str, dict]] = []
    if "tcp" in cell or "tcps" not in cell:
        tcp = cell.get("tcp", {})
        if not isinstance(tcp, dict):
            raise RobotError(f"{where}: 'tcp' must be a table")
        entries.append((f"{where}: tcp", {"name": DEFAULT_TCP, **tcp}))
    tcps = cell.get("tcps", [])
    if not isinstance(tcps, list) or not all(isinstance(t, dict) for t in tcps):
        raise RobotError(f"{where}: 'tcps' must be an array of tables ([[tcps]])")
    entries += [(f"{where}: tcps[{i}]", t) for i, t in enumerate(tcps)]
    for tw, t in entries:
        name = t.get("name")
        if not isinstance(name, str) or not name:
            raise RobotError(f"{tw}: missing 'name'")
        if name in names or any(o.name == name for o in out):
            raise RobotError(f"{tw}: TCP name {name!r} is used twice (TCP and target names share one namespace)")
        tgt = t.get("target")
        if tgt is not None and tgt not in names:
            raise RobotError(f"{tw}: 'target' {tgt!r} is not a target of the cell ({', '.join(names)})")
        rpy = np.radians(_vec(t, "rpy_deg", [0, 0, 0], tw))
        if tgt is not None and "position_mm" not in t:
            T_ft = T_last_tool @ pose_to_T(np.zeros(3), rpy)
            T_ft[:3, 3] = dict(targets)[tgt]  # the target's position (flange frame)
        else:
            T_ft = T_last_tool @ pose_to_T(_vec(t, "position_mm", [0, 0, 0], tw) / 1000.0, rpy)
        out.append(Tcp(name, T_ft, tgt))
    tol = _tolerance(cell, "nest_tolerance_mm", where)
    sig = []
    for i, t in enumerate(cell.get("targets", [])):
        own = _tolerance(t, "tolerance_mm", f"{where}: targets[{i}]") if isinstance(t, dict) else float("nan")
        sig.append(own if np.isfinite(own) else tol)
    return tuple(out), tuple(sig)


def tcp_names(robot) -> list[str]:  # noqa: ANN001 - a Robot (robot.py imports this module)
    return [t.name for t in robot.tcps]


def find_tcp(robot, name: str | None) -> Tcp:  # noqa: ANN001
    """The robot's TCP called ``name`` (None: the default one); a clear error lists the names."""
    if not robot.tcps:
        return Tcp(DEFAULT_TCP, robot.T_flange_tcp)
    if name is None:
        return robot.tcps[0]
    for t in robot.tcps:
        if t.name == name:
            return t
    raise RobotError(f"{robot.name} has no TCP {name!r}; its TCPs: {', '.join(tcp_names(robot))}")


def apply_nest_priors(model) -> list[str]:  # noqa: ANN001 - a FlexibleModel (model.py imports robot.py)
    """Priors N(nominal, σ²) on every ``smr_offset`` component whose nest σ the cell file states (a prior
    already set is kept). Returns the parameters given a prior."""
    from .effects.smr_offset import SmrOffset

    reg = model.registry
    out = []
    for t, s in zip(model.robot.targets, model.robot.nest_sigma, strict=False):
        if not np.isfinite(s) or not model.has(SmrOffset.name, t.name):
            continue
        for c in "xyz":
            nm = f"{SmrOffset.name}.{t.name}.{c}"
            if not np.isfinite(reg.prior_sigma[reg.index(nm)]):
                reg.set_prior(nm, float(s))
                out.append(nm)
    return out
