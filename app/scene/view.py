"""``Scene``: the viser server (its own port) and what it shows, put together from its parts: layers, the robot,
readings and error vectors, selection, the panel."""

from __future__ import annotations

import threading

from kinematics.robot import Robot

from .panel import Panel


class Scene(Panel):
    """The viser server and what it shows."""

    def __init__(self, robot: Robot, port: int = 8080, host: str = "127.0.0.1"):
        import viser

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.lock = threading.RLock()
        self.errors = None
        self.error_pose = None
        self.poses = None
        self.selected = None
        self.selections = 0
        self.vectors = None
        self.envelope = None
        self.handles = []
        self.layer_handles = {"ghosts": [], "vectors": [], "volume": []}
        self.folder = None
        s = self.server.scene
        s.set_up_direction("+z")
        s.add_light_hemisphere("/light/sky", intensity=1.2)
        self._build_panel()
        self.robot = robot
        self._build(robot)

        s.on_click()(self._clicked)

        @self.server.on_client_connect
        def _(client) -> None:
            with self.lock:
                client.camera.position, client.camera.look_at = self.camera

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
            self.envelope = None
            self.robot = robot
            self._build(robot)
            self._update_legend()

    def stop(self) -> None:
        self.server.stop()
