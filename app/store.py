"""The persistent store: every dataset, pose set, job and result in one SQLite database in the data directory.

Each write is one transaction (``with self._db:``), so a killed server leaves either the whole record or none.
On start, jobs that were queued or running when the last server stopped are marked ``failed`` with the reason:
an interrupted job never shows as a half result.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .errors import DiskFull, NotFound, StoreError

log = logging.getLogger("cockpit.store")

SCHEMA = """
CREATE TABLE IF NOT EXISTS datasets (
    id TEXT PRIMARY KEY, robot TEXT NOT NULL, name TEXT NOT NULL, created REAL NOT NULL,
    n_poses INTEGER NOT NULL, n_readings INTEGER NOT NULL, source TEXT NOT NULL, csv TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS posesets (
    id TEXT PRIMARY KEY, robot TEXT NOT NULL, created REAL NOT NULL, params TEXT NOT NULL, summary TEXT NOT NULL,
    csv TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, kind TEXT NOT NULL, status TEXT NOT NULL, progress REAL NOT NULL, message TEXT NOT NULL,
    params TEXT NOT NULL, result TEXT, error TEXT, created REAL NOT NULL, updated REAL NOT NULL);
CREATE TABLE IF NOT EXISTS robots (
    name TEXT PRIMARY KEY, cell TEXT NOT NULL, urdf TEXT, urdf_name TEXT, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS artifacts (
    job TEXT NOT NULL, name TEXT NOT NULL, media_type TEXT NOT NULL, body TEXT NOT NULL, PRIMARY KEY (job, name));
"""
STATUSES = ("queued", "running", "done", "failed", "cancelled")
INTERRUPTED = "interrupted: the server stopped before the job finished"


SQLITE_HEADER = b"SQLite format 3\x00"
_MOVE_AWAY = ("The cockpit does not start on it, so that nothing in it is replaced: move it away (or restore a "
              "backup) to start with a new store")


def store_error(exc: sqlite3.Error, path: Path, at_start: bool = False) -> StoreError:
    """What an SQLite error means for the user: disk full, read-only, damaged, or the error itself."""
    msg = str(exc)
    low = msg.lower()
    if "full" in low:
        return DiskFull(f"{path}: the disk holding the store is full ({msg}): free some space; nothing was "
                        "half-written")
    if "readonly" in low or "read-only" in low or "unable to open" in low or "permission" in low:
        return StoreError(f"{path}: the store is read-only or cannot be opened for writing ({msg}): the "
                          "data directory must be writable (--data-dir)")
    if "malformed" in low or "not a database" in low or "corrupt" in low:
        return StoreError(f"{path}: the store is damaged ({msg}). " + (_MOVE_AWAY if at_start else
                          "Stop the server and move the file away (or restore a backup); nothing is replaced"))
    return StoreError(f"{path}: the store failed: {msg}")


@contextlib.contextmanager
def sqlite_errors(path: Path, at_start: bool = False) -> Iterator[None]:
    """SQLite errors about the store raised inside as :class:`StoreError` (disk full, read-only, damaged)."""
    try:
        yield
    except sqlite3.Error as exc:
        # the store's condition (full, read-only, damaged) is the user's business; a constraint or a programming
        # error is the program's and stays as it is
        if isinstance(exc, sqlite3.OperationalError) or type(exc) is sqlite3.DatabaseError:
            raise store_error(exc, path, at_start) from None
        raise


def open_checked(path: Path) -> sqlite3.Connection:
    """A connection to the store at ``path`` after checking it: an existing file must be a whole SQLite database
    that passes ``PRAGMA quick_check``; a 0-byte, foreign or damaged file is refused (:class:`StoreError`), never
    replaced. A new store is created when there is no file."""
    if path.exists():
        try:
            with open(path, "rb") as fh:
                head = fh.read(len(SQLITE_HEADER))
        except OSError as exc:
            raise StoreError(f"{path}: the store cannot be read ({exc.strerror})") from None
        if not head:
            raise StoreError(f"{path}: the store file is empty (0 bytes): its data is gone (a disk problem or an "
                             f"interrupted copy?). {_MOVE_AWAY}")
        if head != SQLITE_HEADER:
            raise StoreError(f"{path}: is not a SQLite database (damaged or overwritten). {_MOVE_AWAY}")
    if not os.access(path.parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise StoreError(f"{path}: the data directory or the store is read-only: the cockpit must write there "
                         "(--data-dir)")
    db = None
    try:
        db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        problems = [r[0] for r in db.execute("PRAGMA quick_check").fetchall()]
        if problems != ["ok"]:
            db.close()
            raise StoreError(f"{path}: the store is damaged (SQLite's quick check: {'; '.join(problems[:3])}). "
                             f"{_MOVE_AWAY}")
        db.execute("PRAGMA journal_mode=WAL")
        db.execute("PRAGMA synchronous=FULL")
    except sqlite3.Error as exc:
        if db is not None:
            db.close()
        raise store_error(exc, path, at_start=True) from None
    return db


def make_data_dir(d: Path) -> None:
    """The data directory, made if missing; a file in its place or a folder that cannot be made (a read-only
    mount) is a :class:`StoreError` saying so."""
    if d.exists() and not d.is_dir():
        raise StoreError(f"{d}: the data directory is a file, not a folder: give --data-dir a folder (it is made "
                         "if missing)")
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"{d}: the data directory cannot be made ({exc.strerror}): give --data-dir a folder the "
                         "cockpit may write to") from None


def _columns(db: sqlite3.Connection) -> dict[str, list[str]]:
    tables = [r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")]
    return {t: [c[1] for c in db.execute(f"PRAGMA table_info('{t}')")] for t in tables}


@functools.cache
def schema_columns() -> dict[str, list[str]]:
    """Every table of :data:`SCHEMA` and its columns, in order."""
    mem = sqlite3.connect(":memory:")
    try:
        mem.executescript(SCHEMA)
        return _columns(mem)
    finally:
        mem.close()


def check_schema(db: sqlite3.Connection, path: Path) -> None:
    """Each of the cockpit's tables has its columns: a foreign SQLite file that happens to hold a table of the same
    name is refused at start (not a 503 on every call later)."""
    have = _columns(db)
    for table, cols in schema_columns().items():
        if have.get(table) != cols:
            raise StoreError(f"{path}: not a cockpit store: its table {table!r} has the columns "
                             f"({', '.join(have.get(table, []))}), the cockpit's has ({', '.join(cols)}). {_MOVE_AWAY}")


def new_id() -> str:
    return uuid.uuid4().hex[:12]


class Store:
    """Thread-safe access to the cockpit's SQLite database."""

    def __init__(self, data_dir: str | Path):
        self.dir = Path(data_dir)
        make_data_dir(self.dir)
        self.path = self.dir / "cockpit.sqlite"
        self._lock = threading.RLock()
        self._unwritten: dict[str, dict[str, Any]] = {}  # job id → its updates a full disk held back
        self._db = open_checked(self.path)
        try:
            with self._lock, sqlite_errors(self.path, at_start=True):
                self._db.executescript(SCHEMA)
                check_schema(self._db, self.path)
        except StoreError:
            self._db.close()
            raise
        with self._lock, sqlite_errors(self.path, at_start=True):
            self._tx("UPDATE jobs SET status='failed', error=?, message=?, updated=? WHERE status IN ('queued', "
                     "'running')", (INTERRUPTED, INTERRUPTED, time.time()))

    def close(self) -> None:
        with self._lock:
            self._flush_unwritten()
            self._db.close()

    def _tx(self, sql: str, args: tuple = (), *more: tuple[str, tuple]) -> None:
        """One transaction: ``sql`` with ``args``, then any further (sql, args) pairs; all or nothing."""
        with self._lock, sqlite_errors(self.path):
            self._db.execute("BEGIN IMMEDIATE")
            try:
                for q, a in ((sql, args), *more):
                    self._db.execute(q, a)
                self._db.execute("COMMIT")
            except BaseException:
                if self._db.in_transaction:  # SQLite has already rolled back on a full disk
                    self._db.execute("ROLLBACK")
                raise

    @staticmethod
    def _decode(row: dict | None, *fields: str) -> dict | None:
        """JSON columns of a row decoded (None stays None)."""
        if row is not None:
            for f in fields:
                row[f] = None if row[f] is None else json.loads(row[f])
        return row

    def _one(self, sql: str, args: tuple = ()) -> dict[str, Any] | None:
        with self._lock, sqlite_errors(self.path):
            cur = self._db.execute(sql, args)
            cols = [c[0] for c in cur.description]
            row = cur.fetchone()
            return None if row is None else dict(zip(cols, row, strict=True))

    def _all(self, sql: str, args: tuple = ()) -> list[dict[str, Any]]:
        with self._lock, sqlite_errors(self.path):
            cur = self._db.execute(sql, args)
            cols = [c[0] for c in cur.description]
            return [dict(zip(cols, r, strict=True)) for r in cur.fetchall()]

    # -- datasets
    def add_dataset(self, robot: str, name: str, n_poses: int, n_readings: int, source: str, csv: str) -> str:
        i = new_id()
        self._tx("INSERT INTO datasets VALUES (?,?,?,?,?,?,?,?)",
                 (i, robot, name, time.time(), n_poses, n_readings, source, csv))
        return i

    def dataset(self, i: str, with_csv: bool = False) -> dict | None:
        cols = "*" if with_csv else "id, robot, name, created, n_poses, n_readings, source"
        return self._one(f"SELECT {cols} FROM datasets WHERE id=?", (i,))

    def need_dataset(self, i: str, with_csv: bool = False) -> dict:
        """The dataset ``i``; :class:`NotFound` (404) when there is none."""
        row = self.dataset(i, with_csv)
        if row is None:
            raise NotFound(f"no dataset {i!r}")
        return row

    def datasets(self) -> list[dict]:
        return self._all("SELECT id, robot, name, created, n_poses, n_readings, source FROM datasets ORDER BY created")

    # -- robots
    def add_robot(self, name: str, cell: str, urdf: str | None, urdf_name: str | None) -> None:
        self._tx("INSERT OR REPLACE INTO robots VALUES (?,?,?,?,?)", (name, cell, urdf, urdf_name, time.time()))

    def robot(self, name: str) -> dict | None:
        return self._one("SELECT * FROM robots WHERE name=?", (name,))

    def delete_robot(self, name: str) -> bool:
        """Remove an added robot; False when there was none of that name."""
        if self.robot(name) is None:
            return False
        self._tx("DELETE FROM robots WHERE name=?", (name,))
        return True

    def robots(self) -> list[dict]:
        return self._all("SELECT name, created FROM robots ORDER BY created")

    # -- pose sets
    def add_poseset(self, robot: str, params: dict, summary: dict, csv: str) -> str:
        i = new_id()
        self._tx("INSERT INTO posesets VALUES (?,?,?,?,?,?)",
                 (i, robot, time.time(), json.dumps(params), json.dumps(summary), csv))
        return i

    def poseset(self, i: str) -> dict | None:
        return self._decode(self._one("SELECT * FROM posesets WHERE id=?", (i,)), "params", "summary")

    def need_poseset(self, i: str) -> dict:
        """The pose set ``i``; :class:`NotFound` (404) when there is none."""
        row = self.poseset(i)
        if row is None:
            raise NotFound(f"no pose set {i!r}")
        return row

    def posesets(self) -> list[dict]:
        rows = self._all("SELECT id, robot, created, params, summary FROM posesets ORDER BY created")
        return [self._decode(r, "params", "summary") for r in rows]  # type: ignore[misc]

    # -- jobs
    def add_job(self, kind: str, params: dict) -> str:
        i = new_id()
        now = time.time()
        with self._lock:
            self._flush_unwritten()
            self._tx("INSERT INTO jobs VALUES (?,?,?,?,?,?,?,?,?,?)",
                     (i, kind, "queued", 0.0, "", json.dumps(params), None, None, now, now))
        return i

    def update_job(self, i: str, **fields: Any) -> None:
        """A job's progress or outcome. On a full disk it is kept in memory (and shown by :meth:`job` and
        :meth:`jobs`) and written with the next write that finds space: a job that cannot store its result still
        ends failed with the disk-full message, never "running" for good."""
        if "status" in fields and fields["status"] not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}")
        if "result" in fields:
            fields["result"] = json.dumps(fields["result"], default=float)
        fields["updated"] = time.time()
        with self._lock:
            self._flush_unwritten()
            if i in self._unwritten:
                self._unwritten[i].update(fields)
                return
            try:
                self._write_job(i, fields)
            except DiskFull as exc:
                log.warning("job %s: its %s kept in memory until the disk has space: %s", i,
                            ", ".join(sorted(fields)), exc)
                self._unwritten[i] = fields

    def _write_job(self, i: str, fields: dict[str, Any]) -> None:
        sets = ", ".join(f"{k}=?" for k in fields)
        self._tx(f"UPDATE jobs SET {sets} WHERE id=?", (*fields.values(), i))

    def _flush_unwritten(self) -> None:
        """Job updates a full disk held back, written now if there is space (in order; the first that still does
        not fit stops)."""
        for i in list(self._unwritten):
            try:
                self._write_job(i, self._unwritten[i])
            except DiskFull:
                return
            del self._unwritten[i]

    def _overlay(self, row: dict | None) -> dict | None:
        if row is not None and row["id"] in self._unwritten:
            row.update({k: v for k, v in self._unwritten[row["id"]].items() if k in row})
        return row

    def finish_job(self, i: str, result: dict, artifacts: dict[str, tuple[str, str]]) -> None:
        """Result and artifacts in one transaction: a reader sees all of them or the job still running (a full
        disk: :class:`DiskFull`, and the job's earlier updates held back stay held back)."""
        with self._lock:
            self._flush_unwritten()
            self._finish(i, result, artifacts)
            self._unwritten.pop(i, None)

    def _finish(self, i: str, result: dict, artifacts: dict[str, tuple[str, str]]) -> None:
        # the last progress message stays when it was the last step's ("4 / 4 runs"), else "done" (a throttled
        # "pose 127 of 200" is not what a finished job did)
        self._tx("UPDATE jobs SET status='done', progress=1.0, message=CASE WHEN progress >= 1.0 THEN message ELSE "
                 "'done' END, result=?, updated=? WHERE id=?",
                 (json.dumps(result, default=float), time.time(), i),
                 *(("INSERT OR REPLACE INTO artifacts VALUES (?,?,?,?)", (i, name, media, body))
                   for name, (media, body) in artifacts.items()))

    def job(self, i: str) -> dict | None:
        with self._lock:
            row = self._overlay(self._one("SELECT * FROM jobs WHERE id=?", (i,)))
        return self._decode(row, "params", "result")

    def jobs(self, kind: str) -> list[dict]:
        with self._lock:
            rows = [self._overlay(r) for r in self._all("SELECT id, kind, status, progress, message, params, error, "
                                                         "created, updated FROM jobs WHERE kind=? ORDER BY created",
                                                         (kind,))]
        return [self._decode(r, "params") for r in rows]  # type: ignore[misc]

    def artifact(self, job: str, name: str) -> tuple[str, str] | None:
        row = self._one("SELECT media_type, body FROM artifacts WHERE job=? AND name=?", (job, name))
        return None if row is None else (row["media_type"], row["body"])
