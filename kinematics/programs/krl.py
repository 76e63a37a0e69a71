"""KUKA KRL: the measurement program (``.src`` + ``.dat``, E6AXIS points) and the targets of a KRL program.

Targets: ``PTP``/``LIN``/``CIRC`` (and ``SPTP``/``SLIN``/``SCIRC``) to an E6POS/POS/FRAME aggregate written inline
(``LIN {X 1200.0,Y 0.0,Z 1500.0,A 0.0,B 90.0,C 0.0}``) or declared (``DECL E6POS XP1={X …,S 6,T 27,E1 500.0}``
in the ``.dat`` or the ``.src``); E6AXIS/AXIS points are joint positions (they seed the IK). X, Y, Z [mm] and
A, B, C [deg] (``R = Rz(A) Ry(B) Rx(C)``) relative to ``$BASE``, with the tool ``$TOOL`` on the flange; S, T and
the external axes (E1: the rail [mm]) stay as written. Tool and base: ``$TOOL=``/``$BASE=`` with a frame
aggregate or ``$NULLFRAME``, ``BAS(#TOOL, n)``/``BAS(#BASE, n)`` and an ILF fold's ``FDAT_ACT`` (its FDAT's
``TOOL_NO``, ``BASE_NO``): number 0 is the flange / the world; a tool the program does not declare
(``TOOL_DATA[1]`` lives in the controller) is the calibration's TCP (``--tcp``), said as a warning; a base it does
not declare leaves the targets under it as written (not corrected, said). ``PTP_REL``/``LIN_REL`` move relative
to where the robot is: not targets.
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import DataFileError
from ..robot import Robot
from ..transforms import Array, make_T
from .common import (
    Target,
    axis_names,
    fmt,
    label,
    line_of,
    mask,
    need_arm,
    need_name,
    number,
    q_file,
    rot_zyx,
    split_top,
    zyx_of,
)

NAME = "krl"
TITLE = "KUKA KRL"
EXTENSIONS = (".src", ".dat")
ROOT = "world"
BLANK = re.compile(r'"[^"\n]*"?|;[^\r\n]*')
DECL = re.compile(r"^[ \t]*(?:DECL[ \t]+)?(?:GLOBAL[ \t]+)?(E6POS|POS|FRAME|E6AXIS|AXIS|FDAT)[ \t]+(\w+)[ \t]*=[ \t]*"
                  r"\{([^}\n]*)\}", re.M | re.I)
MOTION = re.compile(r"^[ \t]*(S?PTP|S?LIN|S?CIRC)(_REL)?[ \t]+([^\r\n]*)", re.I)
ASSIGN = re.compile(r"^[ \t]*\$(TOOL|BASE)[ \t]*=[ \t]*([^\r\n]*?)[ \t]*$", re.I)
BAS = re.compile(r"^[ \t]*BAS[ \t]*\([ \t]*#(TOOL|BASE)[ \t]*,[ \t]*(\d+)", re.I)
FDAT = re.compile(r"^[ \t]*FDAT_ACT[ \t]*=[ \t]*(\w+)", re.I)
CARTESIAN = ("X", "Y", "Z", "A", "B", "C")
NL = "\r\n"


def comment(msg: str) -> str:
    return f"; {msg}"


def measurement(robot: Robot, ids: list[str], q: Array, settle_s: float, name: str = "cockpit_meas",
                source: str = "") -> dict[str, str]:
    """``{name}.src`` and ``{name}.dat``: a PTP to every pose (E6AXIS), the settle time, the counter output
    ``COCKPIT_POSE`` (``$OUT[1]`` to ``$OUT[16]``) set to the pose's number once it has settled, and its id."""
    need_arm(robot, "KUKA KRL")
    need_name(name)
    axes = axis_names(robot)
    qf = q_file(robot, q)
    head = ["&ACCESS RVP", "&REL 1"]
    src = [*head, f"DEF {name}( )",
           f"; cockpit measurement program: {len(ids)} poses of robot {label(robot.name)}"
           + (f", pose set {label(source, 60)}" if source else ""),
           "; axes: " + ", ".join(f"{a} = {j}" for a, j in zip(axes, robot.joint_names, strict=True))
           + " [deg, mm]; settle " + fmt(settle_s, 3) + " s at every pose",
           "; marker: COCKPIT_POSE ($OUT[1] TO $OUT[16]) = the pose's number after the settle, a comment with its id",
           "SIGNAL COCKPIT_POSE $OUT[1] TO $OUT[16]", "BAS(#INITMOV,0)", "COCKPIT_POSE = 0"]
    dat = [*head, f"DEFDAT {name}"]
    for k, pid in enumerate(ids):
        src += [f"; pose {k + 1}: id {label(pid)}", f"PTP XP{k + 1}", f"WAIT SEC {fmt(settle_s, 3)}",
                f"COCKPIT_POSE = {k + 1}"]
        dat.append(f"DECL E6AXIS XP{k + 1}={{" + ",".join(f"{a} {fmt(v, 6)}" for a, v in zip(axes, qf[k], strict=True))
                   + "}")
    src += ["COCKPIT_POSE = 0", "END"]
    dat.append("ENDDAT")
    return {f"{name}.src": NL.join(src) + NL, f"{name}.dat": NL.join(dat) + NL}


def _components(text: str, start: int, end: int, path: str) -> dict[str, tuple[str, int, int]]:
    """An aggregate's components ``NAME → (value text, start, end)`` (offsets into ``text``), its type prefix
    (``E6POS:``) skipped."""
    inner = text[start:end]
    m = re.match(r"\s*[A-Za-z_]\w*\s*:", inner)
    pos = m.end() if m else 0
    out: dict[str, tuple[str, int, int]] = {}
    for piece in re.finditer(r"[^,]+", inner[pos:]):
        c = re.fullmatch(r"\s*([A-Za-z_]\w*(?:\[\])?)\s+(.*?)\s*", piece.group(0))
        if c is None:
            if piece.group(0).strip():
                raise DataFileError(path, line_of(text, start + pos + piece.start()),
                                    f"aggregate component {piece.group(0).strip()!r} is not 'NAME value'")
            continue
        a = start + pos + piece.start() + c.start(2)
        out[c.group(1).upper()] = (c.group(2), a, a + len(c.group(2)))
    return out


def _pose(text: str, start: int, end: int, path: str, what: str) -> tuple[Array | None, dict[str, float]]:
    """(T [m] or None, axis values) of an aggregate: a position (X … C) or a joint position (A1 …)."""
    comp = _components(text, start, end, path)
    line = line_of(text, start)
    axes = {k: number(v, path, line, f"{what} {k}") for k, (v, _, _) in comp.items() if re.fullmatch(r"[AE]\d", k)}
    if "X" not in comp and not axes:
        raise DataFileError(path, line, f"{what}: neither a position (X, Y, Z, A, B, C) nor axis values (A1 …)")
    if "X" not in comp:
        return None, axes
    missing = [k for k in CARTESIAN if k not in comp]
    if missing:
        raise DataFileError(path, line, f"{what}: the position lacks {', '.join(missing)} (a partial aggregate "
                                        "takes the robot's current values, which a filter cannot know)")
    v = {k: number(comp[k][0], path, line, f"{what} {k}") for k in CARTESIAN}
    T = make_T(rot_zyx(*np.radians([v["A"], v["B"], v["C"]])), np.array([v["X"], v["Y"], v["Z"]]) / 1000.0)
    return T, {k: x for k, x in axes.items() if k.startswith("E")}


def rewrite(old: str, T: Array, target: Target) -> str:
    """The aggregate's text with X, Y, Z, A, B, C of ``T``; every other byte (S, T, E1…, spacing) as it was, and
    a number whose value does not change at the written precision as written."""
    comp = _components(old, 0, len(old), target.file)
    near = tuple(np.radians(float(comp[k][0])) for k in ("A", "B", "C"))
    abc = np.degrees(zyx_of(T[:3, :3], near))
    new = {"X": T[0, 3] * 1e3, "Y": T[1, 3] * 1e3, "Z": T[2, 3] * 1e3, "A": abc[0], "B": abc[1], "C": abc[2]}
    out = old
    for k in sorted(CARTESIAN, key=lambda k: -comp[k][1]):
        text, a, b = comp[k]
        digits = 4 if k in "XYZ" else 6
        if abs(new[k] - float(text)) >= 0.5 * 10.0**-digits:
            out = out[:a] + fmt(new[k], digits) + out[b:]
    return out


def _frame(arg: str, code: str, offset: int, text: str, path: str, what: str) -> tuple[Array | None, str]:
    """A ``$TOOL``/``$BASE`` value: (T, '') for an aggregate or ``$NULLFRAME``, (None, why) otherwise."""
    if arg.upper() == "$NULLFRAME":
        return np.eye(4), ""
    if arg.startswith("{") and arg.endswith("}"):
        a = offset + code.index("{") + 1
        T, _ = _pose(text, a, a + len(arg) - 2, path, what)
        if T is not None:
            return T, ""
    return None, f"${what}={arg} is not a frame the program declares"


def _decls(files: dict[str, str], masked: dict[str, str]) -> dict[str, tuple[str, str, int, int]]:
    """Declared points and FDATs: ``NAME → (type, file, start, end of the aggregate's inside)``."""
    out: dict[str, tuple[str, str, int, int]] = {}
    for f in sorted(files, key=lambda f: not f.lower().endswith(".dat")):  # the .src's own win: listed last
        for m in DECL.finditer(masked[f]):
            out[m.group(2).upper()] = (m.group(1).upper(), f, m.start(3), m.end(3))
    return out


def _split_args(code: str) -> list[tuple[int, str]]:
    """The points of a motion's top-level comma-separated arguments (an aggregate or a name; an approximation
    clause after it left out), with their offsets in ``code``."""
    out = []
    for at, piece in split_top(code, "{", "}"):
        m = re.match(r"\{[^}]*\}|[$\w]+(?:\[[^\]]*\])?", piece)  # the point, not C_DIS after it
        out.append((at, m.group(0) if m else piece))
    return out


class _State:
    """Tool and base in force as the program runs down, and what could not be read of them."""

    def __init__(self) -> None:
        self.tool: Array | None = None
        self.tool_why = ""
        self.base: Array | None = None
        self.base_why = ""
        self.warned: set[str] = set()

    def number(self, what: str, n: int, where: str) -> None:
        if what == "TOOL":
            self.tool, self.tool_why = (np.eye(4), "") if n == 0 else (None, f"{where}: tool {n} (TOOL_DATA[{n}]) "
                                                                         "lives in the controller, not the program")
        else:
            self.base, self.base_why = (None, "") if n == 0 else (None, f"base {n} (BASE_DATA[{n}]) lives in the "
                                                                        f"controller, not the program ({where})")


def _settings(st: _State, code: str, at: int, files: dict[str, str], f: str, line: int, decls: dict) -> None:
    """Tool and base statements of one line."""
    m = ASSIGN.match(code)
    if m:
        what = m.group(1).upper()
        text = files[f]
        T, why = _frame(text[at + m.start(2):at + m.end(2)], code[m.start(2):], at + m.start(2), text, f, what)
        if what == "TOOL":
            st.tool, st.tool_why = T, (f"{f}:{line}: {why}" if why else "")
        else:
            st.base, st.base_why = T, (f"{why} (line {line})" if why else "")
    m = BAS.match(code)
    if m:
        st.number(m.group(1).upper(), int(m.group(2)), f"{f}:{line}")
    m = FDAT.match(code)
    if m and m.group(1).upper() in decls and decls[m.group(1).upper()][0] == "FDAT":
        _, df, a, b = decls[m.group(1).upper()]
        comp = _components(files[df], a, b, df)
        for key, what in (("TOOL_NO", "TOOL"), ("BASE_NO", "BASE")):
            if key in comp and comp[key][0].strip().isdigit():
                st.number(what, int(comp[key][0]), f"{f}:{line} ({m.group(1)})")


def _point(arg: str, at: int, f: str, text: str, line: int, decls: dict, files: dict[str, str],
           st: _State) -> Target | None:
    """The target of one motion argument (a literal or a declared point); None: not one the program declares."""
    if arg.startswith("{") and arg.endswith("}"):
        tf, a, b = f, at + 1, at + len(arg) - 1
    else:
        d = decls.get(arg.upper())
        if d is None or d[0] == "FDAT":
            key = f"undeclared {arg.upper()}"
            if key not in st.warned:
                st.warned.add(key)
                return Target(f, line, at, at, warnings=[f"{f}:{line}: {arg} is not declared in the program: "
                                                        "left as written"])
            return None
        _, tf, a, b = d
    T, axes = _pose(files[tf], a, b, tf, f"{arg[:20]}")
    t = Target(tf, line_of(files[tf], a), a, b, T, axes, used=line)
    if T is not None:
        t.tool, t.base, t.not_corrected = st.tool, st.base, st.base_why
        said = st.tool_why.split(": ", 1)[-1]  # once per tool, not per motion of an ILF program
        if st.tool is None and st.tool_why and said not in st.warned:
            st.warned.add(said)
            t.warnings.append(f"{st.tool_why}: the calibration's TCP (--tcp) is used")
    return t


def targets(files: dict[str, str], robot: Robot) -> list[Target]:
    """The targets of a KRL program (its ``.src``, with the ``.dat`` beside it when given), in the order its
    motions use them."""
    masked = {f: mask(t, BLANK) for f, t in files.items()}
    decls = _decls(files, masked)
    srcs = [f for f in files if not f.lower().endswith(".dat")] or list(files)
    out: list[Target] = []
    st = _State()
    for f in srcs:
        text, code_all = files[f], masked[f]
        if srcs == list(files) and f.lower().endswith(".dat"):  # a .dat alone: every declared position
            for name, (kind, df, a, b) in decls.items():
                if df == f and kind in ("E6POS", "POS"):
                    T, axes = _pose(text, a, b, f, name)
                    out.append(Target(f, line_of(text, a), a, b, T, axes, used=line_of(text, a)))
            continue
        at = 0
        for n, raw in enumerate(code_all.splitlines(keepends=True), start=1):
            code = raw.rstrip("\r\n")
            _settings(st, code, at, files, f, n, decls)
            m = MOTION.match(code)
            if m and m.group(2):
                out.append(Target(f, n, at, at, warnings=[f"{f}:{n}: {m.group(1).upper()}_REL moves relative to "
                                                         "where the robot is: left as written"]))
            elif m:
                args = _split_args(m.group(3))[:2 if m.group(1).upper().endswith("CIRC") else 1]
                for off, arg in args:
                    if arg and not arg.upper().startswith(("$", "C_")):
                        t = _point(arg, at + m.start(3) + off, f, text, n, decls, files, st)
                        if t is not None:
                            out.append(t)
            at += len(raw)
    return out
