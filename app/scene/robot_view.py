"""The robot drawn: every URDF link's shapes placed by pinocchio's kinematics of the whole tree, the rail, floor
and tracker, the tool (targets, TCP, effector), the skeleton line, and a slider per joint."""

from __future__ import annotations

import numpy as np

from kinematics.gravity import nominal_chain
from kinematics.robot import Robot
from kinematics.transforms import Array, rot_to_wxyz

from .framing import camera_for_box, frame_x, frame_z, framing_box, home_pose
from .layers import Layers
from .shapes import link_geometry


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


class RobotView(Layers):
    """The robot, its cell and its joint sliders."""

    def _build(self, robot: Robot) -> None:
        s = self.target.scene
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
                                          wxyz=tuple(rot_to_wxyz(frame_x(a))),
                                          position=(mid[0], mid[1], mid[2] + 0.075)))
        size = max(self.diagonal, 0.5)
        lo, hi = self.box
        c = 0.5 * (lo + hi)
        self.handles.append(s.add_grid("/floor", width=float(hi[0] - lo[0]) + 2.0, height=float(hi[1] - lo[1]) + 2.0,
                                       cell_size=0.25 if size < 4 else 0.5, position=(c[0], c[1], 0.0)))
        T = robot.T_world_tracker
        # the tracker where the cell (and its simulation) places it; a cell that does not know it (the UR10's,
        # TIAGo's: calibrations fit it from the data) says so on its label (it was not drawn at all)
        self.handles.append(s.add_frame("/tracker", axes_length=0.3, axes_radius=0.02,
                                        wxyz=tuple(rot_to_wxyz(T[:3, :3])), position=tuple(T[:3, 3])))
        s.add_label("/tracker/label", "laser tracker" if robot.tracker_known else
                    "laser tracker (placement not known: a calibration fits it)",
                    position=(0.0, 0.0, 0.35))  # removed with /tracker
        s.add_box("/tracker/body", color=(30, 30, 30), dimensions=(0.25, 0.25, 0.35), position=(0, 0, -0.2))
        gui = self.target.gui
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
        if self.target is self.server:  # the server-wide scene: every client's camera and a new one's
            for client in self.server.get_clients().values():
                client.camera.position, client.camera.look_at = self.camera
            self.server.initial_camera.position, self.server.initial_camera.look_at = self.camera
        else:  # one client's scene: its camera only
            self.target.camera.position, self.target.camera.look_at = self.camera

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
        s = self.target.scene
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
                           wxyz=tuple(rot_to_wxyz(frame_z(tcp / length))), position=tuple(tcp / 2))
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
