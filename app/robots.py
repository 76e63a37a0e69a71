"""Robots the cockpit knows: the built-in ones and those uploaded as a URDF + cell file (kept in the store).

An uploaded robot is written to ``<data dir>/robots/<name>/`` under names the server chooses (the URDF's
file name from the cell, reduced to a plain base name), then loaded like any cell file.
"""

from __future__ import annotations

import hashlib
import logging
import re
import shutil
import threading
from pathlib import Path

from kinematics.cell_file import read_toml
from kinematics.errors import RobotError
from kinematics.robot import BUILTIN, ERD_PREFIX, Robot, load_robot, load_robot_text

from .errors import Conflict, NotFound
from .store import Store

log = logging.getLogger("cockpit.robots")

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class RobotRegistry:
    """``isolated``: added robots are built in a process of their own with a memory limit
    (:func:`app.workers.build_robot`; the server's registry), else here (a job's process)."""

    def __init__(self, store: Store, isolated: bool = False):
        self.store = store
        self.dir = store.dir / "robots"
        self.lock = threading.Lock()
        self.isolated = isolated
        self._built: dict[str, tuple[str, Robot]] = {}  # name → (content hash, robot): each built once

    def names(self) -> list[str]:
        return list(BUILTIN) + [r["name"] for r in self.store.robots()]

    def loadable(self) -> list[Robot]:
        """Every robot that loads; one stored before today's limits that no longer does is left out with one log
        line (``DELETE /api/robots/{name}`` removes it)."""
        out = []
        for n in self.names():
            try:
                out.append(self.get(n))
            except RobotError as exc:
                log.warning("robot %s is not listed: %s", n, exc)
        return out

    def get(self, name: str) -> Robot:
        if name in BUILTIN:
            return load_robot(name)
        row = self.store.robot(name)
        if row is None:
            raise NotFound(f"unknown robot {name!r}: the cockpit knows {', '.join(self.names())}")
        path = self._materialize(row["name"], row["cell"], row["urdf"], row["urdf_name"])
        with self.lock:
            hit = self._built.get(name)
        if hit is not None and hit[0] == path.parent.name:
            return hit[1]
        robot = self._load(row["cell"], None, path.name, path.parent)  # messages name no server path
        with self.lock:
            self._built[name] = (path.parent.name, robot)
        return robot

    def _load(self, cell: str, urdf: str | None, cell_name: str, base_dir: Path | None = None) -> Robot:
        if self.isolated:
            from .workers import build_robot

            return build_robot(cell, urdf, cell_name, base_dir)
        return load_robot_text(cell, urdf, cell_name=cell_name, base_dir=base_dir)

    def remove(self, name: str) -> None:
        """Forget an added robot (its stored cell, URDF and files); what was measured or computed with it stays."""
        if name in BUILTIN:
            raise Conflict(f"{name!r} is a built-in robot: it cannot be removed")
        if not self.store.delete_robot(name):
            raise NotFound(f"unknown robot {name!r}: the cockpit knows {', '.join(self.names())}")
        with self.lock:
            self._built.pop(name, None)
            shutil.rmtree(self.dir / name, ignore_errors=True)

    def cell_file(self, name: str) -> str:
        """A robot as a workers can load it by itself: a built-in name as it is, an added robot's cell file (the
        server's own copy under its data directory; the request names the robot, never a path)."""
        if name in BUILTIN:
            return name
        row = self.store.robot(name)
        if row is None:
            raise NotFound(f"unknown robot {name!r}: the cockpit knows {', '.join(self.names())}")
        return str(self._materialize(row["name"], row["cell"], row["urdf"], row["urdf_name"]))

    def _materialize(self, name: str, cell: str, urdf: str | None, urdf_name: str | None) -> Path:
        """The stored texts as files under ``robots/<name>/<content hash>/`` (the URDF exports read the file): a
        re-uploaded robot gets a new place, so nothing can serve the old model, and a file is never rewritten
        while another thread reads it."""
        digest = hashlib.sha256(f"{cell}\0{urdf_name}\0{urdf}".encode()).hexdigest()[:16]
        d = self.dir / name / digest
        with self.lock:
            d.mkdir(parents=True, exist_ok=True)
            files = {"cell.toml": cell, **({urdf_name: urdf} if urdf is not None and urdf_name else {})}
            for fname, text in files.items():
                if not (d / fname).exists():
                    tmp = d / f".{fname}.tmp"
                    tmp.write_text(text, encoding="utf-8")
                    tmp.replace(d / fname)
            return d / "cell.toml"

    def add(self, cell_text: str, urdf_text: str | None, cell_filename: str = "cell.toml") -> Robot:
        """Validate and store a robot; the error names what is wrong."""
        cell = read_toml(cell_text, cell_filename)  # bounded before tomllib reads it (the schema: in _load)
        name = str(cell.get("name", ""))
        if not NAME.match(name):
            raise RobotError(f"{cell_filename}: 'name' must be 1–64 letters, digits, '_', '.' or '-', got {name!r}")
        if name in BUILTIN:
            raise RobotError(f"{cell_filename}: {name!r} is a built-in robot; give the cell another name")
        spec = str(cell.get("urdf", ""))
        urdf_name = None
        if spec.startswith(ERD_PREFIX):
            urdf_text = None
        else:
            urdf_name = spec
            if not NAME.match(spec) or spec != Path(spec).name:
                raise RobotError(f"{cell_filename}: 'urdf' must be a plain file name (the uploaded URDF) or "
                                 f"'{ERD_PREFIX}…', got {spec!r}")
            if urdf_text is None:
                raise RobotError(f"{cell_filename}: names the URDF {urdf_name!r}: upload it with the cell file")
        # Load it from the texts first (no file written): nothing is stored unless it loads.
        self._load(cell_text, urdf_text if urdf_name else None, cell_filename)
        self.store.add_robot(name, cell_text, urdf_text, urdf_name)
        return self.get(name)
