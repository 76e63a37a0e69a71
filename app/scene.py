"""The 3D scene (viser, its own port): the robot on its rail, the tracker, the working volume, pose-set ghosts,
live SMR readings and magnified error vectors, with joint sliders and an error-scale slider in viser's panel.

Frames: everything is drawn in the world frame [m]; ``T_world_link`` from the nominal chain.
"""

from __future__ import annotations

import threading
import xml.etree.ElementTree as ET

import numpy as np

from kinematics.gravity import nominal_chain
from kinematics.model import FlexibleModel
from kinematics.robot import Robot
from kinematics.transforms import rot_to_wxyz, rot_xyz


def _box_visuals(robot: Robot) -> dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """Box visuals per URDF link: (size, origin xyz, rotation) in the link frame."""
    out: dict[str, list] = {}
    try:
        root = ET.parse(robot.urdf_path).getroot()
    except (OSError, ET.ParseError):
        return out
    for link in root.iter("link"):
        for vis in link.iter("visual"):
            box = vis.find("geometry/box")
            if box is None:
                continue
            org = vis.find("origin")
            xyz = np.array([float(v) for v in ((org.get("xyz") if org is not None else None) or "0 0 0").split()])
            rpy = np.array([float(v) for v in ((org.get("rpy") if org is not None else None) or "0 0 0").split()])
            size = np.array([float(v) for v in (box.get("size") or "0.1 0.1 0.1").split()])
            out.setdefault(link.get("name", ""), []).append((size, xyz, rot_xyz(rpy[::-1]) if rpy.any() else np.eye(3)))
    return out


class Scene:
    """The viser server and what it shows."""

    def __init__(self, robot: Robot, cell, port: int = 8080, host: str = "127.0.0.1"):
        import viser

        self.cell = cell
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.lock = threading.RLock()
        self.errors: dict | None = None
        self.handles: list = []
        self.folder: object | None = None
        s = self.server.scene
        s.set_up_direction("+z")
        s.add_grid("/floor", width=12.0, height=12.0, position=(2.0, 1.5, 0.0))
        gui = self.server.gui
        gui.configure_theme(control_width="small", control_layout="collapsible")
        with gui.add_folder("Error vectors"):
            self.mag = gui.add_slider("magnification", 10.0, 10000.0, 10.0, 2000.0)
            self.mag.on_update(lambda _e: self._draw_errors())
            self.which = gui.add_dropdown("model", ("calibrated", "nominal"), initial_value="calibrated")
            self.which.on_update(lambda _e: self._draw_errors())
        self.robot = robot
        self._build(robot)

        @self.server.on_client_connect
        def _(client) -> None:  # a view of the whole cell: rail, robot, volume and tracker
            client.camera.position = (3.8, -3.2, 3.4)
            client.camera.look_at = (2.0, 1.6, 1.2)

    def set_robot(self, robot: Robot) -> None:
        """Show another robot (its own rail, tracker, sliders); nothing happens for the one shown."""
        with self.lock:
            if robot.name == self.robot.name:
                return
            for h in self.handles:
                h.remove()
            self.handles = []
            if self.folder is not None:
                self.folder.remove()  # type: ignore[attr-defined]
            for node in ("/robot", "/poses", "/volume", "/errors", "/live"):
                try:
                    self.server.scene.remove_by_name(node)
                except Exception:  # noqa: BLE001 - the node may not exist
                    pass
            self.errors = None
            self.robot = robot
            self._build(robot)

    def _build(self, robot: Robot) -> None:
        s = self.server.scene
        self.q = np.zeros(robot.dof)
        if "q1" in robot.joint_names:
            self.q[robot.joint_names.index("q1")] = np.pi / 2
        if robot.joints[0].kind == "prismatic" and robot.joints[0].axis[0] == 1.0:
            self.q[0] = min(2.0, robot.joints[0].upper)
        self.boxes = _box_visuals(robot)
        self.link_names = self._link_names()
        if robot.joints[0].kind == "prismatic" and robot.joints[0].axis[0] == 1.0:
            j = robot.joints[0]
            length = j.upper - j.lower
            self.handles.append(s.add_box("/rail", color=(90, 90, 100), dimensions=(length + 1.0, 0.8, 0.15),
                                          position=(j.lower + length / 2, 0.0, 0.075)))
        T = robot.T_world_tracker
        self.handles.append(s.add_frame("/tracker", axes_length=0.3, axes_radius=0.02,
                                        wxyz=tuple(rot_to_wxyz(T[:3, :3])), position=tuple(T[:3, 3])))
        self.handles.append(s.add_label("/tracker/label", "laser tracker", position=(0.0, 0.0, 0.35)))
        self.handles.append(s.add_box("/tracker/body", color=(30, 30, 30), dimensions=(0.25, 0.25, 0.35),
                                      position=(0, 0, -0.2)))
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
        self.draw_robot()

    def _link_names(self) -> list[str]:
        import pinocchio as pin

        m = pin.buildModelFromUrdf(self.robot.urdf_path)
        names = []
        for jn in self.robot.joint_names:
            jid = m.getJointId(jn)
            child = [f.name for f in m.frames if f.parentJoint == jid and f.type == pin.FrameType.BODY]
            names.append(child[0] if child else jn)
        return names

    def _slider(self, k: int, value: float) -> None:
        self.q[k] = value
        self.draw_robot()

    def set_joints(self, joints: dict[str, float]) -> None:
        for name, v in joints.items():
            if name in self.robot.joint_names:
                k = self.robot.joint_names.index(name)
                self.q[k] = v / self.robot.joints[k].file_scale
                self.sliders[k].value = v  # type: ignore[misc]
        self.draw_robot()

    def draw_robot(self) -> None:
        with self.lock:
            s = self.server.scene
            ch = nominal_chain(self.robot, self.q[None])
            R, p = ch.R[0], ch.p[0]
            pts = np.vstack([self.robot.T_world_base[:3, 3][None], p])
            s.add_line_segments("/robot/skeleton", np.stack([pts[:-1], pts[1:]], axis=1),
                                colors=(255, 140, 0), thickness=0.03)
            for k, link in enumerate(self.link_names):
                for b, (size, xyz, Rv) in enumerate(self.boxes.get(link, [])):
                    s.add_box(f"/robot/{link}/{b}", color=(240, 120, 20), dimensions=tuple(size), opacity=0.8,
                              wxyz=tuple(rot_to_wxyz(R[k] @ Rv)), position=tuple(R[k] @ xyz + p[k]))
            pred = FlexibleModel(self.robot, []).predict(self.q[None], frame="world")
            for m, name in enumerate(pred.names):
                color = (220, 20, 60) if name != "TCP" else (30, 144, 255)
                s.add_icosphere(f"/robot/targets/{name}", radius=0.03, color=color, position=tuple(pred.points[0, m]))
            T_f = R[-1]
            s.add_box("/robot/effector", color=(120, 120, 120), dimensions=(0.45, 0.32, 0.32), opacity=0.7,
                      wxyz=tuple(rot_to_wxyz(T_f)), position=tuple(T_f @ np.array([0.2, 0, 0]) + p[-1]))

    def show_poseset(self, q: np.ndarray, volume_mm: list[float] | None) -> None:
        with self.lock:
            s = self.server.scene
            pred = FlexibleModel(self.robot, []).predict(q, frame="world")
            s.add_point_cloud("/poses/tcp", pred.points[:, -1], colors=(30, 144, 255), point_size=0.025,
                              point_shape="circle")
            smr = pred.points[:, :-1].reshape(-1, 3)
            s.add_point_cloud("/poses/smr", smr, colors=(220, 20, 60), point_size=0.012, point_shape="circle")
            if volume_mm:
                v = np.array(volume_mm, dtype=float) / 1000.0
                lo, hi = np.minimum(v[:3], v[3:]), np.maximum(v[:3], v[3:])
                s.add_box("/volume", color=(0, 160, 0), dimensions=tuple(hi - lo), wireframe=True,
                          position=tuple((lo + hi) / 2))
        if len(q):
            self.q = q[0].copy()
            for k, sl in enumerate(self.sliders):
                sl.value = float(q[0, k] * self.robot.joints[k].file_scale)  # type: ignore[misc]
            self.draw_robot()

    def show_live(self, points_mm: list[list[float]]) -> None:
        """Live SMR readings (tracker frame) shown in the world through the cell's tracker placement."""
        if not points_mm:
            return
        T = self.robot.T_world_tracker
        p = np.asarray(points_mm, dtype=float) / 1000.0 @ T[:3, :3].T + T[:3, 3]
        with self.lock:
            self.server.scene.add_point_cloud("/live", p, colors=(255, 215, 0), point_size=0.015,
                                              point_shape="circle")

    def show_errors(self, residuals: dict, pose: str | None = None) -> None:
        """Error vectors of every reading, or of one pose (the robot is then put in that pose)."""
        self.errors = residuals
        self.error_pose = pose
        if pose is not None:
            k = residuals["pose"].index(pose)
            self.set_joints(dict(zip(residuals["joints"], residuals["q"][k], strict=True)))
        self._draw_errors()

    def _draw_errors(self) -> None:
        if not self.errors:
            return
        key = "calibrated_mm" if self.which.value == "calibrated" else "nominal_mm"
        pose = getattr(self, "error_pose", None)
        sel = np.array([pose is None or p == pose for p in self.errors["pose"]])
        p = np.asarray(self.errors["world_mm"], dtype=float)[sel] / 1000.0
        e = np.asarray(self.errors[key], dtype=float)[sel] / 1000.0
        size = np.linalg.norm(e, axis=1)
        top = max(float(np.percentile(size, 95)), 1e-9)
        t = np.clip(size / top, 0, 1)[:, None]
        colors = (np.array([0, 180, 0]) * (1 - t) + np.array([220, 0, 0]) * t).astype(np.uint8)
        seg = np.stack([p, p - e * float(self.mag.value)], axis=1)
        with self.lock:
            self.server.scene.add_line_segments("/errors", seg, colors=np.repeat(colors[:, None], 2, axis=1),
                                                thickness=0.01)
            self.server.scene.add_point_cloud("/errors/at", p, colors=colors, point_size=0.012, point_shape="circle")

    def stop(self) -> None:
        self.server.stop()
