"""The server's settings and the things every request shares (store, jobs, robots, cells, scene).

``Cockpit`` is built once by ``create_app`` and reached by the routes through the ``Annotated`` dependencies of
``app/routes/deps.py``; nothing here runs at import time.
"""

from __future__ import annotations

import ipaddress
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from kinematics.errors import CockpitError
from kinematics.robot import Robot

from .cells import DEFAULT, CellAdapter, cell_factory, parse_cell_spec
from .errors import Conflict
from .robots import RobotRegistry
from .services import Jobs
from .store import Store

if TYPE_CHECKING:
    from .scene import Scene

MAX_UPLOAD = 32 * 1024 * 1024


def _default_data_dir() -> Path:
    return Path(os.environ.get("COCKPIT_DATA_DIR", Path.home() / ".local/share/cockpit"))


@dataclass
class Settings:
    data_dir: Path = field(default_factory=_default_data_dir)
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = None
    headless: bool = False
    viser_port: int = 8080
    max_upload: int = MAX_UPLOAD
    workers: int = 2
    cell_seed: int = 7
    """The simulated cell's seed (``--cell simulated`` without one)."""
    cell: str = DEFAULT
    """The cell driver and its config, ``NAME[:CONFIG]`` (``file-exchange:cell.toml``; ``cockpit serve --cell``):
    an entry point of the group ``cockpit.cells`` (app/cells/)."""
    allowed_hosts: tuple[str, ...] = ()
    """Further names the server answers to (Host header), besides loopback and ``host``; with a wildcard ``host``
    (0.0.0.0) and none given, any name (the token is the guard)."""


def is_loopback(host: str) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_binding(settings: Settings) -> None:
    """Refuse to serve anything but loopback without a token (the one place this rule lives)."""
    if not is_loopback(settings.host) and not settings.token:
        raise CockpitError(f"binding {settings.host} needs a token (--token or COCKPIT_TOKEN): every API call is "
                           "then checked against it")


class Cockpit:
    """What the routes share: settings, store, job pool, robot registry, the cells and the 3D scene."""

    def __init__(self, settings: Settings):
        check_binding(settings)
        self.settings = settings
        self.store = Store(settings.data_dir)
        self.jobs = Jobs(self.store, settings.workers)
        self.registry = RobotRegistry(self.store, isolated=True)  # added robots built in a limited process
        self.default_robot = self.registry.get("kr360-rail")
        self.cell_kind, self._cell_config = parse_cell_spec(settings.cell)
        if self.cell_kind == DEFAULT and self._cell_config is None:
            self._cell_config = str(settings.cell_seed)
        self._make_cell = cell_factory(self.cell_kind)
        self._cells: dict[str, CellAdapter] = {}
        if self.cell_kind != DEFAULT:  # a driver's config is checked at start, not at the first measurement
            self.cell_for(self.default_robot.name)
        self.scene: Scene | None = None
        self.scene_secret = secrets.token_urlsafe(32)
        """Per start: viser's port answers only requests that carry it, which only the /scene/ relay adds."""
        if not settings.headless:
            from .scene import Scene
            from .scene_proxy import viser_guarded

            with viser_guarded(self.scene_secret):
                self.scene = Scene(self.default_robot, settings.viser_port, "127.0.0.1")

    def cell_for(self, name: str) -> CellAdapter:
        """The cell of a robot (the ``--cell`` driver's, made on first use, kept for the server's life)."""
        if name not in self._cells:
            self._cells[name] = self._make_cell(self.registry.get(name), self._cell_config)
        return self._cells[name]

    def forget_robot(self, name: str) -> None:
        """Remove an added robot and its cell."""
        self.registry.remove(name)
        self._cells.pop(name, None)

    def need_scene(self) -> Scene:
        if self.scene is None:
            raise Conflict("the server is headless: no 3D scene")
        return self.scene

    def robot(self, name: str) -> Robot:
        return self.registry.get(name)

    def close(self) -> None:
        from .workers import kill_studies

        self.jobs.shutdown()
        kill_studies()  # a study's process (and its dask cluster) does not outlive the server
        if self.scene is not None:
            self.scene.stop()
        self.store.close()
