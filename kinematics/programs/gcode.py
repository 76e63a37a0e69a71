"""G-code of a CNC-controlled robot (the seed's Siemens 840D-style cell): the measurement program (joint axes
named per joint, ``G0 E1=… A1=…``) and the Cartesian targets of a program.

Targets: every ``G0``/``G1`` line (the motion mode is modal) that writes X, Y, Z [mm] or A, B, C [deg] (rotations
about x, y, z: ``R = Rz(C) Ry(B) Rx(A)``); a word a line leaves out keeps its value from the lines before (the
first such line must give all six); a corrected line writes all six. Axis words ``NAME=value`` (``E1=`` the rail
[mm], ``A1=`` … [deg]) are joint positions (they seed the IK). Absolute millimetres only (``G91``, ``G20`` are
refused naming the line); work offsets (``G54``…, ``G92``) and tool offsets are not read: the targets are taken in
the machine's world frame with the calibration's TCP (``--tcp``), said as a warning. Comments: ``( … )`` and ``;``.
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import DataFileError
from ..robot import Robot
from ..transforms import Array, make_T
from .common import NUMBER, Target, axis_names, fmt, label, mask, need_name, number, q_file, rot_zyx, zyx_of

NAME = "gcode"
TITLE = "G-code"
EXTENSIONS = (".nc", ".gcode", ".ngc")
ROOT = "world"
BLANK = re.compile(r"\([^)\n]*\)?|;[^\r\n]*")
AXIS_WORD = re.compile(rf"\b([A-Za-z_][A-Za-z0-9_]*)[ \t]*=[ \t]*({NUMBER})")
WORD = re.compile(rf"(?<![A-Za-z0-9_.=])([A-Za-z])[ \t]*({NUMBER})")
CARTESIAN = "XYZABC"
NL = "\n"


def comment(msg: str) -> str:
    return f"({msg.replace('(', '[').replace(')', ']')})"


def measurement(robot: Robot, ids: list[str], q: Array, settle_s: float, name: str = "cockpit_meas",
                source: str = "") -> dict[str, str]:
    """``{name}.nc``: a ``G0`` joint move to every pose (axes named per joint), ``G4 P`` the settle time [s], then
    the marker ``M100 P<the pose's number>`` and a comment with its id."""
    need_name(name)
    axes = axis_names(robot)
    qf = q_file(robot, q)
    lines = [f"( cockpit measurement program {name}: {len(ids)} poses of robot {label(robot.name)}"
             + (f", pose set {label(source, 60)}" if source else "") + " )",
             "( axes: " + ", ".join(f"{a} = {j}" for a, j in zip(axes, robot.joint_names, strict=True))
             + f" [deg, mm]; dwell {fmt(settle_s, 3)} s at every pose )",
             "( marker: M100 P<the pose's number> after the dwell, a comment with its id )", "G90 G21"]
    for k, pid in enumerate(ids):
        lines += ["G0 " + " ".join(f"{a}={fmt(v, 6)}" for a, v in zip(axes, qf[k], strict=True)),
                  f"G4 P{fmt(settle_s, 3)}", f"(cockpit pose {k + 1}: id {label(pid)})", f"M100 P{k + 1}"]
    lines.append("M30")
    return {f"{name}.nc": NL.join(lines) + NL}


def _words(code: str) -> tuple[dict[str, tuple[str, int, int]], list[tuple[str, float]], dict[str, tuple[str, int]]]:
    """A line's axis words ``NAME=value`` (name → (value, start, end)), its letter words in order and the
    coordinate words X…C (letter → (value, start))."""
    axes = {m.group(1).upper(): (m.group(2), m.start(2), m.end(2)) for m in AXIS_WORD.finditer(code)}
    rest = AXIS_WORD.sub(lambda m: " " * len(m.group(0)), code)
    letters, coords = [], {}
    for m in WORD.finditer(rest):
        c = m.group(1).upper()
        letters.append((c, float(m.group(2))))
        if c in CARTESIAN:
            coords[c] = (m.group(2), m.start(1))
    return axes, letters, coords


def _modes(letters: list[tuple[str, float]], mode: int | None, path: str, line: int, warned: set[str]
           ) -> tuple[int | None, list[str]]:
    """The motion mode after a line's G words, and warnings (refused: inch, incremental)."""
    warns = []
    for c, v in letters:
        if c != "G":
            continue
        if v in (0, 1, 2, 3):
            mode = int(v)
        elif v == 20:
            raise DataFileError(path, line, "G20: inch programs are not read (give millimetres, G21)")
        elif v == 91:
            raise DataFileError(path, line, "G91: incremental programs are not read (give absolute positions, G90)")
        elif (v == 92 or 53 <= v < 60) and "offset" not in warned:
            warned.add("offset")
            warns.append(f"{path}:{line}: G{v:g}: work offsets are not read: the targets are taken in the world frame")
    if any(c == "T" for c, _ in letters) and "tool" not in warned:
        warned.add("tool")
        warns.append(f"{path}:{line}: tool offsets are not read: the calibration's TCP (--tcp) is used")
    return mode, warns


def _pose(v: dict[str, float]) -> Array:
    return make_T(rot_zyx(*np.radians([v["C"], v["B"], v["A"]])), np.array([v["X"], v["Y"], v["Z"]]) / 1000.0)


def targets(files: dict[str, str], robot: Robot) -> list[Target]:
    """The Cartesian targets and joint moves of a G-code program, in order."""
    out: list[Target] = []
    for path, text in files.items():
        code_all = mask(text, BLANK)
        mode: int | None = None
        modal: dict[str, float] = {}
        warned: set[str] = set()
        at = 0
        for n, raw in enumerate(code_all.splitlines(keepends=True), start=1):
            code = raw.rstrip("\r\n")
            axes, letters, coords = _words(code)
            mode, warns = _modes(letters, mode, path, n, warned)
            if mode in (0, 1) and axes:
                q = {k: number(v, path, n, f"axis {k}") for k, (v, _, _) in axes.items()}
                out.append(Target(path, n, at, at, None, q, used=n, warnings=warns))
            elif mode in (0, 1) and coords:
                for c, (v, _) in coords.items():
                    modal[c] = number(v, path, n, f"word {c}")
                missing = [c for c in CARTESIAN if c not in modal]
                if missing:
                    raise DataFileError(path, n, f"{', '.join(missing)} not given on this line or before: the first "
                                                 "move must give X, Y, Z, A, B, C")
                ms = [m for m in WORD.finditer(code) if m.group(1).upper() in CARTESIAN]
                out.append(Target(path, n, at + ms[0].start(), at + ms[-1].end(), _pose(modal), used=n,
                                  warnings=warns))
            elif warns:
                out.append(Target(path, n, at, at, warnings=warns))
            at += len(raw)
    return out


def rewrite(old: str, T: Array, target: Target) -> str:
    """The line's coordinate words with the values of ``T``, the ones it left out appended after them (a corrected
    line writes all six); every other word and space as it was."""
    near = tuple(np.radians(float(v)) for v in _old_angles(old, target))
    c, b, a = np.degrees(zyx_of(T[:3, :3], near))
    new = {"X": T[0, 3] * 1e3, "Y": T[1, 3] * 1e3, "Z": T[2, 3] * 1e3, "A": a, "B": b, "C": c}
    words = {m.group(1).upper(): m for m in WORD.finditer(old) if m.group(1).upper() in CARTESIAN}
    out = old
    for k, m in sorted(words.items(), key=lambda kv: -kv[1].start()):
        digits = 4 if k in "XYZ" else 6
        if abs(new[k] - float(m.group(2))) >= 0.5 * 10.0**-digits:
            out = out[:m.start(2)] + fmt(new[k], digits) + out[m.end(2):]
    extra = [f"{k}{fmt(new[k], 4 if k in 'XYZ' else 6)}" for k in CARTESIAN if k not in words]
    return out + "".join(" " + w for w in extra)


def _old_angles(old: str, target: Target) -> tuple[float, float, float]:
    """(C, B, A) [deg] the target had (its modal values), for whole turns to stay as written."""
    assert target.T is not None
    c, b, a = np.degrees(zyx_of(target.T[:3, :3]))
    words = {m.group(1).upper(): float(m.group(2)) for m in WORD.finditer(old)}
    return words.get("C", c), words.get("B", b), words.get("A", a)
