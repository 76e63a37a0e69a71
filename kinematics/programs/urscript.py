"""URScript (Universal Robots): the measurement program (``movej`` in radians) and the targets of a script.

Targets: ``movel``/``movej``/``movep``/``movec`` to a pose ``p[x, y, z, rx, ry, rz]`` (metres, a rotation vector
[rad], in the robot's base frame) written inline or assigned to a name before (``pick = p[…]``); ``movej([…])``
joint positions [rad] seed the IK. The tool: the last ``set_tcp(p[…])`` before the motion (none: the
calibration's TCP, ``--tcp``).
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import DataFileError
from ..robot import Robot
from ..transforms import Array, make_T
from .common import Target, fmt, label, line_of, mask, need_arm, need_name, number, rotvec_of, rotvec_to_rot

NAME = "urscript"
TITLE = "URScript"
EXTENSIONS = (".script", ".urs")
ROOT = "base"
BLANK = re.compile(r'"[^"\n]*"?|\'[^\'\n]*\'?|#[^\r\n]*')
CALL = re.compile(r"\b(movel|movej|movep|movec|set_tcp)\s*\(")
ASSIGN = re.compile(r"^[ \t]*(?:global[ \t]+|local[ \t]+)?(\w+)[ \t]*=[ \t]*p\[", re.M)
NL = "\n"


def comment(msg: str) -> str:
    return f"# {msg}"


def measurement(robot: Robot, ids: list[str], q: Array, settle_s: float, name: str = "cockpit_meas",
                source: str = "") -> dict[str, str]:
    """``{name}.script``: ``movej`` to every pose, ``sleep`` the settle time, then integer output register 0 set to
    the pose's number and ``textmsg`` its id."""
    need_arm(robot, "URScript", external=0)
    need_name(name, 32)
    qs = np.atleast_2d(q)
    lines = [f"def {name}():",
             f"  # cockpit measurement program: {len(ids)} poses of robot {label(robot.name)}"
             + (f", pose set {label(source, 60)}" if source else ""),
             "  # joints [rad]: " + ", ".join(robot.joint_names) + f"; settle {fmt(settle_s, 3)} s at every pose",
             "  # marker: integer output register 0 = the pose's number after the settle, textmsg its id",
             "  write_output_integer_register(0, 0)"]
    for k, pid in enumerate(ids):
        lines += [f"  # pose {k + 1}: id {label(pid)}",
                  "  movej([" + ", ".join(fmt(v, 10) for v in qs[k]) + "], a=0.5, v=0.5)",
                  f"  sleep({fmt(settle_s, 3)})", f"  write_output_integer_register(0, {k + 1})",
                  f'  textmsg("cockpit pose {k + 1}: id ", "{label(pid)}")']
    lines += ["  write_output_integer_register(0, 0)", "end"]
    return {f"{name}.script": NL.join(lines) + NL}


def _close(code: str, i: int, open_: str, close: str, path: str, text: str) -> int:
    """Offset of the bracket closing the one at ``code[i]``."""
    depth = 0
    for j in range(i, len(code)):
        depth += code[j] == open_
        depth -= code[j] == close
        if depth == 0:
            return j
    raise DataFileError(path, line_of(text, i), f"a '{open_}' that does not close")


def _vector(text: str, a: int, b: int, path: str, what: str) -> list[float]:
    """The six numbers of ``text[a:b]`` (the inside of ``[…]``)."""
    parts = text[a:b].split(",")
    line = line_of(text, a)
    if len(parts) != 6:
        raise DataFileError(path, line, f"{what}: expected 6 numbers, found {len(parts)}")
    return [number(p, path, line, what) for p in parts]


def _pose(text: str, a: int, b: int, path: str) -> Array:
    v = _vector(text, a, b, path, "pose p[x, y, z, rx, ry, rz]")
    return make_T(rotvec_to_rot(np.array(v[3:])), np.array(v[:3]))


def rewrite(old: str, T: Array, target: Target) -> str:
    """The pose's six numbers of ``T`` (the rotation vector of the two equivalent ones nearest the old; a number
    whose value does not change at the written precision as written), the spacing as it was."""
    parts = old.split(",")
    r_old = np.array([float(p) for p in parts[3:]])
    r = rotvec_of(T[:3, :3])
    th = float(np.linalg.norm(r))
    if th > 1e-9:
        alt = r * (th - 2 * np.pi) / th
        r = alt if np.linalg.norm(alt - r_old) < np.linalg.norm(r - r_old) else r
    new = [*T[:3, 3], *r]
    out = []
    for k, p in enumerate(parts):
        digits = 7 if k < 3 else 9
        s = p.strip()
        if abs(new[k] - float(s)) >= 0.5 * 10.0**-digits:
            lead = p[:len(p) - len(p.lstrip())]
            p = lead + fmt(new[k], digits) + p[len(lead) + len(s):]
        out.append(p)
    return ",".join(out)


def _arg(code: str, text: str, at: int, path: str, names: dict[str, list[tuple[int, int, int]]]
         ) -> tuple[str, int, int, int] | None:
    """(kind ``pose``/``joints``, start, end of the numbers, offset after the argument at the call) of the call
    argument starting at ``at``."""
    rest = code[at:]
    i = at + len(rest) - len(rest.lstrip())
    if code.startswith("p[", i):
        b = _close(code, i + 1, "[", "]", path, text)
        return "pose", i + 2, b, b + 1
    if code.startswith("[", i):
        b = _close(code, i, "[", "]", path, text)
        return "joints", i + 1, b, b + 1
    m = re.match(r"(\w+)\s*(?=[,)])", code[i:])
    if m and m.group(1) in names:
        before = [d for d in names[m.group(1)] if d[0] < i]
        if before:
            return "pose", before[-1][1], before[-1][2], i + m.end()
    return None


def targets(files: dict[str, str], robot: Robot) -> list[Target]:
    """The targets of a script in the order its motions come."""
    out: list[Target] = []
    scale = 180.0 / np.pi
    for path, text in files.items():
        code = mask(text, BLANK)
        names: dict[str, list[tuple[int, int, int]]] = {}
        for m in ASSIGN.finditer(code):
            names.setdefault(m.group(1), []).append((m.start(), m.end(), _close(code, m.end() - 1, "[", "]", path,
                                                                                  text)))
        tool: Array | None = None
        for m in CALL.finditer(code):
            line = line_of(text, m.start())
            found = _arg(code, text, m.end(), path, names)
            if found is None:
                out.append(Target(path, line, m.start(), m.start(), warnings=[
                    f"{path}:{line}: {m.group(1)}: its argument is not a pose or joints the script writes: left as "
                    "written"]))
                continue
            kind, a, b, after = found
            if m.group(1) == "set_tcp":
                tool = _pose(text, a, b, path) if kind == "pose" else tool
                continue
            if kind == "joints":
                v = _vector(text, a, b, path, "joints [q1, …, q6]")
                out.append(Target(path, line_of(text, a), a, b, None,
                                  {f"A{k + 1}": x * scale for k, x in enumerate(v)}, used=line))
                continue
            out.append(Target(path, line_of(text, a), a, b, _pose(text, a, b, path), tool=tool, used=line))
            if m.group(1) == "movec":  # the second pose (the end)
                comma = re.match(r"\s*,", code[after:])
                found2 = _arg(code, text, after + comma.end(), path, names) if comma else None
                if found2 and found2[0] == "pose":
                    out.append(Target(path, line_of(text, found2[1]), found2[1], found2[2],
                                      _pose(text, found2[1], found2[2], path), tool=tool, used=line))
    return out
