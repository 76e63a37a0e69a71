"""What the four languages share: a program as files of text, the targets found in it, the labels and numbers
written into it, and the rotation conventions.

A program is ``{file name: text}`` (KRL: the ``.src`` and its ``.dat``; the others one file). A language module
finds its :class:`Target` s — each a span of one file's text that holds a pose (Cartesian, in the program's frame)
or joint values — and rewrites a Cartesian span with another pose; :mod:`kinematics.programs.filter` does the rest.
Offsets are into the text as read (line endings kept), so a rewrite leaves every other byte as it was.

Conventions: ``T_frame_tcp`` (4, 4) [m]; KUKA's A, B, C are rotations about z, y, x: ``R = Rz(A) Ry(B) Rx(C)``;
G-code's A, B, C about x, y, z, the same product ``R = Rz(C) Ry(B) Rx(A)``; RAPID quaternions are ``wxyz`` (q1 = w);
URScript orientations rotation vectors [rad].
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import CockpitError, DataFileError
from ..robot import Robot
from ..transforms import Array, rot_axis

NUMBER = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
"""A decimal number as the four languages write one."""
MAX_PROGRAM_BYTES = 8 * 1024 * 1024
"""A program (every file of it) larger than this is refused: a robot program of 100,000 motions is ~6 MB."""
MAX_TARGETS = 100_000
"""Targets (motions) per program; more are refused."""
MAX_PROGRAM_LINES = 1_000_000
"""Lines per program file; more are refused."""
LABEL = re.compile(r"[^A-Za-z0-9_.+-]")
"""What a pose id may keep in a comment, message or string of a program (anything else becomes ``_``)."""


@dataclass
class Target:
    """One pose or joint position written in a program."""

    file: str
    """The file (a key of the program's files) the numbers are in."""
    line: int
    """Line of the numbers (1-based)."""
    start: int
    end: int
    """Span ``text[start:end]`` of the numbers (what :func:`rewrite` replaces)."""
    T: Array | None = None
    """(4, 4) Cartesian target ``T_frame_tcp`` [m] in the program's frame (``base``); None: a joint target."""
    q: dict[str, float] = field(default_factory=dict)
    """A joint target: axis name (``A1``…, ``E1``…) → value [deg, mm] (URScript's radians converted); a Cartesian
    one: its external axes where it gives them (``E1`` [mm])."""
    tool: Array | None = None
    """``T_flange_tcp`` (4, 4) [m] the program declares for this motion; None: the calibration's TCP."""
    base: Array | None = None
    """``T_world_frame`` (4, 4) [m] the program declares for this motion; None: the world (URScript: the base)."""
    not_corrected: str = ""
    """Why this target cannot be corrected (a tool or base the program does not declare, …); '' when it can."""
    used: int = 0
    """Line of the motion that uses it (its own line for a literal)."""
    warnings: list[str] = field(default_factory=list)


def label(text: str, limit: int = 40) -> str:
    """A pose id as it may appear inside a program's comment or string: ``[A-Za-z0-9_.+-]`` only, shortened."""
    return LABEL.sub("_", text)[:limit] or "_"


def fmt(v: float, decimals: int) -> str:
    """``v`` with ``decimals`` digits, never ``-0.000``."""
    s = f"{v:.{decimals}f}"
    return s[1:] if s.startswith("-") and float(s) == 0.0 else s


def axis_names(robot: Robot) -> list[str]:
    """The program's axis name of every joint: revolute ``A1``, ``A2``, … and prismatic (the rail) ``E1``, … in
    the cell's order."""
    out, a, e = [], 0, 0
    for j in robot.joints:
        if j.kind == "revolute":
            a += 1
            out.append(f"A{a}")
        else:
            e += 1
            out.append(f"E{e}")
    return out


def need_arm(robot: Robot, language: str, revolute: int = 6, external: int = 6) -> None:
    """Refuse a robot the language cannot drive, naming what it has."""
    n_rev = sum(j.kind == "revolute" for j in robot.joints)
    n_ext = robot.dof - n_rev
    if n_rev != revolute or n_ext > external:
        ext = f" and up to {external} external axes" if external else " and no external axis"
        raise CockpitError(f"{language} programs drive a {revolute}-axis arm{ext}; robot {robot.name} has "
                           f"{n_rev} revolute and {n_ext} prismatic joints (the G-code program names any axes)")


def need_name(name: str, limit: int = 24) -> str:
    """A program name a controller accepts: a letter, then letters, digits or ``_``, at most ``limit``."""
    if not re.fullmatch(rf"[A-Za-z][A-Za-z0-9_]{{0,{limit - 1}}}", name):
        raise CockpitError(f"program name {name!r}: give a letter, then letters, digits or _ (at most {limit})")
    return name


def q_file(robot: Robot, q: Array) -> Array:
    """Joint values (N, dof) [rad, m] in the programs' units: degrees and mm."""
    return robot.to_file(np.atleast_2d(q))


def rot_zyx(a: float, b: float, c: float) -> Array:
    """``Rz(a) Ry(b) Rx(c)`` [rad]."""
    z, y, x = (np.eye(3)[k] for k in (2, 1, 0))
    return rot_axis(z, np.array(a)) @ rot_axis(y, np.array(b)) @ rot_axis(x, np.array(c))


def zyx_of(R: Array, near: tuple[float, float, float] | None = None) -> tuple[float, float, float]:
    """(a, b, c) [rad] with ``R = Rz(a) Ry(b) Rx(c)``; ``near``: whole turns added to lie nearest those angles
    (a rewritten target keeps its numbers' look)."""
    b = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    a = float(np.arctan2(R[1, 0], R[0, 0]))
    c = float(np.arctan2(R[2, 1], R[2, 2]))
    if near is None:
        return a, b, c
    turn = 2 * np.pi
    return tuple(float(v + turn * np.round((n - v) / turn)) for v, n in zip((a, b, c), near, strict=True))  # type: ignore[return-value]


def rotvec_of(R: Array) -> Array:
    """The rotation vector (3,) [rad] of ``R``."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = float(np.arccos(c))
    if th < 1e-12:
        return np.zeros(3)
    if np.pi - th < 1e-6:  # half a turn: the axis from R + I
        B = (R + np.eye(3)) / 2
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
        return axis * th
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return v * th / (2 * np.sin(th))


def rotvec_to_rot(v: Array) -> Array:
    """The rotation (3, 3) of a rotation vector [rad]."""
    v = np.asarray(v, dtype=float)
    th = float(np.linalg.norm(v))
    return np.eye(3) if th < 1e-15 else rot_axis(v / th, np.array(th))


def line_of(text: str, offset: int) -> int:
    """The 1-based line of a character offset."""
    return text.count("\n", 0, offset) + 1


def number(text: str, path: str, line: int, what: str) -> float:
    """A finite decimal number of a program, or an error naming file, line and what it is."""
    t = text.strip()
    if not re.fullmatch(NUMBER, t):
        raise DataFileError(path, line, f"{what}: {t!r} is not a number")
    v = float(t)
    if not np.isfinite(v) or abs(v) > 1e10:
        raise DataFileError(path, line, f"{what}: {t} is out of range")
    return v


def mask(text: str, blank: re.Pattern[str]) -> str:
    """``text`` with every match of ``blank`` (a language's comments and strings, never a line end) turned into
    spaces: a pattern searched in it finds code only, at the offsets of the text itself."""
    return blank.sub(lambda m: " " * len(m.group(0)), text)


def decode(raw: bytes, path: str) -> tuple[str, str]:
    """A program file's text and its encoding: UTF-8 (a BOM kept as it is), else Windows-1252/Latin-1 as KUKA
    and ABB controllers write them (every byte maps to one character and back)."""
    if len(raw) > MAX_PROGRAM_BYTES:
        raise DataFileError(path, None, f"larger than {MAX_PROGRAM_BYTES // (1024 * 1024)} MiB: not a robot program")
    if b"\x00" in raw:
        raise DataFileError(path, line_of(raw.decode("latin-1"), raw.index(b"\x00")), "a NUL byte: not a text file")
    lines = raw.count(b"\n")
    if lines > MAX_PROGRAM_LINES:
        raise DataFileError(path, MAX_PROGRAM_LINES + 1, f"more than {MAX_PROGRAM_LINES} lines: the filter's limit")
    try:
        return raw.decode("utf-8"), "utf-8"
    except UnicodeDecodeError:
        return raw.decode("latin-1"), "latin-1"


def read_file(path: str | Path) -> tuple[str, str]:
    """A program file's text and encoding (:func:`decode`); a missing file, a directory, one that cannot be read
    named as the measurement files' are."""
    from ..measurements import _open

    with _open(path, None) as fh:
        raw = fh.read(MAX_PROGRAM_BYTES + 1)
    return decode(raw if isinstance(raw, bytes) else raw.encode(), str(path))


def write_file(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    """``text`` to ``path`` in ``encoding`` (a program read as Latin-1 goes back byte for byte), through a
    temporary file beside it and a rename: a controller never loads half a program."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(text.encode(encoding))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def split_top(code: str, open_: str, close: str) -> list[tuple[int, str]]:
    """The top-level comma-separated pieces of ``code`` (commas inside ``open_`` … ``close`` do not split), each
    stripped, with the offset of its first character in ``code``."""
    out, depth, start = [], 0, 0
    for i, ch in enumerate(code + ","):
        depth += (ch == open_) - (ch == close)
        if ch == "," and depth == 0:
            piece = code[start:i]
            out.append((start + len(piece) - len(piece.lstrip()), piece.strip()))
            start = i + 1
    return out


def line_end(text: str, offset: int) -> int:
    """Offset of the end of the line holding ``offset`` (before its ``\\r\\n`` or ``\\n``)."""
    j = text.find("\n", offset)
    j = len(text) if j < 0 else j
    return j - 1 if j > 0 and text[j - 1] == "\r" else j
