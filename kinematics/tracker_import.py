"""Tracker exports in: any text export of a laser tracker's software mapped to the measurement file.

A mapping (:mod:`kinematics.tracker_mapping`, one small TOML per tracker) says where target, x, y, z, time,
temperature and pose are in the export, how it is separated (``,`` ``;`` tab or spaces, a header or none), its
decimal mark and length unit. Each row then finds its pose in the pose set the robot ran:

- ``order``: rows in collection order, each pose's targets in the robot's order (S1, S2, S3): a target that is
  not after the one before it starts the next pose (a robot with one target: every row is the next pose). A pose
  whose last targets are missing, followed by one whose first targets are, reads as one pose: use ``id`` or
  ``time`` when readings may be missing.
- ``id``: a pose column holds the pose id (``7``, ``7r1``; ``007`` is pose ``7``).
- ``time``: time stamps against the program's timing: pose k is still from ``arrive_k`` to ``leave_k``::

      arrive_k = Σ_{i≤k} move_i + k · (settle + n_targets · read),   move_i = poses.move_time(q_{i-1}, q_i)
      read_k = arrive_k + settle,   leave_k = read_k + n_targets · read       (the robot starts at pose 1: move_0 = 2 s)

  (the schedule of :func:`kinematics.poses.collection_time` and of the simulator), or from a ``time_s`` column of
  the pose set (its readings' start: ``[time_s − settle, time_s + n_targets · read]``). A row belongs to the pose
  whose window, widened by ``time_tolerance_s``, holds its time on the program's clock (export time −
  ``time_offset_s``; by default the first reading is put at pose 1's first reading).

The result is the measurement file ``cockpit calibrate`` reads (written by
:func:`kinematics.measurements.format_measurements`, read back by ``read_measurements``): joint values from the
pose set, x, y, z [mm], ``time_s`` on the program's clock [s], ``temp_c`` per pose. Every row that does not match
is named with its line and why (not a number, an unknown target or pose, outside every pose's window, a second
reading of a pose's target); the file's own faults (not UTF-8, a header without a mapped column) stop the import
as a :class:`DataFileError`.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from .errors import DataFileError
from .measurements import (
    _NUMBER,
    LENGTH_RANGE_MM,
    MAX_ROWS,
    RANGES,
    Dataset,
    _open,
    format_measurements,
    read_measurements,
    text_lines,
)
from .poses import READ_S, SETTLE_S, move_time
from .robot import Robot
from .tracker_mapping import COLUMN_KEYS, Mapping
from .transforms import Array

PREVIEW_ROWS = 20


@dataclass
class Reading:
    """One matched row of the export."""

    line: int
    pose: int
    """Index into the pose set."""
    target: str
    xyz_mm: tuple[float, float, float]
    """In the tracker frame [mm]."""
    time_s: float | None
    """On the program's clock [s]."""
    temp_c: float | None


@dataclass
class Imported:
    """An export matched to a pose set: the dataset, its measurement-file text, and what did not match."""

    dataset: Dataset
    text: str
    """The measurement CSV (``cockpit calibrate`` reads it)."""
    readings: list[Reading]
    pose_ids: list[str]
    """The pose set's ids (``Reading.pose`` indexes them)."""
    unmatched: list[str]
    """``file:line: why`` of every row that matched no pose."""
    warnings: list[str] = field(default_factory=list)

    def preview(self, n: int = PREVIEW_ROWS) -> list[dict]:
        """The first ``n`` matched rows as the page and ``--preview`` show them (x, y, z [mm])."""
        return [{"line": r.line, "pose": self.pose_ids[r.pose], "target": r.target,
                 "x": round(r.xyz_mm[0], 4), "y": round(r.xyz_mm[1], 4), "z": round(r.xyz_mm[2], 4),
                 "time_s": None if r.time_s is None else round(r.time_s, 3),
                 "temp_c": None if r.temp_c is None else round(r.temp_c, 3)} for r in self.readings[:n]]


class _Skip(Exception):
    """A row that matches no pose; the message says why."""


# ------------------------------------------------------------------------------------------------ the export's lines
def _separator(first: str, mapping: Mapping) -> str | None:
    """The field separator: the mapping's, or for ``auto`` the first of tab, ``;``, ``,`` the first line has
    (``,`` only where the decimal mark is a point), else runs of spaces."""
    sep = mapping.separator
    if sep != "auto":
        return sep
    for c in ("\t", ";", ","):
        if c in first and not (c == "," and mapping.decimal == ","):
            return c
    return None


def _split(text: str, sep: str | None, path: str, line: int) -> list[str]:
    if sep is None:
        return text.split()
    if '"' not in text:
        return [c.strip() for c in text.split(sep)]
    try:
        return [c.strip() for c in next(csv.reader([text], delimiter=sep, strict=True))]
    except csv.Error as exc:
        raise DataFileError(path, line, f"not a valid row: {exc}") from None


def export_rows(path: str | Path, mapping: Mapping, text: str | None = None) -> list[tuple[int, list[str]]]:
    """(line number, cells) of every line the mapping reads: after ``skip_rows``, without blank and comment lines;
    the header (if any) first. What the measurement reader refuses stops the read (:class:`DataFileError`): a
    line ended by a CR alone, longer than its limit, not UTF-8 or with a NUL, more data rows than its limit."""
    spath = str(path)
    out: list[tuple[int, list[str]]] = []
    sep: str | None | bool = False  # not chosen yet
    with _open(path, text) as source:
        for n, line in text_lines(source, spath):
            if n <= mapping.skip_rows or not line.strip() or (mapping.comment and
                                                                line.lstrip().startswith(mapping.comment)):
                continue
            if "\x00" in line:
                raise DataFileError(spath, n, "the line contains a NUL character")
            if len(out) > MAX_ROWS:
                raise DataFileError(spath, n, f"more than {MAX_ROWS} data rows: the reader's limit")
            if sep is False:
                sep = _separator(line, mapping)
            out.append((n, _split(line, sep if isinstance(sep, str) else None, spath, n)))
    if not out:
        raise DataFileError(spath, None, "no rows to read" + (f" after the {mapping.skip_rows} skipped lines"
                                                              if mapping.skip_rows else ""))
    return out


def _column_index(mapping: Mapping, header: list[str] | None, spath: str, line: int) -> dict[str, int]:
    """Column key → 0-based index; a header name that is not in the header stops the import, naming both."""
    out: dict[str, int] = {}
    for key in COLUMN_KEYS:
        ref = getattr(mapping.columns, key)
        if ref is None:
            continue
        if isinstance(ref, int):
            out[key] = ref - 1
        elif header is not None and ref.strip() in header:
            out[key] = header.index(ref.strip())
        else:
            raise DataFileError(spath, line, f"no column {ref!r} (the mapping {mapping.where} gives it as "
                                f"columns.{key}); the header has: {', '.join(repr(h) for h in header or [])}")
    return out


# ------------------------------------------------------------------------------------------------ one row's values
def _number(text: str, decimal: str, what: str) -> float:
    t = text.strip()
    if decimal == ",":
        if "." in t:
            raise _Skip(f"{what} {text!r} has a '.' but the mapping's decimal mark is ','")
        t = t.replace(",", ".")
    if not _NUMBER.fullmatch(t):
        raise _Skip(f"{what} {text!r} is not a number")
    return float(t)


def _time(text: str, mapping: Mapping) -> float:
    if mapping.time_format == "seconds":
        return _number(text, mapping.decimal, "time")
    try:
        t = datetime.strptime(text.strip(), mapping.time_format)
    except ValueError:
        raise _Skip(f"time {text!r} does not fit time_format {mapping.time_format!r}") from None
    return (t if t.tzinfo else t.replace(tzinfo=UTC)).timestamp()


def _cell(cells: list[str], cols: dict[str, int], key: str) -> str:
    k = cols[key]
    if k >= len(cells):
        raise _Skip(f"{len(cells)} fields: no column {k + 1} ({key})")
    if not cells[k].strip():
        raise _Skip(f"column {k + 1} ({key}) is empty")
    return cells[k]


def _values(cells: list[str], cols: dict[str, int], mapping: Mapping, robot: Robot
            ) -> tuple[str, tuple[float, float, float], float | None, float | None, str | None]:
    """(target, x y z [mm], time [export clock], temp [°C], pose cell) of a row, or :class:`_Skip` saying why."""
    if "target" in cols:
        name = _cell(cells, cols, "target").strip()
        target = mapping.targets.get(name, name)
        if target not in robot.target_names:
            known = ", ".join(robot.target_names)
            raise _Skip(f"target {name!r} is not one of {robot.name}'s targets ({known})"
                        + ("" if name in mapping.targets else ": map it under [targets]"))
    else:
        target = robot.target_names[0]
    xyz = [_number(_cell(cells, cols, c), mapping.decimal, c) * mapping.mm_per_unit for c in "xyz"]
    for c, v in zip("xyz", xyz, strict=True):
        if not abs(v) <= LENGTH_RANGE_MM:
            raise _Skip(f"{c} = {v:g} mm is outside the plausible range ±{LENGTH_RANGE_MM:g} mm (units = "
                        f"{mapping.units!r})")
    t = _time(_cell(cells, cols, "time"), mapping) if "time" in cols else None
    temp = _number(_cell(cells, cols, "temp"), mapping.decimal, "temp") if "temp" in cols else None
    lo, hi, _ = RANGES["temp_c"]
    if temp is not None and not lo <= temp <= hi:
        raise _Skip(f"temp {temp:g} °C is outside the plausible range {lo:g} … {hi:g} °C")
    pose = _cell(cells, cols, "pose").strip() if "pose" in cols else None
    return target, (xyz[0], xyz[1], xyz[2]), t, temp, pose


# ------------------------------------------------------------------------------------------------ the schedule
def schedule(robot: Robot, q: Array, times: Array | None = None, settle_s: float = SETTLE_S,
             read_s: float = READ_S) -> tuple[Array, Array]:
    """Each pose's still window on the program's clock [s]: (arrive (P,), leave (P,)) — from the joint moves
    (module docstring), or from the pose set's ``times`` (its readings' start per pose)."""
    dwell = len(robot.targets) * read_s
    if times is not None:
        t = np.asarray(times, dtype=float)
        return t - settle_s, t + dwell
    q = np.atleast_2d(q)
    move = move_time(robot, np.vstack([q[:1], q[:-1]]), q)
    arrive = np.cumsum(move) + np.arange(len(q)) * (settle_s + dwell)
    return arrive, arrive + settle_s + dwell


def _by_time(t: float, arrive: Array, leave: Array, order: np.ndarray, tol: float, ids: list[str]) -> int:
    """The pose whose window holds ``t`` (``order``: the poses by arrival), or :class:`_Skip` naming its neighbours."""
    k = int(np.searchsorted(arrive[order], t + tol, side="right")) - 1
    if k >= 0 and t <= leave[order[k]] + tol:
        return int(order[k])
    before = f"after pose {ids[order[k]]} (still until {leave[order[k]]:.1f} s)" if k >= 0 else "before pose " \
        f"{ids[order[0]]} (still from {arrive[order[0]]:.1f} s)"
    after = f", before pose {ids[order[k + 1]]} (from {arrive[order[k + 1]]:.1f} s)" if 0 <= k < len(order) - 1 else ""
    raise _Skip(f"time {t:.3f} s on the program's clock is in no pose's window (±{tol:g} s): {before}{after}")


def _pose_key(text: str) -> str:
    """A pose id compared as the pose set writes it: ``007`` and ``7.0`` are pose ``7``."""
    try:
        v = float(text)
    except ValueError:
        return text
    return str(int(v)) if v.is_integer() and abs(v) < 1e15 else text


# ------------------------------------------------------------------------------------------------ the import
@dataclass
class _Matcher:
    """Finds each row's pose: by order, by id or by time (module docstring)."""

    mapping: Mapping
    ids: list[str]
    window: tuple[Array, Array] | None
    order: list[str]
    """The robot's targets in the order a pose reads them."""
    offset: float | None = None
    current: int = -1
    last: int = -1
    by_key: dict[str, int] = field(default_factory=dict)
    by_arrival: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    def __post_init__(self) -> None:
        self.by_key = {_pose_key(p): k for k, p in enumerate(self.ids)}
        if self.window is not None:
            self.by_arrival = np.argsort(self.window[0], kind="stable")

    def pose(self, target: str, t: float | None, pose: str | None, read0: float) -> tuple[int, float | None]:
        """(pose index, time on the program's clock) of a row."""
        if t is not None and self.offset is None:
            self.offset = self.mapping.time_offset_s if self.mapping.time_offset_s is not None else t - read0
        tp = None if t is None or self.offset is None else t - self.offset
        lo, hi, _ = RANGES["time_s"]
        if tp is not None and not lo <= tp <= hi:
            raise _Skip(f"time {tp:g} s on the program's clock is outside the plausible range ±{hi:g} s (time_offset_s "
                        f"{self.offset:g} s)")
        if self.mapping.match == "id":
            key = self.by_key.get(_pose_key(pose or ""))
            if key is None:
                raise _Skip(f"pose {pose!r} is not in the pose set ({len(self.ids)} poses: "
                            f"{', '.join(self.ids[:5])}{', …' if len(self.ids) > 5 else ''})")
            return key, tp
        if self.mapping.match == "time":
            assert self.window is not None and tp is not None
            return _by_time(tp, *self.window, self.by_arrival, self.mapping.time_tolerance_s, self.ids), tp
        rank = self.order.index(target)
        if self.current < 0 or rank <= self.last:
            self.current += 1
        self.last = rank
        if self.current >= len(self.ids):
            raise _Skip(f"beyond the pose set's {len(self.ids)} poses (by order: a target not after the one before "
                        "it in the robot's order starts the next pose)")
        return self.current, tp


def match_rows(rows: list[tuple[int, list[str]]], robot: Robot, pose_ids: list[str], q: Array, mapping: Mapping,
               spath: str, pose_times: Array | None = None) -> tuple[list[Reading], list[str]]:
    """The readings the rows of an export give (:func:`export_rows`) and ``file:line: why`` of those that match no
    pose."""
    header = rows[0][1] if mapping.header else None
    cols = _column_index(mapping, header, spath, rows[0][0])
    if "target" not in cols and len(robot.targets) != 1:
        raise DataFileError(spath, None, f"the mapping {mapping.where} has no columns.target and {robot.name} "
                            f"carries {len(robot.targets)} targets ({', '.join(robot.target_names)}): map the target column")
    arrive, leave = schedule(robot, q, pose_times, mapping.settle_s if mapping.settle_s is not None else SETTLE_S,
                             mapping.read_s if mapping.read_s is not None else READ_S)
    settle = mapping.settle_s if mapping.settle_s is not None else SETTLE_S
    read0 = float(arrive[0] + settle) if mapping.match == "time" else 0.0
    m = _Matcher(mapping, pose_ids, (arrive, leave) if mapping.match == "time" else None, robot.target_names)
    got: list[Reading] = []
    bad: list[str] = []
    first: dict[tuple[int, str], int] = {}
    for line, cells in rows[1:] if header is not None else rows:
        try:
            target, xyz, t, temp, pose = _values(cells, cols, mapping, robot)
            k, tp = m.pose(target, t, pose, read0)
            if (k, target) in first:
                raise _Skip(f"pose {pose_ids[k]} target {target} again (first at line {first[k, target]}): the first "
                            "is kept")
            first[k, target] = line
            got.append(Reading(line, k, target, xyz, tp, temp))
        except _Skip as why:
            bad.append(f"{spath}:{line}: {why}")
    return got, bad


def import_export(path: str | Path, robot: Robot, pose_ids: list[str], q: Array, mapping: Mapping,
                  text: str | None = None, pose_times: Array | None = None, source: str = "") -> Imported:
    """An export (a file, or ``text`` held in memory under the name ``path``) matched to the pose set
    (``pose_ids``, joints ``q`` (P, dof) [rad, m], optionally each pose's readings' start ``pose_times`` [s]):
    the measurement file, its dataset and every row that did not match (module docstring)."""
    spath = str(path)
    readings, bad = match_rows(export_rows(path, mapping, text), robot, pose_ids, q, mapping, spath, pose_times)
    if not readings:
        raise DataFileError(spath, None, f"no row matched a pose of the pose set ({len(bad)} rows did not"
                            + (f"; the first: {bad[0].removeprefix(spath + ':')}" if bad else "") + ")")
    readings.sort(key=lambda r: r.pose)  # stable: the export's order within a pose
    used = sorted({r.pose for r in readings})
    sub = {k: i for i, k in enumerate(used)}
    ids = [pose_ids[k] for k in used]
    times = [r.time_s for r in readings]
    temps = [r.temp_c for r in readings]
    temp_pose = None
    if all(t is not None for t in temps):
        acc: dict[int, list[float]] = {}
        for r in readings:
            acc.setdefault(sub[r.pose], []).append(float(r.temp_c))  # type: ignore[arg-type]
        temp_pose = np.array([np.mean(acc[i]) for i in range(len(used))])
    comment = (f"imported by cockpit import: robot {robot.name}, export {Path(spath).name}, mapping "
               f"{mapping.name or Path(mapping.where).name}, match {mapping.match}; {len(readings)} readings, "
               f"{len(bad)} rows unmatched")
    csv_text = format_measurements(
        robot, ids, np.atleast_2d(q)[used], np.array([sub[r.pose] for r in readings]), [r.target for r in readings],
        np.array([r.xyz_mm for r in readings]) / 1000.0,
        time_s=np.array(times, dtype=float) if all(t is not None for t in times) else None, temp_c=temp_pose,
        comments=[comment, *([source] if source else [])])
    data = read_measurements(f"{spath} (imported)", robot, text=csv_text)
    warns = list(data.warnings)
    missing = [p for k, p in enumerate(pose_ids) if k not in sub]
    if missing:
        warns.append(f"{spath}: {len(missing)} of the pose set's {len(pose_ids)} poses have no reading: "
                     f"{', '.join(missing[:10])}{', …' if len(missing) > 10 else ''}")
    return Imported(data, csv_text, readings, list(pose_ids), bad, warns)


def import_for_poses(path: str | Path, robot: Robot, poses: str | Path, mapping: Mapping, text: str | None = None,
                     poses_text: str | None = None) -> Imported:
    """:func:`import_export` against a pose file (``poses``, or ``poses_text`` held under that name): its ids and
    joints, and its ``time_s`` column (each pose's readings' start) where it has one."""
    from .measurements import read_pose_context, read_poses

    ids, q, warns = read_poses(poses, robot, text=poses_text)
    times = read_pose_context(poses, robot, text=poses_text).get("time_s")
    out = import_export(path, robot, ids, q, mapping, text, times,
                        source=f"pose set {Path(str(poses)).name}")
    out.warnings[:0] = warns
    return out
