"""The cells the cockpit measures on: the :class:`CellAdapter` a driver implements, and the drivers installed.

A driver is a plugin: a factory ``make(robot, config) -> CellAdapter`` registered under the entry point group
``cockpit.cells`` of its package (``pyproject.toml``)::

    [project.entry-points."cockpit.cells"]
    my-cell = "my_package.cell:make"

and chosen at ``cockpit serve --cell my-cell:CONFIG`` (``CONFIG``, the text after the first colon, is the
driver's: a path to its TOML, a seed …; the operator gives it, never a request). The cockpit's own drivers are
registered the same way: ``simulated`` (:mod:`app.cells.simulated`, the default) and ``file-exchange``
(:mod:`app.cells.file_exchange`). This module imports neither FastAPI nor the server: a driver's package imports
it alone.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import EntryPoint, entry_points
from typing import Protocol

import numpy as np

from kinematics.errors import CockpitError
from kinematics.robot import Robot

GROUP = "cockpit.cells"
DEFAULT = "simulated"

Reading = tuple[str, np.ndarray, float, float | None]
"""One target read in one pose: (target name, x y z (3,) [m] in the tracker frame, time [s] on the cell's clock,
temperature [°C] or None)."""


class CellAdapter(Protocol):
    """A robot cell the cockpit can measure poses on: a simulator, or a controller and a tracker."""

    robot: Robot
    description: str
    """What the cell is, for the page and the measured file's header ("simulated cell", "file-exchange cell …")."""

    def measure(self, q: np.ndarray, pose_id: str, should_stop: Callable[[], bool]) -> list[Reading]:
        """Drive to ``q`` (dof,) [rad, m] (pose ``pose_id`` of the set) and read every visible target.

        Blocks until the readings are in; a driver that waits checks ``should_stop()`` at least every second and
        raises :class:`kinematics.solver.Cancelled` when it is true (the measure job is then cancelled). Bad
        readings raise a :class:`kinematics.errors.CockpitError` whose message the job shows."""
        ...


CellFactory = Callable[[Robot, "str | None"], CellAdapter]
"""``make(robot, config)``: the cell of ``robot`` (one per robot, kept for the server's life)."""


def installed() -> dict[str, EntryPoint]:
    """The drivers installed: entry point name → entry point (group :data:`GROUP`)."""
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def parse_cell_spec(spec: str) -> tuple[str, str | None]:
    """``NAME`` or ``NAME:CONFIG`` (``file-exchange:cell.toml``) → (name, config or None)."""
    name, colon, config = spec.partition(":")
    if not name.strip():
        raise CockpitError(f"--cell {spec!r}: give a driver's name (installed: {', '.join(sorted(installed()))})")
    return name.strip(), (config if colon else None)


def cell_factory(name: str) -> CellFactory:
    """The factory of the installed driver ``name``; an unknown name is refused listing the installed ones."""
    found = installed()
    if name not in found:
        raise CockpitError(f"no cell driver {name!r} is installed (entry point group {GROUP!r}: "
                           f"{', '.join(sorted(found)) or 'none'}); is its package installed?")
    try:
        factory = found[name].load()
    except (ImportError, AttributeError) as exc:
        raise CockpitError(f"the cell driver {name!r} ({found[name].value}) does not load: {exc}") from None
    if not callable(factory):
        raise CockpitError(f"the cell driver {name!r} ({found[name].value}) is not a factory make(robot, config)")
    return factory
