"""``Scene``: the viser server (its own port) and what it shows, put together from its parts: layers, the robot,
readings and error vectors, selection, the panel.

Each browser tab has its own scene (issue 22 #4): a ``SceneView`` drawn into its viser client's ``client.scene``
and ``client.gui`` (seen by that tab only), built when the client connects naming its tab (``clients``) and freed
when it disconnects. The server-wide scene keeps what every tab shares: the up direction and the light. A request
that names no tab reaches the server-wide view (``Scene.shared()``, every attribute of ``Scene`` it does not have
itself): drawn into the server's scene, seen by every client, as before per-tab scenes; it is built on its first
use, so a server whose every request names its tab draws nothing for all."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

from kinematics.robot import Robot

from .clients import CONNECTING_TAB, WAIT_S, TabScene, tab_id
from .panel import Panel


class SceneView(Panel):
    """What one scene shows, drawn into ``target``: the server (every client) or one client (one tab)."""

    def __init__(self, server, target, robot: Robot):
        self.server = server
        self.target = target
        self.lock = threading.RLock()
        self.errors = None
        self.error_pose = None
        self.poses = None
        self.selected = None
        self.selections = 0
        self.vectors = None
        self.envelope = None
        self.sigma_shown = None
        self.handles = []
        self.layer_handles = {"ghosts": [], "vectors": [], "volume": []}
        self.folder = None
        self._build_panel()
        self.robot = robot
        self._build(robot)
        target.scene.on_click()(self._clicked)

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
                    self.target.scene.remove_by_name(node)
                except Exception:  # noqa: BLE001 - the node may not exist
                    pass
            self.errors, self.error_pose, self.poses, self.selected, self.vectors = None, None, None, None, None
            self.envelope, self.sigma_shown = None, None
            self.robot = robot
            self._build(robot)
            self._update_legend()


class Scene:
    """The viser server, the server-wide view (on first use) and one view per connected browser tab."""

    def __init__(self, robot: Robot, port: int = 8080, host: str = "127.0.0.1"):
        import viser

        self._shared: SceneView | None = None
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.lock = threading.RLock()
        self.robot0 = robot
        """The robot a new view shows first."""
        self.tabs: dict[str, TabScene] = {}
        s = self.server.scene
        s.set_up_direction("+z")
        s.add_light_hemisphere("/light/sky", intensity=1.2)
        self.server.on_client_connect(self._connected)
        self.server.on_client_disconnect(self._disconnected)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name == "_shared":
            raise AttributeError(name)
        return getattr(self.shared(), name)

    def shared(self) -> SceneView:
        """The server-wide view (every client sees it), built on first use with the first robot."""
        with self.lock:
            if self._shared is None:
                self._shared = SceneView(self.server, self.server, self.robot0)
            return self._shared

    def view(self, client: str | None) -> SceneView:
        """The view of the tab ``client`` (waiting up to ``WAIT_S`` while it is built), or the server-wide one for
        none; a tab with no viser client connected → ``LookupError`` saying so."""
        if client is None:
            return self.shared()
        with self.lock:
            tab = self.tabs.get(client)
        if tab is None or not tab.ready.wait(WAIT_S) or tab.view is None:
            why = tab.error if tab is not None and tab.error else "its 3D scene is not connected (yet)"
            raise LookupError(f"client {client}: {why}")
        return tab.view

    def views(self) -> list[SceneView]:
        """Every view built: the tabs' and the server-wide one."""
        with self.lock:
            out = [t.view for t in self.tabs.values() if t.view is not None]
            return out + ([self._shared] if self._shared is not None else [])

    def poseset_made(self, robot: Robot, q, volume_mm: list[float] | None, ids: list[str] | None = None) -> None:
        """A pose set just made: the server-wide view shows it if it is open (a tab asks for it in its own scene
        with ``/api/scene/focus``)."""
        if self._shared is not None:
            self._shared.set_robot(robot)
            self._shared.show_poseset(q, volume_mm, ids)

    def show_live(self, points_mm: list[list[float]]) -> None:
        """A running measurement's readings in every view (a measurement belongs to no tab)."""
        for v in self.views():
            v.show_live(points_mm)

    async def _connected(self, client) -> None:
        """A viser client connected: one naming its tab (``CONNECTING_TAB``, set while viser's handler runs for its
        websocket) gets a view of its own, built in a worker thread; any other is framed on the server-wide view."""
        tab = tab_id(CONNECTING_TAB.get())
        if tab is None:
            if self._shared is not None:
                client.camera.position, client.camera.look_at = self._shared.camera
            return
        entry = TabScene(client.client_id)
        with self.lock:
            self.tabs[tab] = entry
        asyncio.get_running_loop().run_in_executor(None, self._open, entry, client)

    def _open(self, entry: TabScene, client) -> None:
        try:
            entry.view = SceneView(self.server, client, self.robot0)
        except Exception as exc:  # noqa: BLE001 - a client gone while its scene was drawn
            entry.error = f"its 3D scene could not be drawn ({exc})"
        finally:
            entry.ready.set()

    def _disconnected(self, client) -> None:
        """A client went away (a reload, a closed tab): its tab's view and state are dropped."""
        with self.lock:
            for tab in [t for t, e in self.tabs.items() if e.client_id == client.client_id]:
                del self.tabs[tab]

    def stop(self) -> None:
        self.server.stop()
