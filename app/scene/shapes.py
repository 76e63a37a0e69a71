"""The robot's shapes from its URDF: meshes read from inside example-robot-data only (``resolve_mesh``), the
visuals of every link (``parse_visuals``), box visuals as capsules and cylinders (``box_primitives``), each shape
as GLB bytes with its placement in the link frame (``link_geometry``)."""

from __future__ import annotations

import functools
import io
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kinematics.robot import Robot, erd_share
from kinematics.transforms import Array, make_T, rot_xyz

ROBOT_COLOR = (255, 122, 0)


class MeshRefused(ValueError):
    """A URDF mesh reference the scene does not load (outside example-robot-data, missing)."""


def resolve_mesh(uri: str, root: Path | None = None) -> Path:
    """The file of a URDF mesh ``package://PKG/REL`` inside the example-robot-data package.

    ``PKG`` ``example-robot-data`` is the package's share directory; another ``PKG`` is one of its robot
    description folders (``package://ur_description/…``). Anything that is not ``package://``, leaves the
    package (``..``, symlinks) or does not exist raises ``MeshRefused``.
    """
    root = root if root is not None else erd_share()
    if root is None:
        raise MeshRefused(f"{uri}: the package example-robot-data is not installed")
    root = root.resolve()
    if not uri.startswith("package://"):
        raise MeshRefused(f"{uri}: only package:// meshes of example-robot-data are loaded")
    pkg, _, rel = uri[len("package://"):].partition("/")
    base = root if pkg == "example-robot-data" else root / "robots" / pkg
    path = (base / rel).resolve()
    if not path.is_relative_to(root):
        raise MeshRefused(f"{uri}: outside the example-robot-data package")
    if not path.is_file():
        raise MeshRefused(f"{uri}: no such mesh in example-robot-data")
    return path


@dataclass(frozen=True)
class Visual:
    """One ``<visual>`` of a URDF link."""

    link: str
    kind: str
    """``mesh``, ``box``, ``cylinder`` or ``sphere``."""
    T_link_visual: Array = field(repr=False)
    """Placement (4, 4) of the geometry in the link frame."""
    size: tuple[float, ...]
    """box: (x, y, z) [m]; cylinder: (radius, length) [m]; sphere: (radius,) [m]; mesh: scale (3,)."""
    filename: str = ""
    rgba: tuple[float, float, float, float] | None = None


def _floats(text: str | None, default: str) -> list[float]:
    return [float(v) for v in (text or default).split()]


def parse_visuals(urdf_text: str) -> list[Visual]:
    """Every visual of a URDF (its text), in file order (an unparsable text gives none)."""
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError:
        return []
    colors = {m.get("name"): c.get("rgba") for m in root.findall("material") if (c := m.find("color")) is not None}
    out = []
    for link in root.iter("link"):
        for vis in link.findall("visual"):
            geo = vis.find("geometry")
            if geo is None or not len(geo):
                continue
            g = geo[0]
            org = vis.find("origin")
            xyz = _floats(org.get("xyz") if org is not None else None, "0 0 0")
            rpy = _floats(org.get("rpy") if org is not None else None, "0 0 0")
            T = make_T(rot_xyz(np.array(rpy)[::-1]) if any(rpy) else np.eye(3), np.array(xyz))
            mat = vis.find("material")
            rgba_s = None
            if mat is not None:
                c = mat.find("color")
                rgba_s = c.get("rgba") if c is not None else colors.get(mat.get("name"))
            rgba = tuple(_floats(rgba_s, "")) if rgba_s else None
            if g.tag == "mesh":
                size: tuple[float, ...] = tuple(_floats(g.get("scale"), "1 1 1"))
            elif g.tag == "box":
                size = tuple(_floats(g.get("size"), "0.1 0.1 0.1"))
            elif g.tag == "cylinder":
                size = (float(g.get("radius", 0.05)), float(g.get("length", 0.1)))
            elif g.tag == "sphere":
                size = (float(g.get("radius", 0.05)),)
            else:
                continue
            out.append(Visual(link.get("name", ""), g.tag, T, size, g.get("filename", ""),
                              rgba if rgba and len(rgba) == 4 else None))
    return out


def _along(mesh, axis: int):
    """A trimesh primitive built along z turned to lie along ``axis`` (0 x, 1 y, 2 z)."""
    if axis == 2:
        return mesh
    R = np.eye(4)
    R[:3, :3] = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]]) if axis == 0 else np.array([[1, 0, 0], [0, 0, -1],
                                                                                         [0, 1, 0]])
    mesh.apply_transform(R)
    return mesh


def box_primitives(size: tuple[float, ...], joint_axis: Array | None, prismatic: bool) -> list:
    """Rounder shapes for a box visual (trimesh meshes in the box's frame).

    An elongated box (longest side ≥ 1.5 × the next) becomes a capsule along its longest side; a compact one a
    cylinder along the side nearest to the joint axis (a motor housing, a turret, a flange). A link moved by a
    prismatic joint (a carriage) keeps its box.
    """
    import trimesh

    d = np.asarray(size, dtype=float)
    if prismatic or joint_axis is None:
        return [trimesh.creation.box(extents=d)]
    order = np.argsort(d)[::-1]
    if d[order[0]] >= 1.5 * d[order[1]]:
        a = int(order[0])
        r = 0.5 * float(np.mean(np.delete(d, a)))
        return [_along(trimesh.creation.capsule(height=max(d[a] - 2 * r, 1e-3), radius=r, count=[24, 24]), a)]
    a = int(np.argmax(np.abs(joint_axis)))
    r = 0.5 * float(np.max(np.delete(d, a)))
    return [_along(trimesh.creation.cylinder(radius=r, height=d[a], sections=40), a)]


@functools.lru_cache(maxsize=64)
def _load_mesh_glb(path: str, scale: tuple[float, ...]) -> bytes:
    """A mesh file as GLB bytes (its materials kept), scaled."""
    import trimesh

    m = trimesh.load(path)
    if tuple(scale) != (1.0, 1.0, 1.0):
        S = np.diag([*scale, 1.0])
        m.apply_transform(S)
    buf = io.BytesIO()
    m.export(buf, file_type="glb")
    return buf.getvalue()


def _glb(mesh, rgba: tuple[float, ...] | None) -> bytes:
    import trimesh

    c = np.array(rgba if rgba else (*(np.array(ROBOT_COLOR) / 255), 1.0)) * 255
    mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile(c.astype(np.uint8), (len(mesh.faces), 1)))
    buf = io.BytesIO()
    mesh.export(buf, file_type="glb")
    return buf.getvalue()


def link_geometry(robot: Robot) -> dict[str, list[tuple[bytes, Array]]]:
    """Per URDF link, the GLB of each of its shapes and its placement (4, 4) in the link frame."""
    import trimesh

    joint_of = {j.name: j for j in robot.joints}
    child_joint = {}
    try:
        for jt in ET.fromstring(robot.urdf_text).iter("joint"):
            ch = jt.find("child")
            if ch is not None and jt.get("name") in joint_of:
                child_joint[ch.get("link", "")] = joint_of[jt.get("name", "")]
    except ET.ParseError:
        pass
    out: dict[str, list[tuple[bytes, Array]]] = {}
    for v in parse_visuals(robot.urdf_text):
        shapes: list[tuple[bytes, Array]] = []
        if v.kind == "mesh":
            try:
                shapes.append((_load_mesh_glb(str(resolve_mesh(v.filename)), v.size), v.T_link_visual))
            except (MeshRefused, ValueError, OSError, ImportError, KeyError, IndexError):
                continue  # an unreadable or refused mesh: the link keeps its other visuals and the skeleton
        elif v.kind == "box":
            j = child_joint.get(v.link)
            axis = None if j is None else v.T_link_visual[:3, :3].T @ j.axis
            shapes += [(_glb(m, v.rgba if v.rgba and v.rgba[:3] != (1.0, 1.0, 1.0) else None), v.T_link_visual)
                       for m in box_primitives(v.size, axis, j is not None and j.kind == "prismatic")]
        elif v.kind == "cylinder":
            shapes.append((_glb(trimesh.creation.cylinder(radius=v.size[0], height=v.size[1], sections=40), v.rgba),
                           v.T_link_visual))
        elif v.kind == "sphere":
            shapes.append((_glb(trimesh.creation.icosphere(radius=v.size[0]), v.rgba), v.T_link_visual))
        out.setdefault(v.link, []).extend(shapes)
    return out
