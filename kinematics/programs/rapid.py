"""ABB RAPID: the measurement program (``.mod``, jointtargets, ``MoveAbsJ``) and the targets of a RAPID module.

Targets: ``MoveL``/``MoveJ``/``MoveC`` (and their ``…DO`` forms) to a robtarget literal
(``[[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[eax_a,…,eax_f]]``, mm and a ``wxyz`` quaternion) or a
``CONST``/``PERS``/``VAR robtarget`` the module declares (one may span lines); ``MoveAbsJ`` jointtargets are
joint positions (they seed the IK). The tool is the motion's tool argument, a ``tooldata`` the module declares
(``tool0``: the flange; one it does not declare: the calibration's TCP, ``--tcp``, said as a warning); the work
object ``\\WObj:=`` a declared ``wobjdata`` (user frame × object frame; none: ``wobj0``, the world; one the module
does not declare, a moving one or a stationary tool leave the target as written, said). eax_a is the rail [mm]
(``9E9``: none); cf and the external axes stay as written.
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import DataFileError
from ..robot import Robot
from ..transforms import Array, make_T, rot_to_wxyz, wxyz_to_rot
from .common import Target, axis_names, fmt, label, line_of, mask, need_arm, need_name, number, q_file, split_top

NAME = "rapid"
TITLE = "ABB RAPID"
EXTENSIONS = (".mod",)
ROOT = "world"
BLANK = re.compile(r'"[^"\n]*"?|![^\r\n]*')
DECL = re.compile(r"\b(?:CONST|PERS|VAR)\s+(robtarget|jointtarget|tooldata|wobjdata)\s+(\w+)\s*:=\s*\[", re.I)
MOTION = re.compile(r"\b(MoveL|MoveJ|MoveC|MoveLDO|MoveJDO|MoveCDO|MoveAbsJ)\b", re.I)
NO_AXIS = 9e8
"""An external-axis value at or above this (RAPID writes 9E9) means: no such axis."""
EXT = "abcdef"
NL = "\n"

Leaf = tuple[str, int, int]


def comment(msg: str) -> str:
    return f"! {msg}"


def measurement(robot: Robot, ids: list[str], q: Array, settle_s: float, name: str = "cockpit_meas",
                source: str = "") -> dict[str, str]:
    """``{name}.mod``: ``MoveAbsJ`` to every pose, ``WaitTime \\InPos`` the settle time, then the counter
    ``cockpit_pose`` (a PERS num, readable from outside) set to the pose's number and ``TPWrite`` its id."""
    need_arm(robot, "ABB RAPID")
    need_name(name, 32)
    axes = axis_names(robot)
    qf = q_file(robot, q)
    rev = [k for k, a in enumerate(axes) if a.startswith("A")]
    ext = [k for k, a in enumerate(axes) if a.startswith("E")]
    lines = [f"MODULE {name}",
             f"    ! cockpit measurement program: {len(ids)} poses of robot {label(robot.name)}"
             + (f", pose set {label(source, 60)}" if source else ""),
             "    ! robax: " + ", ".join(robot.joint_names[k] for k in rev) + " [deg]; extax: "
             + (", ".join(f"eax_{EXT[i]} = {robot.joint_names[k]}" for i, k in enumerate(ext)) or "none") + " [mm]",
             f"    ! settle {fmt(settle_s, 3)} s at every pose; marker: cockpit_pose = the pose's number, TPWrite its id",
             "    PERS num cockpit_pose:=0;"]
    for k in range(len(ids)):
        e = [fmt(qf[k, j], 6) for j in ext] + ["9E+09"] * (6 - len(ext))
        lines.append(f"    CONST jointtarget jp{k + 1}:=[[{','.join(fmt(qf[k, j], 6) for j in rev)}],[{','.join(e)}]];")
    lines += ["    PROC main()", "        cockpit_pose:=0;"]
    for k, pid in enumerate(ids):
        lines += [f"        ! pose {k + 1}: id {label(pid)}", f"        MoveAbsJ jp{k + 1}\\NoEOffs, v200, fine, tool0;",
                  f"        WaitTime \\InPos, {fmt(settle_s, 3)};", f"        cockpit_pose:={k + 1};",
                  f'        TPWrite "cockpit pose {k + 1}: id {label(pid)}";']
    lines += ["        cockpit_pose:=0;", "    ENDPROC", "ENDMODULE"]
    return {f"{name}.mod": NL.join(lines) + NL}


def _tree(text: str, code: str, i: int, path: str) -> tuple[list, int]:
    """The nested list that opens at ``code[i] == '['``: leaves ``(text, start, end)``; → (tree, offset after it)."""
    out: list = []
    j = i + 1
    start = j
    while j < len(code):
        ch = code[j]
        if ch == "[":
            sub, j = _tree(text, code, j, path)
            out.append(sub)
            start = j
            continue
        if ch in ",]":
            piece = text[start:j]
            if piece.strip():
                a = start + len(piece) - len(piece.lstrip())
                out.append((piece.strip(), a, a + len(piece.strip())))
            if ch == "]":
                return out, j + 1
            start = j + 1
        elif ch == ";":
            break
        j += 1
    raise DataFileError(path, line_of(text, i), "a '[' that does not close before the ';'")


def _nums(leaves: list, n: int, text: str, path: str, what: str) -> list[float]:
    if not isinstance(leaves, list) or len(leaves) != n or not all(isinstance(x, tuple) for x in leaves):
        raise DataFileError(path, line_of(text, _first(leaves)), f"{what}: expected [{n} numbers]")
    return [number(x[0], path, line_of(text, x[1]), what) for x in leaves]


def _first(tree: object) -> int:
    while isinstance(tree, list) and tree:
        tree = tree[0]
    return tree[1] if isinstance(tree, tuple) else 0


def _frame(tree: list, text: str, path: str, what: str) -> Array:
    """A pose ``[[x,y,z],[q1,q2,q3,q4]]`` [mm, wxyz] as T [m]."""
    if not isinstance(tree, list) or len(tree) < 2:
        raise DataFileError(path, line_of(text, _first(tree)), f"{what}: expected [[x,y,z],[q1,q2,q3,q4]]")
    p = _nums(tree[0], 3, text, path, what + " position")
    q = np.array(_nums(tree[1], 4, text, path, what + " orientation"))
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise DataFileError(path, line_of(text, _first(tree[1])), f"{what}: quaternion {q.tolist()} is not of unit "
                                                                   "length")
    return make_T(wxyz_to_rot(q), np.array(p) / 1000.0)


def _axes(tree: list, text: str, path: str, what: str) -> dict[str, float]:
    vals = _nums(tree, 6, text, path, what + " external axes")
    return {f"E{i + 1}": v for i, v in enumerate(vals) if abs(v) < NO_AXIS}


def rewrite(old: str, T: Array, target: Target) -> str:
    """The robtarget's text with the position and quaternion of ``T``; cf, the external axes and every other byte
    as they were (the quaternion's sign nearest the old one's; a number whose value does not change at the
    written precision as written)."""
    tree, _ = _tree(old, old, 0, target.file)
    leaves = [*tree[0], *tree[1]]
    q_old = np.array([float(x[0]) for x in tree[1]])
    q = rot_to_wxyz(T[:3, :3])
    q = -q if q @ q_old < 0 else q
    new = [*(T[:3, 3] * 1e3), *q]
    out = old
    for k in sorted(range(7), key=lambda k: -leaves[k][1]):
        text, a, b = leaves[k]
        digits = 4 if k < 3 else 9
        if abs(new[k] - float(text)) >= 0.5 * 10.0**-digits:
            out = out[:a] + fmt(new[k], digits) + out[b:]
    return out


def _args(code: str, at: int) -> list[tuple[int, str]]:
    """The required arguments of an instruction (``code``: from after its name to its ``;``) with their offsets
    (``at`` + offset in ``code``): switches (``\\Conc``) dropped, optional arguments (``\\WObj:=…``) cut off."""
    out = []
    for off, body in split_top(code, "[", "]"):
        if body and not body.startswith("\\"):
            cut = body.find("\\") if "[" not in body else -1
            out.append((at + off, body if cut < 0 else body[:cut].rstrip()))
    return out


def _decls(text: str, code: str, path: str) -> dict[str, tuple[str, int, int, list]]:
    """``name → (type, start, end, tree)`` of every robtarget, jointtarget, tooldata and wobjdata declared."""
    out = {}
    for m in DECL.finditer(code):
        tree, end = _tree(text, code, m.end() - 1, path)
        out[m.group(2).lower()] = (m.group(1).lower(), m.end() - 1, end, tree)
    return out


def _tool(name: str, decls: dict, text: str, path: str, line: int, warned: set[str]
          ) -> tuple[Array | None, str, list[str]]:
    """(T_flange_tcp or None: the calibration's TCP, why not corrected, warnings) of a motion's tool."""
    if name.lower() == "tool0":
        return np.eye(4), "", []
    d = decls.get(name.lower())
    if d is None or d[0] != "tooldata":
        w = [] if name.lower() in warned else [f"{path}:{line}: tool {name} is not declared in the module: the "
                                               "calibration's TCP (--tcp) is used"]
        warned.add(name.lower())
        return None, "", w
    tree = d[3]
    if tree and isinstance(tree[0], tuple) and tree[0][0].upper() == "FALSE":
        return None, f"tool {name} is a stationary tool (robhold FALSE)", []
    return _frame(tree[1] if len(tree) > 1 else [], text, path, f"tooldata {name}"), "", []


def _wobj(stmt: str, decls: dict, text: str, path: str) -> tuple[Array | None, str]:
    """(T_world_wobj or None: the world, why not corrected) of a motion's ``\\WObj:=``."""
    m = re.search(r"\\WObj\s*:=\s*(\w+)", stmt, re.I)
    if m is None or m.group(1).lower() == "wobj0":
        return None, ""
    d = decls.get(m.group(1).lower())
    if d is None or d[0] != "wobjdata":
        return None, f"work object {m.group(1)} is not declared in the module"
    tree = d[3]
    flags = [x[0].upper() if isinstance(x, tuple) else "" for x in tree[:2]]
    if len(tree) < 5 or flags[0] == "TRUE" or flags[1] == "FALSE":
        return None, f"work object {m.group(1)} is held by the robot or moved by a unit (not a fixed frame)"
    return (_frame(tree[3], text, path, f"wobjdata {m.group(1)} uframe")
            @ _frame(tree[4], text, path, f"wobjdata {m.group(1)} oframe")), ""


def _point(arg: str, at: int, kind: str, decls: dict, text: str, code: str, path: str, line: int
           ) -> Target | None:
    """The robtarget or jointtarget of one motion argument; None: not one the module declares."""
    if arg.startswith("["):
        tree, end = _tree(text, code, at, path)
        a, b = at, end
    else:
        d = decls.get(arg.lower())
        if d is None or d[0] != ("jointtarget" if kind == "MOVEABSJ" else "robtarget"):
            return Target(path, line, at, at, warnings=[f"{path}:{line}: {arg[:40]} is not a point the module "
                                                         "declares: left as written"])
        _, a, b, tree = d
    what = "jointtarget" if kind == "MOVEABSJ" else "robtarget"
    if not isinstance(tree, list) or len(tree) < (2 if kind == "MOVEABSJ" else 4):
        raise DataFileError(path, line_of(text, a), f"{what}: expected "
                            + ("[[6 axes],[6 external axes]]" if kind == "MOVEABSJ" else
                               "[[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[6 external axes]]"))
    if kind == "MOVEABSJ":
        q = {f"A{i + 1}": v for i, v in enumerate(_nums(tree[0], 6, text, path, "jointtarget axes"))}
        return Target(path, line_of(text, a), a, b, None, {**q, **_axes(tree[1], text, path, "jointtarget")},
                      used=line)
    return Target(path, line_of(text, a), a, b, _frame(tree, text, path, "robtarget"),
                  _axes(tree[3], text, path, "robtarget"), used=line)


def targets(files: dict[str, str], robot: Robot) -> list[Target]:
    """The targets of a RAPID module in the order its motions use them."""
    out: list[Target] = []
    for path, text in files.items():
        code = mask(text, BLANK)
        decls = _decls(text, code, path)
        warned: set[str] = set()
        for m in MOTION.finditer(code):
            end = code.find(";", m.end())
            end = len(code) if end < 0 else end
            line, kind = line_of(text, m.start()), m.group(1).upper()
            args = _args(code[m.end():end], m.end())
            n = 2 if kind.startswith("MOVEC") else 1
            tool, tool_why, warns = _tool(args[n + 2][1], decls, text, path, line, warned) if len(args) > n + 2 \
                else (None, "", [])
            base, base_why = _wobj(code[m.end():end], decls, text, path)
            for at, arg in args[:n]:
                t = _point(arg, at, kind, decls, text, code, path, line)
                if t is None:
                    continue
                if t.T is not None:
                    t.tool, t.base, t.not_corrected = tool, base, tool_why or base_why
                    t.warnings += warns
                    warns = []
                out.append(t)
    return out
