"""The file-exchange cell: the cockpit and the cell talk through two files in one folder (no vendor SDK).

For each pose the cockpit writes the pose file (JSON, whole: a temporary file and a rename)::

    {"sequence": 3, "pose": "7", "robot": "kr360-rail", "joints": {"e1": 1250.0, "q1": 12.5, …},
     "units": {"e1": "mm", "q1": "deg", …}}

and waits for the export file: whatever runs the robot drives to the pose, and the tracker software, on its
trigger, writes the export of that pose's readings there (a pose with no reading: its header or a blank line,
never 0 bytes). When the export exists and its size has not changed over two polls, the cockpit reads it with the
cell's tracker mapping (:mod:`kinematics.tracker_import`: every row is this pose's), moves it to
``read/NNNN-<export name>`` (the raw exports are kept, numbered by sequence) and removes the pose file. A stale
export found before a pose is written is moved to ``read/NNNN-stale-<name>``. The wait checks the cancel flag at
every poll; a cancel removes the pose file (nothing left to drive to).

The cell's TOML (``cockpit serve --cell file-exchange:CELL.toml``; relative paths are relative to it)::

    exchange_dir = "exchange"   # the folder both sides see
    mapping = "at960.toml"      # the tracker mapping of the exports
    timeout_s = 600             # the longest wait for one pose's export [s]
    poll_s = 0.2                # how often the folder is looked at [s]
    pose_file = "pose.json"     # the file names in exchange_dir (names, not paths)
    export_file = "export.txt"
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from kinematics.cell_file import _schema_message, read_toml
from kinematics.errors import CockpitError, DataFileError
from kinematics.measurements import atomic_write
from kinematics.robot import Robot
from kinematics.solver import Cancelled
from kinematics.tracker_import import export_rows, match_rows
from kinematics.tracker_mapping import Mapping, load_mapping

from . import Reading

log = logging.getLogger("cockpit.cells")


class CellConfigError(CockpitError):
    """A file-exchange cell's TOML that cannot be used; the message names the file and the key."""


class FileExchangeConfig(BaseModel):
    """The cell's TOML (module docstring)."""

    model_config = ConfigDict(strict=True, extra="forbid")
    exchange_dir: str
    mapping: str
    timeout_s: Annotated[float, Field(allow_inf_nan=False, gt=0, le=86_400)] = 600.0
    poll_s: Annotated[float, Field(allow_inf_nan=False, ge=0.01, le=10)] = 0.2
    pose_file: str = "pose.json"
    export_file: str = "export.txt"

    @field_validator("pose_file", "export_file")
    @classmethod
    def _name(cls, v: str) -> str:
        if not v or Path(v).name != v or v in (".", ".."):
            raise ValueError(f"a file name in exchange_dir, not a path, got {v!r}")
        return v


def load_config(path: str | Path) -> tuple[FileExchangeConfig, Path, Mapping]:
    """The cell's TOML checked: (config, the exchange folder, the tracker mapping)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CellConfigError(f"{path}: the file-exchange cell's TOML cannot be read "
                              f"({getattr(exc, 'strerror', None) or exc})") from None
    raw = read_toml(text, str(path), "file-exchange cell file", CellConfigError)
    try:
        cfg = FileExchangeConfig.model_validate(raw)
    except ValidationError as exc:
        raise CellConfigError(_schema_message(exc, str(path))) from None
    folder = (path.parent / cfg.exchange_dir).resolve()
    if not folder.is_dir():
        raise CellConfigError(f"{path}: exchange_dir: {folder} is not a folder")
    if cfg.pose_file == cfg.export_file:
        raise CellConfigError(f"{path}: pose_file and export_file are both {cfg.pose_file!r}")
    return cfg, folder, load_mapping(path.parent / cfg.mapping)


class FileExchangeCell:
    """A cell driven through an exchange folder: the pose out, the tracker's export in (module docstring)."""

    def __init__(self, robot: Robot, config: str | Path):
        self.robot = robot
        self.config_path = Path(config)
        self.cfg, self.folder, mapping = load_config(config)
        # every row of a pose's export is that pose's: matched by order (or by the pose column), the export's own
        # clock kept (its first reading is the cell's zero)
        self.mapping = mapping.model_copy(update={"match": "id" if mapping.match == "id" else "order",
                                                  "time_offset_s": 0.0})
        self.mapping._where = mapping.where
        self.description = f"file-exchange cell ({self.folder}, mapping {Path(mapping.where).name})"
        self.sequence = 0
        self.t0: float | None = None
        self.read_dir = self.folder / "read"
        self.lock = threading.Lock()

    @property
    def pose_path(self) -> Path:
        return self.folder / self.cfg.pose_file

    @property
    def export_path(self) -> Path:
        return self.folder / self.cfg.export_file

    def _keep(self, tag: str = "") -> None:
        """Move the export to ``read/`` under the pose's sequence number."""
        self.read_dir.mkdir(exist_ok=True)
        self.export_path.replace(self.read_dir / f"{self.sequence:04d}-{tag}{self.cfg.export_file}")

    def pose_document(self, q: np.ndarray, pose_id: str) -> dict:
        """What the pose file holds: the sequence number, the pose id, the joints in file units (deg, mm)."""
        q_file = self.robot.to_file(np.asarray(q, dtype=float)[None])[0]
        return {"sequence": self.sequence, "pose": pose_id, "robot": self.robot.name,
                "joints": {j.name: round(float(v), 6) for j, v in zip(self.robot.joints, q_file, strict=True)},
                "units": {j.name: j.unit for j in self.robot.joints}}

    def measure(self, q: np.ndarray, pose_id: str, should_stop: Callable[[], bool]) -> list[Reading]:
        while not self.lock.acquire(timeout=self.cfg.poll_s):  # one pose at a time in the folder (two jobs: turns)
            if should_stop():
                raise Cancelled("cancelled")
        try:
            return self._measure(q, pose_id, should_stop)
        finally:
            self.lock.release()

    def _measure(self, q: np.ndarray, pose_id: str, should_stop: Callable[[], bool]) -> list[Reading]:
        self.sequence += 1
        if self.export_path.exists():
            log.warning("%s: a stale export before pose %s: kept as read/%04d-stale-%s", self.export_path, pose_id,
                        self.sequence, self.cfg.export_file)
            self._keep("stale-")
        atomic_write(self.pose_path, json.dumps(self.pose_document(q, pose_id), indent=1) + "\n")
        try:
            self._wait(pose_id, should_stop)
        except BaseException:
            self.pose_path.unlink(missing_ok=True)
            raise
        try:
            return self._read(q, pose_id)
        finally:
            self._keep()
            self.pose_path.unlink(missing_ok=True)

    def _wait(self, pose_id: str, should_stop: Callable[[], bool]) -> None:
        """Until the export exists and its size held over two polls; :class:`Cancelled` at a cancel."""
        t_end = time.monotonic() + self.cfg.timeout_s
        last = -1
        while True:
            if should_stop():
                raise Cancelled("cancelled")
            try:
                size = self.export_path.stat().st_size
            except FileNotFoundError:
                size = -1
            if size > 0 and size == last:
                return
            last = size
            if time.monotonic() > t_end:
                raise CockpitError(f"file-exchange cell: no export {self.export_path} within {self.cfg.timeout_s:g} s "
                                   f"of pose {pose_id} (sequence {self.sequence}): is the tracker software exporting "
                                   f"there? ({self.config_path}: timeout_s)")
            time.sleep(self.cfg.poll_s)

    def _read(self, q: np.ndarray, pose_id: str) -> list[Reading]:
        where = f"{self.export_path} (pose {pose_id}, sequence {self.sequence})"
        try:
            rows = export_rows(self.export_path, self.mapping)
        except DataFileError as exc:
            if exc.problem.startswith("no rows to read"):
                return []  # no target seen in this pose
            raise
        if self.mapping.header and len(rows) == 1:
            return []
        readings, bad = match_rows(rows, self.robot, [pose_id], np.atleast_2d(q), self.mapping, where)
        for b in bad:
            log.warning("file-exchange cell: unmatched: %s", b)
        now = time.monotonic()
        if self.t0 is None:
            self.t0 = readings[0].time_s if readings and readings[0].time_s is not None else now
        out: list[Reading] = []
        for r in readings:
            t = (r.time_s - self.t0) if r.time_s is not None else now - self.t0
            out.append((r.target, np.array(r.xyz_mm) / 1000.0, float(t), r.temp_c))
        return out


def make(robot: Robot, config: str | None) -> FileExchangeCell:
    """The entry point ``file-exchange``: ``config`` is the cell's TOML (``--cell file-exchange:CELL.toml``)."""
    if not config:
        raise CellConfigError("--cell file-exchange needs its TOML: --cell file-exchange:CELL.toml")
    return FileExchangeCell(robot, config)
