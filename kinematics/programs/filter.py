"""A robot program filtered through a calibration: every Cartesian target replaced by the one that, commanded to
the nominal controller, puts the real (calibrated) TCP on the original target.

For a target ``T`` (the program's frame and tool): ``q* = compensated_ik(calibrated model with that tool, T)``
(:func:`kinematics.compensate.compensated_ik`, the rail held where the target or the program before it puts it),
then ``T_cmd = nominal forward kinematics(q*)`` with the same tool, written back in the program's frame. The IK is
seeded with the last joint position the program commanded before the target (its joint moves), else zero: the
configuration (KUKA's S and T, ABB's cf) is kept as written and not decoded. Everything but the numbers of a
corrected target stays byte for byte; the line of each corrected target gets a comment with its correction in mm
(and degrees); a target not reached, or one whose tool or base the program does not declare, stays as written
and gets a comment saying why; targets outside the calibration's envelope are corrected and named.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import ModuleType

import numpy as np

from ..compensate import compensated_ik, model_for_tcp, model_with_tcp
from ..envelope import Envelope
from ..errors import DataFileError
from ..model import Context, FlexibleModel
from ..prediction import context_for, limits
from ..robot import Robot
from ..tcps import find_tcp
from ..transforms import Array, inv_T, make_T, rotation_angle
from .common import MAX_TARGETS, Target, axis_names

UNCHANGED_MM, UNCHANGED_DEG = 5e-4, 2e-5
"""A target whose correction is below both [mm, deg] stays as written (a few times the IK's tolerance, 0.1 µm and
0.1 µrad: a nominal calibration changes no byte)."""


@dataclass
class FilterResult:
    """The filtered program and what happened to each Cartesian target."""

    files: dict[str, str]
    """File name → filtered text (the same names as the input)."""
    rows: list[dict] = field(default_factory=list)
    """Per Cartesian target: ``file``, ``line``, ``status`` (``corrected``, ``unchanged``: its correction rounds
    to nothing at the written precision, ``not corrected``), ``correction_mm``, ``correction_deg``, ``reason`` (why
    not corrected), ``outside`` (what lies outside the calibration's envelope: ``q2 by 3.100 deg``; '' inside)."""
    warnings: list[str] = field(default_factory=list)
    """``FILE:LINE: …`` of what the program declares that the filter could not read (used instead: said)."""

    @property
    def not_corrected(self) -> list[dict]:
        return [r for r in self.rows if r["status"] == "not corrected"]

    @property
    def outside(self) -> list[dict]:
        return [r for r in self.rows if r["outside"]]


def _seeds(robot: Robot, targets: list[Target], T_world: dict[int, Array]) -> dict[int, Array]:
    """Per Cartesian target (by index), the joint seed [rad, m]: the last joint position commanded before it
    (joint moves, the rail of targets that give it), the rail where none was at the target's x as ``cockpit
    compensate`` puts it."""
    names = axis_names(robot)
    scale = robot.file_scale()
    q = np.zeros(robot.dof)
    known = np.zeros(robot.dof, dtype=bool)
    out: dict[int, Array] = {}
    for i, t in enumerate(targets):
        for name, v in t.q.items():
            if name in names:
                k = names.index(name)
                q[k], known[k] = v / scale[k], True
        if t.T is None:
            continue
        seed = q.copy()
        for k, j in enumerate(robot.joints):
            if j.kind == "prismatic" and not known[k]:
                x = T_world[i][0, 3] if k == 0 and j.axis[0] == 1.0 else 0.5 * (j.lower + j.upper)
                seed[k] = np.clip(x, j.lower, j.upper)
        out[i] = seed
    return out


def _used_twice(targets: list[Target]) -> list[int]:
    """Indices of the first use of every Cartesian target's span (a declared point used by several motions is
    corrected once); a point used with two tools or bases is not corrected, saying where."""
    first: dict[tuple[str, int], int] = {}
    for i, t in enumerate(targets):
        if t.T is None:
            continue
        key = (t.file, t.start)
        if key not in first:
            first[key] = i
            continue
        f = targets[first[key]]
        same = all((a is None and b is None) or (a is not None and b is not None and np.allclose(a, b))
                   for a, b in ((f.tool, t.tool), (f.base, t.base)))
        if not same and not f.not_corrected:
            f.not_corrected = (f"used with two tools or bases (lines {f.used} and {t.used}): one declaration "
                               "cannot be corrected for both")
    return sorted(first.values())


def _solve(model: FlexibleModel, tcp: str | None, tool: Array | None, T_world: Array, seed: Array,
           ctx_of: dict) -> tuple[Array, np.ndarray, list[str], list[list[tuple[str, float, str]]]]:
    """``T_cmd`` (N, 4, 4) world, reached, reasons and what lies outside the envelope, for targets of one tool."""
    robot = model.robot
    if tool is None:
        cal, T_nom = model_for_tcp(model, tcp), find_tcp(robot, tcp).T_flange_tcp
    else:
        cal, T_nom = model_with_tcp(model, tool), tool
    ctx = context_for(cal, "world", {}, ctx_of.get("given") or {}, len(T_world), ctx_of["source"])
    hold = [j.name for j in robot.joints if j.kind == "prismatic"]
    res = compensated_ik(cal, T_world, seed, hold, ctx, frame="world")
    from dataclasses import replace

    pred = FlexibleModel(replace(robot, T_flange_tcp=np.asarray(T_nom, dtype=float)), []).predict(
        res.q, Context(), frame="world")
    T_cmd = make_T(pred.R_tcp, pred.points[:, -1])
    env = Envelope.from_json(cal.envelope) if cal.envelope is not None else None
    outside = limits(cal, res.q, ctx, env, "world").outside if env is not None else [[] for _ in res.q]
    return T_cmd, res.reached, res.reason, outside


def filter_program(language: ModuleType, files: dict[str, str], model: FlexibleModel, tcp: str | None = None,
                   given: dict[str, float | None] | None = None, source: str = "the program") -> FilterResult:
    """``files`` of a program in ``language`` (a module of :mod:`kinematics.programs`) filtered through the
    calibrated ``model``; ``tcp``: the named TCP where the program declares no tool; ``given``: ``temp_c``,
    ``payload_kg``, ``time_s`` of every target where the model reads them."""
    robot = model.robot
    targets = language.targets(files, robot)
    if len(targets) > MAX_TARGETS:
        t = targets[MAX_TARGETS]
        raise DataFileError(t.file, t.used or t.line, f"more than {MAX_TARGETS} targets: the filter's limit (split the "
                            "program)")
    root = robot.T_world_base if language.ROOT == "base" else np.eye(4)
    frames = {i: root @ (np.eye(4) if t.base is None else t.base) for i, t in enumerate(targets) if t.T is not None}
    T_world = {i: frames[i] @ t.T for i, t in enumerate(targets) if t.T is not None}
    seeds = _seeds(robot, targets, T_world)
    todo = [i for i in _used_twice(targets) if not targets[i].not_corrected]
    solved: dict[int, tuple[Array, bool, str, list]] = {}
    groups: dict[bytes, list[int]] = {}
    for i in todo:
        tool = targets[i].tool
        groups.setdefault(b"" if tool is None else np.asarray(tool, dtype=float).tobytes(), []).append(i)
    for idx in groups.values():
        T_cmd, ok, why, out = _solve(model, tcp, targets[idx[0]].tool, np.stack([T_world[i] for i in idx]),
                                     np.stack([seeds[i] for i in idx]), {"given": given, "source": source})
        for n, i in enumerate(idx):
            solved[i] = (inv_T(frames[i]) @ T_cmd[n], bool(ok[n]), why[n], out[n])
    result = FilterResult(dict(files), warnings=[w for t in targets for w in t.warnings])
    edits: dict[str, list[tuple[int, int, str]]] = {f: [] for f in files}
    notes: dict[tuple[str, int], list[str]] = {}
    for i in _used_twice(targets):
        _one(language, targets[i], solved.get(i), files, edits, notes, result)
    for (f, pos), msgs in notes.items():
        edits[f].append((pos, pos, " " + language.comment("cockpit: " + "; ".join(msgs))))
    for f, ed in edits.items():
        text = files[f]
        for a, b, new in sorted(ed, key=lambda e: (e[0], e[1]), reverse=True):
            text = text[:a] + new + text[b:]
        result.files[f] = text
    return result


def _one(language: ModuleType, t: Target, solved: tuple[Array, bool, str, list] | None, files: dict[str, str],
         edits: dict[str, list[tuple[int, int, str]]], notes: dict[tuple[str, int], list[str]],
         result: FilterResult) -> None:
    """The row, the rewrite and the comment of one Cartesian target."""
    from .common import line_end

    assert t.T is not None
    row = {"file": t.file, "line": t.line, "used": t.used, "status": "not corrected", "correction_mm": None,
           "correction_deg": None, "reason": t.not_corrected, "outside": ""}
    at = (t.file, line_end(files[t.file], t.end))
    if solved is not None and not solved[1]:
        row["reason"] = solved[2]
    if solved is None or not solved[1]:
        notes.setdefault(at, []).append(f"NOT corrected: {row['reason']}")
        result.rows.append(row)
        return
    T_cmd, _, _, outside = solved
    old = files[t.file][t.start:t.end]
    mm = float(np.linalg.norm(T_cmd[:3, 3] - t.T[:3, 3]) * 1e3)
    deg = float(np.degrees(rotation_angle(T_cmd[:3, :3] @ t.T[:3, :3].T)))
    new = old if mm < UNCHANGED_MM and deg < UNCHANGED_DEG else language.rewrite(old, T_cmd, t)
    out = ", ".join(f"{n} by {d:.3f} {u}" for n, d, u in outside)
    row.update(status="corrected" if new != old else "unchanged", correction_mm=round(mm, 6),
               correction_deg=round(deg, 7), reason="", outside=out)
    result.rows.append(row)
    if new != old:
        edits[t.file].append((t.start, t.end, new))
        notes.setdefault(at, []).append(f"corrected {mm:.3f} mm, {deg:.4f} deg"
                                        + (f", outside the calibration's envelope: {out}" if out else ""))
    elif out:
        notes.setdefault(at, []).append(f"outside the calibration's envelope: {out}")
