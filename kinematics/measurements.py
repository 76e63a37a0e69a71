"""The measurement file (CSV): one row per observation of one target in one pose.

Columns: ``pose`` (identifier), one column per actuated joint named after it (revolute in degrees,
prismatic in mm), ``smr`` (target name), ``x, y, z`` (measured centre [mm] in the tracker frame), optionally
``time_s`` [s since collection start], ``temp_c`` [°C], ``payload_kg`` [kg], ``temp_<joint>_c`` [°C] (an axis'
motor-side temperature, e.g. ``temp_q2_c``). The order of the poses (``time_s``'s where the file has it, else
the file's) is the collection order: it gives each joint's direction of approach (``Dataset.direction``). A
header row comes first; lines starting with ``#`` are comments. Every row of a pose carries the same joint values.
Other columns are ignored.

Bad input raises :class:`DataFileError` naming file, line and problem; suspicious input is reported in
``Dataset.warnings``. Inside, a :class:`Dataset` is SI (rad, m).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO

import numpy as np

from .effects.backlash import approach
from .effects.thermal_gradient import motor_column
from .errors import DataFileError
from .model import Context
from .robot import Robot
from .transforms import Array

OPTIONAL = ("time_s", "temp_c", "payload_kg")
MAX_WARNINGS = 10


@dataclass
class Dataset:
    """Poses and target observations, in SI units."""

    robot: str
    joint_names: list[str]
    pose_ids: list[str]
    q: Array
    """(P, dof) joint values [rad, m]."""
    target_names: list[str]
    """Names indexed by ``obs_target`` (the robot's targets, then ``TCP``)."""
    obs_pose: np.ndarray
    """(K,) pose index of each observation."""
    obs_target: np.ndarray
    """(K,) target index of each observation."""
    xyz: Array
    """(K, 3) measured positions [m]."""
    time_s: Array | None = None
    """(P,) per pose: the mean time of its observations."""
    temp_c: Array | None = None
    payload_kg: Array | None = None
    source: str = "<memory>"
    warnings: list[str] = field(default_factory=list)
    direction: Array | None = None
    """(P, dof) the sign of each joint's last move before the pose in the collection order (0 unknown)."""
    temp_joint_c: Array | None = None
    """(P, dof) motor-side temperature per axis [°C] (NaN for an axis without a column)."""

    @property
    def n_poses(self) -> int:
        return len(self.pose_ids)

    @property
    def n_obs(self) -> int:
        return len(self.obs_pose)

    def context(self, poses: np.ndarray | None = None) -> Context:
        """Per-pose conditions for the model (optionally for a subset of poses)."""
        def pick(a: Array | None) -> Array | None:
            return None if a is None else (a if poses is None else a[poses])
        return Context(time_s=pick(self.time_s), temp_c=pick(self.temp_c), payload_kg=pick(self.payload_kg),
                       direction=pick(self.direction), temp_joint_c=pick(self.temp_joint_c))

    def without_readings(self, drop: np.ndarray) -> Dataset:
        """The dataset without the readings masked by ``drop`` (K,) bool (e.g. flagged outliers)."""
        keep = ~np.asarray(drop, dtype=bool)
        return replace(self, obs_pose=self.obs_pose[keep], obs_target=self.obs_target[keep], xyz=self.xyz[keep],
                       warnings=list(self.warnings))

    def subset(self, poses: np.ndarray) -> Dataset:
        """The dataset restricted to the given pose indices (re-indexed)."""
        poses = np.asarray(poses, dtype=int)
        remap = np.full(self.n_poses, -1)
        remap[poses] = np.arange(len(poses))
        keep = remap[self.obs_pose] >= 0

        def pick(a: Array | None) -> Array | None:
            return None if a is None else a[poses]
        return replace(self, pose_ids=[self.pose_ids[i] for i in poses], q=self.q[poses],
                       obs_pose=remap[self.obs_pose[keep]], obs_target=self.obs_target[keep], xyz=self.xyz[keep],
                       time_s=pick(self.time_s), temp_c=pick(self.temp_c), payload_kg=pick(self.payload_kg),
                       warnings=list(self.warnings), direction=pick(self.direction),
                       temp_joint_c=pick(self.temp_joint_c))


_SPACES = " \t\r\n"
"""What a cell may have around its value: ASCII spaces and tabs (``1, 2, 3``). Any other space (NBSP, a thin or
ideographic space from a spreadsheet or a web page) stays, and a number with it is refused by name."""
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
"""The accepted number form: ASCII decimal, optional sign, point and exponent (no ``_``, hex, other digits)."""
_NONFINITE = {"nan", "inf", "infinity"}

MAX_LINE_CHARS = 65_536
"""A longer line is refused (a measurement row is ~100 characters; below the csv module's field limit)."""
MAX_ROWS = 100_000
"""Data rows per file; the read stops at the first row beyond it."""
LENGTH_RANGE_MM = 100_000.0
"""|x|, |y|, |z| and prismatic joints [mm]: a laser tracker measures to ~80 m."""
ANGLE_RANGE_DEG = 3600.0
"""|revolute joint| [deg]: ten turns."""
RANGES: dict[str, tuple[float, float, str]] = {
    "time_s": (-1e9, 1e9, "s"), "temp_c": (-100.0, 200.0, "°C"), "payload_kg": (-1e5, 1e5, "kg"),
    "rx": (-ANGLE_RANGE_DEG, ANGLE_RANGE_DEG, "deg"), "ry": (-ANGLE_RANGE_DEG, ANGLE_RANGE_DEG, "deg"),
    "rz": (-ANGLE_RANGE_DEG, ANGLE_RANGE_DEG, "deg"),
    **{c: (-LENGTH_RANGE_MM, LENGTH_RANGE_MM, "mm") for c in "xyz"},
    **{c: (-10.0, 10.0, "") for c in ("qw", "qx", "qy", "qz")},
}
"""Plausible range (low, high, unit) of each number column; joint columns are set per robot."""


def _ranges(robot: Robot) -> dict[str, tuple[float, float, str]]:
    out = dict(RANGES)
    for j in robot.joints:
        lim = ANGLE_RANGE_DEG if j.kind == "revolute" else LENGTH_RANGE_MM
        out[j.name] = (-lim, lim, j.unit)
        out[motor_column(j.name)] = RANGES["temp_c"]
    return out


def _motor_columns(header: list[str], robot: Robot, path: str, line: int) -> list[str]:
    """The header's motor-side temperature columns ``temp_<joint>_c``; one that names no joint is refused."""
    out = []
    for h in header:
        m = re.fullmatch(r"temp_(.+)_c", h)
        if m and m.group(1) not in robot.joint_names:
            raise DataFileError(path, line, f"column '{h}' names no joint of {robot.name}: a motor-side temperature "
                                f"column is temp_<joint>_c, the joints are {', '.join(robot.joint_names)}")
        if m:
            out.append(h)
    return out


def _num(text: str, path: str, line: int, column: str,
         ranges: dict[str, tuple[float, float, str]] | None = None) -> float:
    """An ASCII decimal number, finite and in the column's plausible range."""
    if not _NUMBER.fullmatch(text):
        if text.lower().lstrip("+-") in _NONFINITE:
            raise DataFileError(path, line, f"column '{column}': value {text!r} is not finite (NaN or inf)")
        raise DataFileError(path, line, f"column '{column}': {text!r} is not a number "
                            "(give an ASCII decimal number such as -12.5 or 1e3)")
    v = float(text)
    if not math.isfinite(v):
        raise DataFileError(path, line, f"column '{column}': value {text!r} is not finite (NaN or inf)")
    rng = (ranges or RANGES).get(column)
    if rng is not None and not rng[0] <= v <= rng[1]:
        lo, hi, unit = rng
        span = f"±{hi:g}" if lo == -hi else f"{lo:g} … {hi:g}"
        raise DataFileError(path, line, f"column '{column}': {text} {unit} is outside the plausible range "
                            f"{span} {unit}".replace("  ", " ").rstrip())
    return v


def _decode_line(raw: bytes | str, path: str, line: int) -> str:
    """One physical line as text, without its line end (a UTF-8 byte line is decoded here: errors name it)."""
    if isinstance(raw, bytes):
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise DataFileError(path, line, f"not UTF-8 text ({exc.reason} at byte {exc.start + 1} of the line)"
                                ) from None
    else:
        text = raw
    if line == 1 and text.startswith("\ufeff"):
        text = text[1:]
    return text.rstrip("\r\n")


def _lines(path: str | Path, text: str | None, spath: str) -> Iterator[tuple[int, list[str]]]:
    """(line number, stripped cells) of every non-blank, non-comment line, read one line at a time: a bad line
    ends the read before anything after it is read."""
    with _open(path, text) as source:
        yield from _parse_lines(source, spath)


def text_lines(source: IO[bytes] | IO[str], path: str) -> Iterator[tuple[int, str]]:
    """(line number, text without its line end) of every physical line, read one at a time; a line ended by a CR
    alone, longer than :data:`MAX_LINE_CHARS` or not UTF-8 ends the read (:class:`DataFileError`)."""
    n = 0
    while True:
        raw = source.readline(MAX_LINE_CHARS + 1)
        if not raw:
            return
        n += 1
        if isinstance(raw, bytes) and b"\r" in raw.rstrip(b"\r\n"):  # text held in memory: universal newlines
            raise DataFileError(path, n, "the lines end in a carriage return (CR) alone (a classic Mac file, Excel's "
                                "'CSV (Macintosh)'): save it with LF or CRLF line endings ('CSV UTF-8')")
        if len(raw) > MAX_LINE_CHARS and raw[-1:] not in (b"\n", "\n"):
            raise DataFileError(path, n, f"the line is longer than {MAX_LINE_CHARS} characters")
        yield n, _decode_line(raw, path, n)


def _parse_lines(source: IO[bytes] | IO[str], path: str) -> Iterator[tuple[int, list[str]]]:
    rows = 0
    for n, text in text_lines(source, path):
        if not text.strip() or text.lstrip().startswith("#"):
            continue
        if "\x00" in text:
            raise DataFileError(path, n, "the line contains a NUL character")
        rows += 1
        if rows > MAX_ROWS + 1:  # the header is not a data row
            raise DataFileError(path, n, f"more than {MAX_ROWS} data rows: the reader's limit (split the "
                                "collection into several files)")
        try:  # without a quote the csv module's answer is the plain split, at a fraction of the cost
            cells = text.split(",") if '"' not in text else next(csv.reader([text], strict=True))
        except csv.Error as exc:
            if "unexpected end of data" in str(exc):
                raise DataFileError(path, n, "a quoted field does not end on its line (an unbalanced quote? "
                                    "fields cannot span lines)") from None
            raise DataFileError(path, n, f"not a valid CSV row: {exc}") from None
        yield n, [c.strip(_SPACES) for c in cells]


@contextmanager
def _open(path: str | Path, text: str | None) -> Iterator[IO[bytes] | IO[str]]:
    """The file (or the text held in memory) as a stream to read lines from."""
    if text is not None:
        yield io.StringIO(text, newline=None)
        return
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed below
    except FileNotFoundError:
        raise DataFileError(str(path), None, "no such file") from None
    except IsADirectoryError:
        raise DataFileError(str(path), None, "is a directory, not a file") from None
    except OSError as exc:
        raise DataFileError(str(path), None, f"cannot be read ({exc.strerror})") from None
    with fh:
        yield fh


def _rows(path: str | Path, text: str | None, spath: str) -> tuple[int, list[str], Iterator[tuple[int, list[str]]]]:
    """The header line number, the header and an iterator over the data rows that follow it."""
    it = _lines(path, text, spath)
    first = next(it, None)
    if first is None:
        raise DataFileError(spath, None, "the file is empty (no header row)")
    return first[0], first[1], _data_rows(it, spath)


def _data_rows(it: Iterator[tuple[int, list[str]]], spath: str) -> Iterator[tuple[int, list[str]]]:
    empty = True
    for row in it:
        empty = False
        yield row
    if empty:
        raise DataFileError(spath, None, "no data rows after the header")


def _columns(header: list[str], need: list[str], path: str, line: int) -> dict[str, int]:
    idx: dict[str, int] = {}
    for k, h in enumerate(header):
        if h in idx:
            raise DataFileError(path, line, f"column '{h}' appears twice in the header")
        idx[h] = k
    missing = [c for c in need if c not in idx]
    if missing:
        other = next((n for sep, n in ((";", "semicolons"), ("\t", "tabs")) if len(header) == 1 and sep in header[0]),
                     None)
        raise DataFileError(path, line, f"missing column{'s' if len(missing) > 1 else ''} "
                            f"{', '.join(repr(m) for m in missing)} (header has: {', '.join(header)})"
                            + (f": the header is separated by {other}, not commas: save the file as comma-separated "
                               "(CSV with ',' between fields, '.' as the decimal point)" if other else ""))
    return idx


def _joint_checks(robot: Robot, q_file: Array, ids: list[str], lines: list[int], path: str) -> list[str]:
    warns: list[str] = []
    rev = [k for k, j in enumerate(robot.joints) if j.kind == "revolute"]
    if rev and len(ids) >= 3:
        vals = np.abs(q_file[:, rev])
        spread = np.ptp(q_file[:, rev], axis=0)
        if vals.max() <= 2 * np.pi * 1.01 and spread.max() > 0.05:
            warns.append(f"{path}: every revolute joint value is within ±2π and they vary: the joint columns "
                         "look like radians, but the file must be in degrees")
    lo, hi = robot.to_file(robot.lower[None])[0], robot.to_file(robot.upper[None])[0]
    out = (q_file < lo - 1e-9) | (q_file > hi + 1e-9)
    count = 0
    for p, k in zip(*np.nonzero(out), strict=True):
        count += 1
        if count <= MAX_WARNINGS:
            j = robot.joints[k]
            warns.append(f"{path}:{lines[p]}: pose {ids[p]} joint {j.name} = {q_file[p, k]:g} {j.unit} is outside "
                         f"its limits {lo[k]:g} … {hi[k]:g} {j.unit}")
    if count > MAX_WARNINGS:
        warns.append(f"{path}: {count - MAX_WARNINGS} more joint values outside their limits")
    return warns


def _row_pose(cells: list[str], header: list[str], idx: dict[str, int], spath: str, line: int) -> str:
    """The pose id of a data row, after the checks every row must pass."""
    if len(cells) != len(header):
        raise DataFileError(spath, line, f"{len(cells)} fields, but the header has {len(header)}")
    pid = cells[idx["pose"]]
    if not pid:
        raise DataFileError(spath, line, "column 'pose' is empty")
    return pid


def _same_joints(jn: list[str], first: list[float], here: list[float], pid: str, spath: str, line: int,
                 first_line: int) -> None:
    for c, a, b in zip(jn, first, here, strict=True):
        if abs(a - b) > 1e-9 * max(1.0, abs(a)):
            raise DataFileError(spath, line, f"pose {pid} has {c} = {b:g} here but {a:g} at line {first_line}: "
                                "every row of a pose must carry the same joint values")


def read_measurements(path: str | Path, robot: Robot, text: str | None = None,
                      allow_tcp: bool = False) -> Dataset:
    """Read a measurement file for ``robot``; ``text`` parses an upload held in memory under the name ``path``."""
    spath = str(path)
    header_line, header, rows = _rows(path, text, spath)
    jn = robot.joint_names
    rg = _ranges(robot)
    idx = _columns(header, ["pose", *jn, "smr", "x", "y", "z"], spath, header_line)
    opt = [c for c in OPTIONAL if c in idx] + _motor_columns(header, robot, spath, header_line)
    targets = robot.target_names + ["TCP"]
    allowed = set(targets if allow_tcp else robot.target_names)
    tindex = {t: i for i, t in enumerate(targets)}
    pose_of: dict[str, int] = {}
    pose_line: list[int] = []
    pose_q: list[list[float]] = []
    pose_opt: list[dict[str, list[float]]] = []
    seen: dict[tuple[str, str], int] = {}
    obs_p, obs_t, xyz = [], [], []
    for line, cells in rows:
        pid = _row_pose(cells, header, idx, spath, line)
        tname = cells[idx["smr"]]
        if tname not in allowed:
            raise DataFileError(spath, line, f"unknown target {tname!r}: {robot.name} has "
                                f"{', '.join(sorted(allowed, key=targets.index))}")
        key = (pid, tname)
        if key in seen:
            raise DataFileError(spath, line, f"pose {pid} target {tname} appears twice (first at line {seen[key]})")
        seen[key] = line
        qv = [_num(cells[idx[c]], spath, line, c, rg) for c in jn]
        p = [_num(cells[idx[c]], spath, line, c, rg) for c in ("x", "y", "z")]
        extra = {c: _num(cells[idx[c]], spath, line, c, rg) for c in opt}
        if pid not in pose_of:
            pose_of[pid] = len(pose_q)
            pose_line.append(line)
            pose_q.append(qv)
            pose_opt.append({c: [] for c in opt})
        else:
            _same_joints(jn, pose_q[pose_of[pid]], qv, pid, spath, line, pose_line[pose_of[pid]])
        k = pose_of[pid]
        for c in opt:
            pose_opt[k][c].append(extra[c])
        obs_p.append(k)
        obs_t.append(tindex[tname])
        xyz.append(p)
    q_file = np.array(pose_q)
    ids = list(pose_of)
    warns = _joint_checks(robot, q_file, ids, pose_line, spath)
    xyz_mm = np.array(xyz)
    if len(ids) >= 3 and np.abs(xyz_mm).max() < 100.0:
        warns.append(f"{spath}: every x, y, z is within ±100 mm of the tracker: they look like metres, but the file "
                     "must be in mm")
    if len(ids) >= 2 and len(np.unique(q_file, axis=0)) == 1:
        warns.append(f"{spath}: every pose has the same joint values: the robot never moved")
    per_pose = {c: np.array([np.mean(d[c]) for d in pose_opt]) for c in opt}
    for c in ("temp_c", "payload_kg"):
        if c in per_pose:
            spread = np.array([np.ptp(d[c]) for d in pose_opt])
            if np.any(spread > 1e-9):
                k = int(np.argmax(spread))
                warns.append(f"{spath}:{pose_line[k]}: {c} varies within pose {ids[k]}; its mean is used")
    if "payload_kg" in per_pose and np.any(per_pose["payload_kg"] < 0):
        k = int(np.argmin(per_pose["payload_kg"]))
        raise DataFileError(spath, pose_line[k], f"pose {ids[k]}: payload_kg is negative")
    motor = [motor_column(j) for j in jn]
    temp_joint = (np.stack([per_pose.get(c, np.full(len(ids), np.nan)) for c in motor], axis=1)
                  if any(c in per_pose for c in motor) else None)
    q_si = robot.to_si(q_file)
    order = None if "time_s" not in per_pose else np.argsort(per_pose["time_s"], kind="stable")
    return Dataset(robot.name, jn, ids, q_si, targets, np.array(obs_p, dtype=int),
                   np.array(obs_t, dtype=int), np.array(xyz) / 1000.0, per_pose.get("time_s"),
                   per_pose.get("temp_c"), per_pose.get("payload_kg"), spath, warns, approach(q_si, order), temp_joint)


def read_poses(path: str | Path, robot: Robot, text: str | None = None) -> tuple[list[str], Array, list[str]]:
    """Pose ids, joint values (P, dof) [rad, m] and warnings of a pose file (pose + joint columns; a
    measurement file works too: its other columns are ignored, rows of one pose must agree)."""
    spath = str(path)
    header_line, header, rows = _rows(path, text, spath)
    jn = robot.joint_names
    rg = _ranges(robot)
    idx = _columns(header, ["pose", *jn], spath, header_line)
    order: dict[str, int] = {}
    qs: list[list[float]] = []
    lines: list[int] = []
    for line, cells in rows:
        pid = _row_pose(cells, header, idx, spath, line)
        qv = [_num(cells[idx[c]], spath, line, c, rg) for c in jn]
        if pid in order:
            _same_joints(jn, qs[order[pid]], qv, pid, spath, line, lines[order[pid]])
            continue
        order[pid] = len(qs)
        qs.append(qv)
        lines.append(line)
    q_file = np.array(qs)
    return list(order), robot.to_si(q_file), _joint_checks(robot, q_file, list(order), lines, spath)


def read_pose_context(path: str | Path, robot: Robot, text: str | None = None) -> dict[str, Array]:
    """The context columns of a pose (or measurement) file, per pose in the order of :func:`read_poses`:
    ``time_s``, ``temp_c``, ``payload_kg`` where the file has them (the mean over a pose's rows)."""
    spath = str(path)
    header_line, header, rows = _rows(path, text, spath)
    idx = _columns(header, ["pose"], spath, header_line)
    opt = [c for c in OPTIONAL if c in header]
    idx.update({c: header.index(c) for c in opt})
    rg = _ranges(robot)
    per: dict[str, dict[str, list[float]]] = {c: {} for c in opt}
    for line, cells in rows:
        pid = _row_pose(cells, header, idx, spath, line)
        for c in opt:
            per[c].setdefault(pid, []).append(_num(cells[idx[c]], spath, line, c, rg))
    return {c: np.array([np.mean(v) for v in per[c].values()]) for c in opt}


_ROBOT_IN_HEADER = re.compile(r"^#(?:.*?:\s*robot |\s*robot\s*[:=]\s*)([A-Za-z0-9](?:[A-Za-z0-9_.+-]*[A-Za-z0-9_+])?)")
"""The cockpit's headers (``# simulated by cockpit simulate: robot NAME, …``) or a plain ``# robot: NAME``; a
comment that merely mentions a robot ("# robot warm after 1 h") names none."""


def file_robot(path: str | Path, text: str | None = None) -> tuple[str, int, str] | None:
    """The robot a file's comment lines before its header name (``# simulated by cockpit simulate: robot
    ur10-tmac, …``, ``# cockpit poses: robot …``): its name, the line number and the comment; None without one
    (or for a file that cannot be read: its reader says why)."""
    try:
        with _open(path, text) as source:
            for n in range(1, 201):
                raw = source.readline(MAX_LINE_CHARS + 1)
                if not raw:
                    return None
                line = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else raw
                line = line.lstrip("\ufeff").strip()
                if line and not line.startswith("#"):
                    return None  # the header: no comment before it named a robot
                m = _ROBOT_IN_HEADER.search(line)
                if m:
                    return m.group(1), n, line[:200]
    except DataFileError:
        return None
    return None


def atomic_write(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename: a reader never sees half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def format_measurements(robot: Robot, pose_ids: list[str], q: Array, obs_pose: np.ndarray, names: list[str],
                        xyz: Array, time_s: Array | None = None, temp_c: Array | None = None,
                        payload_kg: Array | None = None, comments: list[str] | None = None,
                        extra: dict[str, list[str]] | None = None, temp_joint_c: Array | None = None) -> str:
    """Measurement-file text: ``q`` (P, dof) [SI] per pose, observations (K,) with target ``names`` and
    ``xyz`` (K, 3) [m]; ``time_s`` per observation, ``temp_c`` and ``payload_kg`` per pose; ``extra``: more
    columns, one cell per observation, after those; ``temp_joint_c`` (P, dof) per pose, a ``temp_<joint>_c``
    column for each joint with a value."""
    buf = io.StringIO()
    for c in comments or []:
        buf.write(f"# {c}\n")
    w = csv.writer(buf, lineterminator="\n")
    cols = ["pose", *robot.joint_names, "smr", "x", "y", "z"]
    if time_s is not None:
        cols.append("time_s")
    if temp_c is not None:
        cols.append("temp_c")
    if payload_kg is not None:
        cols.append("payload_kg")
    motor = [] if temp_joint_c is None else [k for k in range(robot.dof) if np.all(np.isfinite(temp_joint_c[:, k]))]
    cols += [motor_column(robot.joint_names[k]) for k in motor] + list(extra or {})
    w.writerow(cols)
    q_file = robot.to_file(q)
    for k in range(len(obs_pose)):
        p = obs_pose[k]
        row = [pose_ids[p], *(f"{v:.6f}" for v in q_file[p]), names[k],
               *(f"{v * 1000:.6f}" for v in xyz[k])]
        if time_s is not None:
            row.append(f"{time_s[k]:.3f}")
        if temp_c is not None:
            row.append(f"{temp_c[p]:.3f}")
        if payload_kg is not None:
            row.append(f"{payload_kg[p]:.3f}")
        row += [f"{temp_joint_c[p, j]:.3f}" for j in motor] if temp_joint_c is not None else []
        row += [v[k] for v in (extra or {}).values()]
        w.writerow(row)
    return buf.getvalue()


def dataset_from_arrays(robot: Robot, pose_ids: list[str], q: Array, obs_pose: np.ndarray,
                        obs_target: np.ndarray, xyz: Array, **extra: Array | None) -> Dataset:
    """A dataset built in memory (the simulator's), SI units; ``extra``: ``time_s``, ``temp_c``, ``payload_kg``,
    ``temp_joint_c`` per pose and ``direction`` (default: the poses' order is the collection's, see
    :func:`~kinematics.effects.backlash.approach`)."""
    q = np.asarray(q, float)
    direction = extra.get("direction")
    return Dataset(robot.name, robot.joint_names, list(pose_ids), q, robot.target_names + ["TCP"],
                   np.asarray(obs_pose, int), np.asarray(obs_target, int), np.asarray(xyz, float),
                   extra.get("time_s"), extra.get("temp_c"), extra.get("payload_kg"),
                   direction=approach(q) if direction is None else direction, temp_joint_c=extra.get("temp_joint_c"))


@dataclass
class Targets:
    """TCP target poses for compensated IK (SI)."""

    pose_ids: list[str]
    T_tcp: Array
    """(N, 4, 4) in the frame the user names (tracker or world)."""
    q_seed: Array | None
    """(N, dof) joint seeds where the file gives every joint, else None."""
    given: list[str]
    """Joint columns present in the file (prismatic ones are held at their given values)."""
    payload_kg: Array | None


def read_targets(path: str | Path, robot: Robot, text: str | None = None) -> Targets:
    """A target file: ``pose, x, y, z`` [mm] and the TCP orientation as ``rx, ry, rz`` [deg, x-y-z] or
    ``qw, qx, qy, qz``; optional joint columns (seeds; prismatic ones held) and ``payload_kg``."""
    from .transforms import make_T, rot_xyz, wxyz_to_rot

    spath = str(path)
    header_line, header, rows = _rows(path, text, spath)
    idx = _columns(header, ["pose", "x", "y", "z"], spath, header_line)
    rg = _ranges(robot)
    if all(c in idx for c in ("qw", "qx", "qy", "qz")):
        rot_cols = ["qw", "qx", "qy", "qz"]
    elif all(c in idx for c in ("rx", "ry", "rz")):
        rot_cols = ["rx", "ry", "rz"]
    else:
        raise DataFileError(spath, header_line, "give the TCP orientation as columns rx, ry, rz (deg) or qw, qx, qy, qz")
    joints = [c for c in robot.joint_names if c in idx]
    ids, P, O, Q, PL = [], [], [], [], []
    seen: dict[str, int] = {}
    for line, cells in rows:
        pid = _row_pose(cells, header, idx, spath, line)
        if pid in seen:
            raise DataFileError(spath, line, f"pose {pid} appears twice (first at line {seen[pid]})")
        seen[pid] = line
        ids.append(pid)
        P.append([_num(cells[idx[c]], spath, line, c, rg) for c in ("x", "y", "z")])
        O.append([_num(cells[idx[c]], spath, line, c, rg) for c in rot_cols])
        Q.append([_num(cells[idx[c]], spath, line, c, rg) for c in joints])
        if "payload_kg" in idx:
            PL.append(_num(cells[idx["payload_kg"]], spath, line, "payload_kg", rg))
        if rot_cols[0] == "qw" and abs(np.linalg.norm(O[-1]) - 1.0) > 1e-3:
            raise DataFileError(spath, line, f"quaternion {O[-1]} is not of unit length")
    o = np.array(O)
    R = wxyz_to_rot(o) if rot_cols[0] == "qw" else rot_xyz(np.radians(o))
    T = make_T(R, np.array(P) / 1000.0)
    q_seed = None
    if joints:
        scale = {j.name: j.file_scale for j in robot.joints}
        q_given = np.array(Q) / np.array([scale[c] for c in joints])
        q_seed = np.zeros((len(ids), robot.dof))
        for k, c in enumerate(joints):
            q_seed[:, robot.joint_names.index(c)] = q_given[:, k]
    return Targets(ids, T, q_seed, joints, np.array(PL) if PL else None)
