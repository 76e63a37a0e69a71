"""The 3D scene (viser, its own port): the robot drawn from its URDF, the tracker, the working volume, pose-set
ghosts, live readings and error vectors scaled to a readable length, with a colour legend in mm.

- Meshes: a URDF ``<mesh filename="package://PKG/REL">`` is read from inside the example-robot-data package only
  (``resolve_mesh``; anything else is refused and the link falls back to primitives). Box visuals (the KR360's)
  become capsules and cylinders (``box_primitives``); links without a visual get nothing but the skeleton line.
- Camera: ``framing_box`` bounds the robot's reachable space (base, joint origins and TCP over poses drawn
  within the joint limits); ``camera_for_box`` places the camera so that box fills the view. It reframes on
  every robot change.
- Error vectors: the 95th-percentile error is drawn ``VECTOR_FRACTION`` of the framing box's diagonal long
  (``vector_magnification``); colours run from green (0) to red (the 95th percentile and beyond), legend in mm.
- A click near a pose (a reading's point or a pose-set ghost) selects it: ``Scene.state()`` reports it with a
  counter the page polls, and the robot moves to that pose.

Frames: everything in the world frame [m]; ``T_world_link = T_world_base · T_base_link(q)`` from pinocchio's
kinematics of the whole URDF tree (fixed links included), the chain's joints set, the others at zero.
"""

from __future__ import annotations

import functools
import io
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kinematics.gravity import nominal_chain
from kinematics.model import FlexibleModel
from kinematics.robot import Robot, erd_share
from kinematics.transforms import Array, make_T, rot_to_wxyz, rot_xyz

VECTOR_FRACTION = 0.04
"""On-screen length of the 95th-percentile error vector, as a fraction of the framing box's diagonal."""
PICK_ANGLE = np.radians(2.0)
"""A click selects the pose nearest to its ray within this angle [rad]."""
ROBOT_COLOR = (255, 122, 0)
LEGEND_STOPS = ((0.0, (0, 170, 60)), (0.5, (240, 200, 0)), (1.0, (215, 25, 28)))
"""Colour map of the error magnitude, 0 … the 95th percentile: (fraction, RGB)."""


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


class LinkKinematics:
    """Placements of every URDF link (fixed ones included) for the chain's joint values, in the world frame."""

    def __init__(self, robot: Robot):
        import pinocchio as pin

        self.pin = pin
        self.robot = robot
        self.model = pin.buildModelFromXML(robot.urdf_text)
        self.data = self.model.createData()
        self.idx_q = [self.model.joints[self.model.getJointId(n)].idx_q for n in robot.joint_names]
        self.frames = {f.name: k for k, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY}
        self.base = self.model.getFrameId(robot.base_link)

    def link_poses(self, q: Array) -> dict[str, Array]:
        """``T_world_link`` (4, 4) of every link for the chain's joint values ``q`` (dof,) [rad, m]."""
        pin = self.pin
        qp = pin.neutral(self.model)
        for i, v in zip(self.idx_q, q, strict=True):
            qp[i] = v
        pin.framesForwardKinematics(self.model, self.data, qp)
        T_world_root = self.robot.T_world_base @ np.linalg.inv(self.data.oMf[self.base].homogeneous)
        return {name: T_world_root @ self.data.oMf[k].homogeneous for name, k in self.frames.items()}


def home_pose(robot: Robot) -> Array:
    """The pose shown first [rad, m]: zero where the limits allow it, a rail in its middle."""
    lo, hi = robot.lower, robot.upper
    q = np.clip(np.zeros(robot.dof), lo, hi)
    for k, j in enumerate(robot.joints):
        if j.kind == "prismatic" and np.isfinite(lo[k] + hi[k]):
            q[k] = 0.5 * (lo[k] + hi[k])
    return q


def framing_box(robot: Robot, n: int = 256, seed: int = 0, coverage: float = 0.9) -> tuple[Array, Array]:
    """(lo, hi) [m] of the space the robot mostly occupies: its base, first joint and targets at home, and the central
    ``coverage`` (per axis) of its other joint origins and TCP over ``n`` poses drawn within the joint limits
    (a revolute range capped at ±180°)."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.lower.copy(), robot.upper.copy()
    rev = np.array([j.kind == "revolute" for j in robot.joints])
    lo[rev], hi[rev] = np.maximum(lo[rev], -np.pi), np.minimum(hi[rev], np.pi)
    q = lo + (hi - lo) * rng.random((n, robot.dof))
    ch = nominal_chain(robot, q)
    tcp = ch.p[:, -1] + np.einsum("nij,j->ni", ch.R[:, -1], robot.T_flange_tcp[:3, 3])
    reach = np.vstack([ch.p[:, 1:].reshape(-1, 3), tcp])
    home = FlexibleModel(robot, []).predict(home_pose(robot)[None], frame="world").points[0]
    fixed = np.vstack([robot.T_world_base[:3, 3][None], ch.p[:, 0], home])  # base, first joint (a rail), home
    lo = np.minimum(np.percentile(reach, 100 * (1 - coverage) / 2, axis=0), fixed.min(axis=0))
    hi = np.maximum(np.percentile(reach, 100 * (1 + coverage) / 2, axis=0), fixed.max(axis=0))
    return lo, hi


def camera_basis(direction: Array) -> tuple[Array, Array, Array]:
    """(back, right, up) unit vectors of a camera looking along ``-direction`` with world +z up."""
    b = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    r = np.cross(np.array([0.0, 0.0, 1.0]), b)
    r = r / np.linalg.norm(r) if np.linalg.norm(r) > 1e-9 else np.array([1.0, 0.0, 0.0])
    return b, r, np.cross(b, r)


def camera_for_box(lo: Array, hi: Array, fov: float = np.radians(75.0), aspect: float = 1.3,
                   direction: tuple[float, float, float] = (1.0, -1.1, 0.75), margin: float = 1.08
                   ) -> tuple[Array, Array]:
    """(camera position, look-at point) [m]: looking along ``-direction`` at the box centre, as close as it can be
    with every corner of the box inside a view of vertical field of view ``fov`` [rad] and width/height
    ``aspect`` (``margin`` to spare)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    c = 0.5 * (lo + hi)
    b, r, u = camera_basis(np.asarray(direction, dtype=float))
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - c
    tv = np.tan(0.5 * fov)
    need = corners @ b + np.maximum(np.abs(corners @ u) / tv, np.abs(corners @ r) / (tv * aspect))
    d = max(float(need.max()) * margin, 0.5)
    return c + b * d, c


def vector_magnification(err_norm: Array, box_diagonal: float, fraction: float = VECTOR_FRACTION) -> float:
    """Magnification that draws the 95th-percentile error ``fraction`` of ``box_diagonal`` long (1 if no error)."""
    e = np.asarray(err_norm, dtype=float)
    e = e[np.isfinite(e)]
    p95 = float(np.percentile(e, 95)) if e.size else 0.0
    return fraction * box_diagonal / p95 if p95 > 0 else 1.0


def error_colors(err_norm: Array, top: float) -> np.ndarray:
    """RGB (N, 3) uint8 of each error on the legend's map, 0 … ``top`` (beyond: the last colour)."""
    t = np.clip(np.asarray(err_norm, dtype=float) / max(top, 1e-12), 0.0, 1.0)
    xs = [s for s, _ in LEGEND_STOPS]
    rgb = np.array([c for _, c in LEGEND_STOPS], dtype=float)
    return np.stack([np.interp(t, xs, rgb[:, i]) for i in range(3)], axis=-1).round().astype(np.uint8)


def legend(top_mm: float, n: int = 5) -> list[dict]:
    """Legend stops: error [mm] and its colour (``#rrggbb``) from 0 to ``top_mm``."""
    v = np.linspace(0.0, top_mm, n)
    return [{"mm": float(x), "color": "#" + "".join(f"{int(c):02x}" for c in col)}
            for x, col in zip(v, error_colors(v, top_mm), strict=True)]


def pick(points: Array, origin: Array, direction: Array, max_angle: float = PICK_ANGLE) -> int | None:
    """Index of the point (N, 3) nearest to a click ray in angle, if within ``max_angle`` [rad] and in front."""
    p = np.asarray(points, dtype=float) - np.asarray(origin, dtype=float)
    if not len(p):
        return None
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    dist = np.linalg.norm(p, axis=1)
    cos = (p @ d) / np.maximum(dist, 1e-12)
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    k = int(np.argmin(ang))
    return k if ang[k] <= max_angle else None


class Scene:
    """The viser server and what it shows."""

    def __init__(self, robot: Robot, port: int = 8080, host: str = "127.0.0.1"):
        import viser

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.lock = threading.RLock()
        self.errors: dict | None = None
        self.error_pose: str | None = None
        self.poses: tuple[list[str], Array] | None = None
        self.selected: dict | None = None
        self.selections = 0
        self.vectors: dict | None = None
        self.handles: list = []
        self.layer_handles: dict[str, list] = {"ghosts": [], "vectors": [], "volume": []}
        self.folder: object | None = None
        s = self.server.scene
        s.set_up_direction("+z")
        s.add_light_hemisphere("/light/sky", intensity=1.2)
        gui = self.server.gui
        gui.configure_theme(control_width="small", show_logo=False, show_share_button=False)
        with gui.add_folder("Show", order=1):
            self.show = {"ghosts": gui.add_checkbox("pose ghosts", True), "vectors": gui.add_checkbox("error vectors",
                                                                                                      True),
                         "volume": gui.add_checkbox("working volume", True)}
            for layer, cb in self.show.items():
                cb.on_update(functools.partial(self._layer_toggled, layer))
        with gui.add_folder("Error vectors", order=2):
            self.length = gui.add_slider("95th pct length [%]", 1.0, 20.0, 0.5, 100 * VECTOR_FRACTION)
            self.length.on_update(lambda _e: self._draw_errors())
            self.which = gui.add_dropdown("model", ("calibrated", "nominal"), initial_value="calibrated")
            self.which.on_update(lambda _e: self._draw_errors())
            self.mag_text = gui.add_markdown("no error vectors shown")
        panel = gui.main_panel  # small and collapsed: the scene gets the frame, the panel opens on demand
        panel.float(x=-8, y=8, width=260)
        panel.minimize()
        self.legend_panel = gui.add_panel(visible=False)  # the colour legend stays on screen with the panel closed
        with self.legend_panel.add_tab("Error vectors"):
            self.legend_html = gui.add_html("")
        self.legend_panel.float(x=8, y=-8, width=220)
        self.robot = robot
        self._build(robot)

        s.on_click()(self._clicked)

        @self.server.on_client_connect
        def _(client) -> None:
            with self.lock:
                client.camera.position, client.camera.look_at = self.camera

    # ------------------------------------------------------------------ robot
    def set_robot(self, robot: Robot) -> None:
        """Show another robot (its shapes, tracker, sliders) and frame it; nothing happens for the one shown."""
        with self.lock:
            if robot.name == self.robot.name:
                return
            for h in self.handles:
                h.remove()
            self.handles = []
            for hs in self.layer_handles.values():
                for h in hs:
                    h.remove()
                hs.clear()
            if self.folder is not None:
                self.folder.remove()  # type: ignore[attr-defined]
            for node in ("/robot", "/errors", "/live", "/selected"):
                try:
                    self.server.scene.remove_by_name(node)
                except Exception:  # noqa: BLE001 - the node may not exist
                    pass
            self.errors, self.error_pose, self.poses, self.selected, self.vectors = None, None, None, None, None
            self.robot = robot
            self._build(robot)
            self._update_legend()

    def _build(self, robot: Robot) -> None:
        s = self.server.scene
        self.q = home_pose(robot)
        self.kin = LinkKinematics(robot)
        self.box = framing_box(robot)
        self.diagonal = float(np.linalg.norm(self.box[1] - self.box[0]))
        self.camera = camera_for_box(*self.box)
        self.link_frames = {}
        for link, shapes in link_geometry(robot).items():
            if not shapes or link not in self.kin.frames:
                continue
            f = s.add_frame(f"/robot/{link}", show_axes=False)
            for k, (glb, T) in enumerate(shapes):
                s.add_glb(f"/robot/{link}/shape{k}", glb, wxyz=tuple(rot_to_wxyz(T[:3, :3])), position=tuple(T[:3, 3]))
            self.link_frames[link] = f
        j0 = robot.joints[0]
        if j0.kind == "prismatic" and np.isfinite(j0.lower + j0.upper):
            a = robot.T_world_base[:3, :3] @ j0.axis
            length = j0.upper - j0.lower
            mid = robot.T_world_base[:3, 3] + a * (j0.lower + length / 2)
            self.handles.append(s.add_box("/rail", color=(90, 90, 100), dimensions=(length + 1.0, 0.8, 0.15),
                                          wxyz=tuple(rot_to_wxyz(_frame_x(a))),
                                          position=(mid[0], mid[1], mid[2] + 0.075)))
        size = max(self.diagonal, 0.5)
        lo, hi = self.box
        c = 0.5 * (lo + hi)
        self.handles.append(s.add_grid("/floor", width=float(hi[0] - lo[0]) + 2.0, height=float(hi[1] - lo[1]) + 2.0,
                                       cell_size=0.25 if size < 4 else 0.5, position=(c[0], c[1], 0.0)))
        T = robot.T_world_tracker
        if robot.tracker_known:
            self.handles.append(s.add_frame("/tracker", axes_length=0.3, axes_radius=0.02,
                                            wxyz=tuple(rot_to_wxyz(T[:3, :3])), position=tuple(T[:3, 3])))
            s.add_label("/tracker/label", "laser tracker", position=(0.0, 0.0, 0.35))  # removed with /tracker
            s.add_box("/tracker/body", color=(30, 30, 30), dimensions=(0.25, 0.25, 0.35), position=(0, 0, -0.2))
        gui = self.server.gui
        folder = gui.add_folder(f"Joints of {robot.name}", order=0)
        self.folder = folder
        with folder:
            self.sliders = []
            for k, jt in enumerate(robot.joints):
                scale = jt.file_scale
                sl = gui.add_slider(f"{jt.name} [{jt.unit}]", float(jt.lower * scale), float(jt.upper * scale),
                                    1.0 if jt.kind == "prismatic" else 0.5, float(self.q[k] * scale))

                def moved(_event: object, k: int = k, sl=sl, scale: float = scale) -> None:
                    self._slider(k, sl.value / scale)

                sl.on_update(moved)
                self.sliders.append(sl)
        self._build_tool()
        self.draw_robot()
        for client in self.server.get_clients().values():
            client.camera.position, client.camera.look_at = self.camera
        self.server.initial_camera.position, self.server.initial_camera.look_at = self.camera

    def _slider(self, k: int, value: float) -> None:
        self.q[k] = value
        self.draw_robot()

    def set_joints(self, joints: dict[str, float]) -> None:
        """Put the robot in a pose given in file units (deg, mm) by joint name."""
        with self.lock:
            for name, v in joints.items():
                if name in self.robot.joint_names:
                    k = self.robot.joint_names.index(name)
                    self.q[k] = v / self.robot.joints[k].file_scale
                    self.sliders[k].value = v  # type: ignore[misc]
            self.draw_robot()

    def _set_q(self, q: Array) -> None:
        self.q = np.asarray(q, dtype=float).copy()
        for k, sl in enumerate(self.sliders):
            sl.value = float(self.q[k] * self.robot.joints[k].file_scale)  # type: ignore[misc]
        self.draw_robot()

    def _build_tool(self) -> None:
        """The flange frame with the targets, the TCP and the end effector (a cylinder flange → TCP) in it."""
        s = self.server.scene
        self.tool_frame = s.add_frame("/robot/tool", show_axes=False)
        r = 0.006 * max(self.diagonal, 1.0)
        for t in self.robot.targets:
            s.add_icosphere(f"/robot/tool/{t.name}", radius=r, color=(220, 20, 60), position=tuple(t.p_flange))
        tcp = self.robot.T_flange_tcp[:3, 3]
        s.add_icosphere("/robot/tool/TCP", radius=r, color=(30, 144, 255), position=tuple(tcp))
        length = float(np.linalg.norm(tcp))
        if length > 1e-3:
            radius = float(np.clip(0.35 * length, 0.015, 0.16))
            s.add_cylinder("/robot/tool/effector", radius=radius, height=length, color=(120, 120, 120), opacity=0.7,
                           wxyz=tuple(rot_to_wxyz(_frame_z(tcp / length))), position=tuple(tcp / 2))
        self.skeleton = s.add_line_segments("/robot/skeleton", np.zeros((self.robot.dof, 2, 3)),
                                            colors=(60, 60, 60), thickness=3.0, thickness_units="screen")

    def draw_robot(self) -> None:
        """Move the robot to ``self.q``: only node poses and the skeleton's points change (no node is re-added)."""
        with self.lock:
            poses = self.kin.link_poses(self.q)
            for link, f in self.link_frames.items():
                T = poses[link]
                f.wxyz, f.position = tuple(rot_to_wxyz(T[:3, :3])), tuple(T[:3, 3])
            ch = nominal_chain(self.robot, self.q[None])
            p = ch.p[0]  # the model's flange is the last joint's link frame (a tool-link offset is in the targets)
            self.tool_frame.wxyz, self.tool_frame.position = tuple(rot_to_wxyz(ch.R[0, -1])), tuple(p[-1])
            pts = np.vstack([self.robot.T_world_base[:3, 3][None], p])
            self.skeleton.points = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)

    # ------------------------------------------------------------------ layers
    def set_layers(self, **shown: bool) -> None:
        """Show or hide ``ghosts``, ``vectors``, ``volume`` (the panel's checkboxes follow)."""
        for layer, on in shown.items():
            if layer not in self.show:
                raise ValueError(f"no layer {layer!r}: layers are {', '.join(self.show)}")
            self.show[layer].value = bool(on)  # type: ignore[misc]
            self._apply_layer(layer)

    def _layer_toggled(self, layer: str, _event: object) -> None:
        self._apply_layer(layer)

    def _apply_layer(self, layer: str) -> None:
        with self.lock:
            for h in self.layer_handles[layer]:
                h.visible = bool(self.show[layer].value)
            if layer == "vectors":
                self._update_legend()

    def _layer(self, layer: str, handle) -> None:
        handle.visible = bool(self.show[layer].value)
        self.layer_handles[layer] = [h for h in self.layer_handles[layer] if h.name != handle.name] + [handle]

    def _cloud(self, layer: str, name: str, points: Array, rgb: tuple[int, int, int], size: float) -> None:
        """A point cloud of a layer, redrawn in place when it exists (a re-added node can lag in the browser)."""
        colors = np.tile(np.array(rgb, dtype=np.uint8), (len(points), 1))
        old = next((h for h in self.layer_handles[layer] if h.name == name), None)
        if old is not None:
            old.points, old.colors = np.asarray(points, dtype=np.float32), colors
        else:
            self._layer(layer, self.server.scene.add_point_cloud(name, np.asarray(points), colors=colors,
                                                                 point_size=size, point_shape="circle"))

    # ------------------------------------------------------------------ poses and readings
    def show_poseset(self, q: Array, volume_mm: list[float] | None, ids: list[str] | None = None) -> None:
        """Ghosts (TCP and targets) of a pose set (P, dof) [rad, m] and its working volume [mm]."""
        with self.lock:
            s = self.server.scene
            pred = FlexibleModel(self.robot, []).predict(q, frame="world")
            self.poses = (list(ids) if ids is not None else [str(k + 1) for k in range(len(q))], np.asarray(q))
            self.ghost_points = pred.points[:, -1]
            r = 0.004 * max(self.diagonal, 1.0)
            self._cloud("ghosts", "/poses/tcp", pred.points[:, -1], (30, 144, 255), 2 * r)
            self._cloud("ghosts", "/poses/smr", pred.points[:, :-1].reshape(-1, 3), (220, 20, 60), r)
            for h in [h for h in self.layer_handles["volume"] if h.name == "/volume"]:
                h.remove()  # a pose set without a volume (an uploaded one) shows none
            self.layer_handles["volume"] = []
            if volume_mm:
                v = np.array(volume_mm, dtype=float) / 1000.0
                lo, hi = np.minimum(v[:3], v[3:]), np.maximum(v[:3], v[3:])
                self._layer("volume", s.add_line_segments("/volume", box_edges(lo, hi), colors=(0, 160, 0),
                                                          thickness=2.0, thickness_units="screen"))
            if len(q):
                self._set_q(q[0])

    def show_live(self, points_mm: list[list[float]]) -> None:
        """Live readings (tracker frame, mm) shown in the world through the cell's tracker placement."""
        if not points_mm:
            return
        T = self.robot.T_world_tracker
        p = np.asarray(points_mm, dtype=float) / 1000.0 @ T[:3, :3].T + T[:3, 3]
        with self.lock:
            self.server.scene.add_point_cloud("/live", p, colors=(255, 215, 0), point_size=0.004 * self.diagonal,
                                              point_shape="circle")

    def clear_errors(self) -> None:
        """Take the error vectors (and their legend) out of the scene: a failed fit, or none open."""
        with self.lock:
            for h in self.layer_handles["vectors"]:
                h.remove()
            self.layer_handles["vectors"].clear()
            self.errors, self.error_pose, self.vectors = None, None, None
            self.mag_text.content = "no error vectors shown"
            self._update_legend()

    def show_errors(self, residuals: dict, pose: str | None = None) -> None:
        """Error vectors of every reading, or of one pose (the robot is then put in that pose)."""
        with self.lock:
            self.errors = residuals
            self.error_pose = pose
            if pose is not None:
                k = residuals["pose"].index(pose)
                self.set_joints(dict(zip(residuals["joints"], residuals["q"][k], strict=True)))
            self._draw_errors()

    def _draw_errors(self) -> None:
        with self.lock:
            if not self.errors:
                return
            key = "calibrated_mm" if self.which.value == "calibrated" else "nominal_mm"
            sel = np.array([self.error_pose is None or p == self.error_pose for p in self.errors["pose"]])
            p = np.asarray(self.errors["world_mm"], dtype=float)[sel] / 1000.0
            e = np.asarray(self.errors[key], dtype=float)[sel] / 1000.0
            norm = np.linalg.norm(e, axis=1)
            mag = vector_magnification(norm, self.diagonal, float(self.length.value) / 100.0)
            p95 = float(np.percentile(norm, 95)) if len(norm) else 0.0
            colors = error_colors(norm, p95)
            self.vectors = {"model": self.which.value, "magnification": mag, "p95_mm": p95 * 1e3,
                            "max_mm": float(norm.max(initial=0.0)) * 1e3, "count": int(len(norm)),
                            "legend": legend(p95 * 1e3)}
            s = self.server.scene
            tip = p + e * mag
            w = 0.0015 * max(self.diagonal, 1.0)
            seg = np.stack([p, tip], axis=1).astype(np.float32)
            shown = {h.name: h for h in self.layer_handles["vectors"]}
            if "/errors/vectors" in shown and "/errors/at" in shown:  # redraw in place (a re-added node can lag)
                shown["/errors/vectors"].points, shown["/errors/vectors"].colors = seg, colors
                shown["/errors/at"].points, shown["/errors/at"].colors = p.astype(np.float32), colors
            else:
                self._layer("vectors", s.add_arrows("/errors/vectors", seg, colors=colors, shaft_radius=w,
                                                    head_radius=2.5 * w, head_length=6 * w))
                self._layer("vectors", s.add_point_cloud("/errors/at", p, colors=colors, point_size=3 * w,
                                                         point_shape="circle"))
            self.mag_text.content = (f"{len(norm)} readings, {self.which.value} model: 95th percentile "
                                     f"{p95 * 1e3:.3f} mm drawn ×{mag:.0f}")
            self._update_legend()

    def _update_legend(self) -> None:
        v = self.vectors
        self.legend_panel.visible = bool(v) and bool(self.show["vectors"].value)
        if not v:
            self.legend_html.content = ""
            return
        stops = ", ".join(f"{s['color']} {100 * k / (len(v['legend']) - 1):.0f}%" for k, s in enumerate(v["legend"]))
        ticks = "".join(f"<span>{s['mm']:.3g}</span>" for s in v["legend"])
        self.legend_html.content = (
            f'<div style="font:12px sans-serif;padding:2px 4px">error [mm], {v["model"]} model, ×{v["magnification"]:.0f}'
            f'<div style="height:10px;background:linear-gradient(90deg,{stops});border-radius:2px;margin:3px 0"></div>'
            f'<div style="display:flex;justify-content:space-between">{ticks}</div>'
            f'<div style="color:#666">red: ≥ 95th percentile ({v["p95_mm"]:.3g} mm), max {v["max_mm"]:.3g} mm</div>'
            "</div>")

    # ------------------------------------------------------------------ selection
    def _clicked(self, event) -> None:
        self.select_by_ray(np.array(event.ray_origin), np.array(event.ray_direction))

    def select_by_ray(self, origin: Array, direction: Array) -> dict | None:
        """Select the pose nearest to a click ray: a reading of the error vectors if shown, else a ghost."""
        with self.lock:
            cands: list[tuple[str, Array, list[str]]] = []
            if self.errors and self.show["vectors"].value:
                cands.append(("reading", np.asarray(self.errors["world_mm"], dtype=float) / 1000.0,
                              list(self.errors["pose"])))
            if self.poses is not None and self.show["ghosts"].value:
                cands.append(("poseset", self.ghost_points, self.poses[0]))
            for source, pts, ids in cands:
                k = pick(pts, origin, direction)
                if k is not None:
                    return self.select(ids[k], source, k)
            return None

    def select(self, pose: str, source: str, index: int) -> dict:
        """Select a pose (by id): the robot goes there, it is highlighted, ``state()`` reports it."""
        with self.lock:
            if source == "reading" and self.errors:
                j = self.errors["pose"].index(pose)
                self.set_joints(dict(zip(self.errors["joints"], self.errors["q"][j], strict=True)))
                at = np.asarray(self.errors["world_mm"][index], dtype=float) / 1000.0
            elif self.poses is not None:
                self._set_q(self.poses[1][index])
                at = self.ghost_points[index]
            else:
                raise ValueError("nothing to select: no pose set or error vectors shown")
            self.selections += 1
            self.selected = {"pose": pose, "source": source, "index": int(index), "seq": self.selections}
            self.server.scene.add_icosphere("/selected", radius=0.03 * max(self.diagonal, 1.0), color=(255, 0, 255),
                                            opacity=0.3, position=tuple(at))
            self.server.scene.add_label("/selected/label", f"pose {pose}", position=(0.0, 0.0, 0.0))
            return dict(self.selected)

    def state(self) -> dict:
        """What the scene shows, for the page to poll (no side effects): robot, selected pose (with a counter that
        grows on every click), layers, error-vector scale and legend, camera framing."""
        with self.lock:
            return {"robot": self.robot.name,
                    "selected": dict(self.selected) if self.selected else None,
                    "layers": {k: bool(cb.value) for k, cb in self.show.items()},
                    "vectors": dict(self.vectors) if self.vectors else None,
                    "framing": {"lo": self.box[0].tolist(), "hi": self.box[1].tolist(),
                                "camera": self.camera[0].tolist(), "look_at": self.camera[1].tolist()}}

    def stop(self) -> None:
        self.server.stop()


def box_edges(lo: Array, hi: Array) -> Array:
    """The 12 edges (12, 2, 3) of an axis-aligned box."""
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return np.array([[c[i], c[j]] for i, j in pairs])


def _frame_x(a: Array) -> Array:
    """A rotation whose x axis is the unit vector ``a``."""
    return _frame_z(a)[:, [2, 0, 1]]


def _frame_z(a: Array) -> Array:
    """A rotation whose z axis is the unit vector ``a``."""
    a = np.asarray(a, dtype=float) / np.linalg.norm(a)
    t = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(t, a)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(a, x), a], axis=1)
