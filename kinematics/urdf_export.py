"""URDF export of a calibration: the geometric part (ΔA, joint offsets) folded into the joint origins of the
robot's own URDF; what a URDF cannot carry is named in a comment in the file."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .effects import BY_NAME, REGISTRY
from .model import FlexibleModel
from .spec import sort_instances
from .transforms import Array, make_T, rot_axis

NOT_IN_URDF = tuple(e.name for e in REGISTRY if e.urdf != "folded" and not e.hidden)


def _urdf_rpy(R: Array) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1, 1)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def _rpy_matrix(rpy: Array) -> Array:
    r, p, y = rpy
    return rot_axis(np.array([0, 0, 1.0]), np.array(y)) @ rot_axis(np.array([0, 1.0, 0]), np.array(p)) @ rot_axis(
        np.array([1.0, 0, 0]), np.array(r))


def correction(model: FlexibleModel, k: int) -> Array:
    """The geometric correction C (4, 4) of chain joint ``k`` in its own frame: ΔA · joint offset."""
    j = model.robot.joints[k]
    C = np.eye(4)
    for e in sort_instances(model.robot, model.effects):  # ΔA, then the joint offset
        if e.location == j.name and e.kind.urdf == "folded":
            T = e.kind.urdf_transform(model.robot, e, model.registry.values[model.indices(e)])
            assert T is not None
            C = C @ T
    return C


def export_urdf(model: FlexibleModel, path: str | Path) -> list[str]:
    """Write the robot's URDF with the geometric part (ΔA, joint offsets) folded into the joint origins.

    Returns the effects a URDF cannot carry that are non-zero in the model (stated in a comment in the file).
    """
    robot = model.robot
    root = ET.fromstring(robot.urdf_text)  # the robot's own URDF text: works for a robot loaded from text too
    tree = ET.ElementTree(root)
    joints = {el.get("name"): el for el in root.iter("joint")}
    for k, j in enumerate(robot.joints):
        el = joints[j.name]
        org = el.find("origin")
        if org is None:
            org = ET.SubElement(el, "origin")
        xyz = np.array([float(v) for v in (org.get("xyz") or "0 0 0").split()])
        rpy = np.array([float(v) for v in (org.get("rpy") or "0 0 0").split()])
        T = make_T(_rpy_matrix(rpy), xyz) @ correction(model, k)
        org.set("xyz", " ".join(f"{v:.9g}" for v in T[:3, 3]))
        org.set("rpy", " ".join(f"{v:.12g}" for v in _urdf_rpy(T[:3, :3])))
    reg = model.registry
    missing = sorted({p.effect for i, p in enumerate(reg.params)
                      if p.effect in NOT_IN_URDF and BY_NAME[p.effect].urdf == "no"
                      and abs(reg.values[i]) > 0})
    note = ("Calibrated by the accurate-robot cockpit: link/rail geometry and joint offsets are folded into the "
            "joint origins. A URDF cannot carry: the tracker frame, target (SMR) and TCP offsets, the payload, "
            + (", ".join(missing) if missing else "(no other effect is non-zero)")
            + "; use PARAMS.json with the cockpit's compensated kinematics for those.")
    root.insert(0, ET.Comment(" " + note + " "))
    tree.write(str(path), encoding="unicode", xml_declaration=True)
    return missing
