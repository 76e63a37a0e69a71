"""Robot programs: measurement programs written for a pose set, and programs filtered through a calibration.

One module per language — :mod:`.krl` (KUKA KRL ``.src`` + ``.dat``), :mod:`.rapid` (ABB RAPID ``.mod``),
:mod:`.urscript` (Universal Robots ``.script``), :mod:`.gcode` (a CNC controller's G-code, the seed's Siemens
840D-style robot) — each with ``measurement`` (the program that visits the poses), ``targets`` (the poses and
joint positions a program writes, where they are in its text), ``rewrite`` (a target's text with another pose)
and ``comment``; :mod:`.common` what they share, :mod:`.filter` the filter itself.
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np

from ..errors import CockpitError
from ..robot import Robot
from ..transforms import Array
from . import gcode, krl, rapid, urscript
from .filter import FilterResult, filter_program

LANGUAGES: dict[str, ModuleType] = {"krl": krl, "rapid": rapid, "urscript": urscript, "gcode": gcode}
"""Format name → its module."""
EXTENSIONS: dict[str, str] = {".src": "krl", ".dat": "krl", ".mod": "rapid", ".modx": "rapid", ".prg": "rapid",
                              ".script": "urscript", ".urs": "urscript", ".nc": "gcode", ".gcode": "gcode",
                              ".ngc": "gcode", ".mpf": "gcode", ".spf": "gcode"}
"""File extension → format."""

__all__ = ["EXTENSIONS", "LANGUAGES", "FilterResult", "filter_program", "format_of", "joints_of", "language"]


def language(name: str) -> ModuleType:
    """The module of a format, or an error listing the formats."""
    if name not in LANGUAGES:
        raise CockpitError(f"unknown program format {name!r}: give one of {', '.join(LANGUAGES)}")
    return LANGUAGES[name]


def format_of(path: str, given: str | None = None) -> str:
    """The format of a program file: ``given``, else from its extension (an error lists them)."""
    if given:
        language(given)
        return given
    ext = Path(path).suffix.lower()
    if ext not in EXTENSIONS:
        raise CockpitError(f"{path}: cannot tell the program's language from {ext or 'no extension'!r}: give "
                           f"--format ({', '.join(LANGUAGES)}) or name it {', '.join(EXTENSIONS)}")
    return EXTENSIONS[ext]


def joints_of(lang: ModuleType, files: dict[str, str], robot: Robot) -> Array:
    """The joint positions (N, dof) [deg, mm] a program's joint moves command, in order (a measurement program
    read back): every axis of the robot must be given."""
    from .common import axis_names

    names = axis_names(robot)
    rows = []
    for t in lang.targets(files, robot):
        if t.T is None and t.q:
            missing = [n for n in names if n not in t.q]
            if missing:
                raise CockpitError(f"{t.file}:{t.line}: the joint target lacks {', '.join(missing)}")
            rows.append([t.q[n] for n in names])
    return np.array(rows, dtype=float).reshape(-1, robot.dof)
