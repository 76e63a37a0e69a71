"""A robot loaded from a cell file, carried in PARAMS.json (issue 22 #11): the document keeps the cell file's
and the URDF's text and SHA-256, so that ``cockpit export`` / ``compensate`` / ``predict`` rebuild the robot from
the document alone, and a ``--robot CELL.toml`` whose cell or URDF differs from the calibrated one is refused
naming the file that differs (the parameters are of the robot as it was calibrated)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from .cell_file import MAX_CELL_BYTES
from .errors import CockpitError, ParamsFileError
from .robot import BUILTIN, Robot, load_robot_text


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()


def _fingerprint(r: Robot) -> tuple:
    return (r.name, tuple(r.joint_names), tuple(r.target_names), tuple(t.name for t in r.tcps),
            np.round(np.concatenate([r.T_world_base.ravel(), r.T_world_tracker.ravel(), r.T_flange_tcp.ravel(),
                                     *[t.p_flange for t in r.targets], r.lower, r.upper]), 12).tobytes())


def cell_text(robot: Robot) -> str | None:
    """The text of the cell file ``robot`` was built from, where it can still be read and builds this very robot
    (its cell path as given; a server's copy beside its URDF); None otherwise (a robot from text held in memory)."""
    if robot.name in BUILTIN:
        return None
    cell = Path(robot.cell_path)
    candidates = [cell] + ([Path(robot.urdf_path).parent / cell.name] if robot.urdf_path else [])
    for p in candidates:
        try:
            if not p.is_file() or p.stat().st_size > MAX_CELL_BYTES:
                continue
            text = p.read_text(encoding="utf-8-sig")
            if _fingerprint(load_robot_text(text, robot.urdf_text, cell_name=robot.cell_path)) == _fingerprint(robot):
                return text
        except (OSError, UnicodeDecodeError, CockpitError):
            continue
    return None


def robot_record(robot: Robot) -> dict | None:
    """PARAMS.json's ``cell`` of a robot that is not built in: the cell file's name, text and SHA-256 (where it can
    be read) and the URDF's entry, text and SHA-256; None for a built-in robot (its name is enough)."""
    if robot.name in BUILTIN:
        return None
    text = cell_text(robot)
    return {"file": Path(robot.cell_path).name, "sha256": None if text is None else _sha(text), "text": text,
            "urdf": robot.urdf_spec, "urdf_sha256": _sha(robot.urdf_text), "urdf_text": robot.urdf_text}


def robot_from_record(doc: dict, path: str) -> Robot | None:
    """The robot a PARAMS.json document carries (its ``cell``), or None when it carries none."""
    rec = doc.get("cell")
    if not isinstance(rec, dict) or not isinstance(rec.get("text"), str) or not isinstance(rec.get("urdf_text"), str):
        return None
    for key, text in (("sha256", rec["text"]), ("urdf_sha256", rec["urdf_text"])):
        if rec.get(key) != _sha(text):
            raise ParamsFileError(f"{path}: cell.{key} does not match the stored text: the file was edited or is "
                                  "damaged")
    return load_robot_text(rec["text"], rec["urdf_text"], cell_name=f"{path} (cell {rec.get('file', 'cell.toml')})")


def check_record(doc: dict, robot: Robot, path: str) -> None:
    """``robot`` (e.g. ``--robot CELL.toml``) must be the robot the document was calibrated with: the same URDF and,
    where both are known, the same cell file; else ParamsFileError naming what differs."""
    rec = doc.get("cell")
    if not isinstance(rec, dict) or robot.name in BUILTIN:
        return
    differ = []
    if rec.get("urdf_sha256") and rec["urdf_sha256"] != _sha(robot.urdf_text):
        differ.append(f"the URDF {robot.urdf_spec!r} (sha256 {_sha(robot.urdf_text)[:12]}, calibrated with "
                      f"{str(rec['urdf_sha256'])[:12]})")
    text = cell_text(robot) if rec.get("sha256") else None
    if text is not None and rec["sha256"] != _sha(text):
        differ.append(f"the cell file {robot.cell_path} (sha256 {_sha(text)[:12]}, calibrated with "
                      f"{str(rec['sha256'])[:12]})")
    if differ:
        raise ParamsFileError(f"{path}: {' and '.join(differ)} differ from the robot these parameters were "
                              f"calibrated with: leave --robot out to use the cell and URDF stored in {path}, or "
                              "calibrate again")
