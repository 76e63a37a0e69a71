"""Issue 27 #10: start-up edge cases of the store are one sentence, never a traceback."""

from __future__ import annotations

import errno
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from app.errors import StoreError
from app.store import Store

REPO = Path(__file__).resolve().parents[1]


def test_data_dir_that_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(StoreError) as exc:
        Store(f)
    assert str(exc.value) == (f"{f}: the data directory is a file, not a folder: give --data-dir a folder (it is "
                              "made if missing)")


def test_serve_on_a_file_says_so_in_one_line(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    p = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--headless", "--port", "9", "--data-dir", str(f)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.splitlines() == [f"cockpit serve: error: {f}: the data directory is a file, not a folder: give "
                                     "--data-dir a folder (it is made if missing)"]


def test_data_dir_that_cannot_be_made(tmp_path, monkeypatch):
    def read_only(self, *a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(Path, "mkdir", read_only)
    with pytest.raises(StoreError) as exc:
        Store(tmp_path / "missing")
    assert str(exc.value) == (f"{tmp_path / 'missing'}: the data directory cannot be made (Read-only file system): "
                              "give --data-dir a folder the cockpit may write to")


def test_foreign_sqlite_file_with_a_narrower_table_is_refused_at_start(tmp_path):
    db = sqlite3.connect(tmp_path / "cockpit.sqlite")
    db.execute("CREATE TABLE datasets (id TEXT, name TEXT)")
    db.execute("INSERT INTO datasets VALUES ('a', 'theirs')")
    db.commit()
    db.close()
    with pytest.raises(StoreError) as exc:
        Store(tmp_path)
    assert str(exc.value).startswith(f"{tmp_path / 'cockpit.sqlite'}: not a cockpit store: its table 'datasets' has "
                                     "the columns (id, name), the cockpit's has (id, robot, name, created, n_poses, "
                                     "n_readings, source, csv). The cockpit does not start on it")
    db = sqlite3.connect(tmp_path / "cockpit.sqlite")
    assert db.execute("SELECT * FROM datasets").fetchall() == [("a", "theirs")]  # nothing of it replaced
    db.close()


# ------------------------------------------------------------------------------ 5: a full disk, a stuck job
class _Disk:
    """A store's disk that fills on demand: every write transaction then fails as SQLite's does."""

    def __init__(self, store: Store, monkeypatch):
        self.full = False
        real = store._tx

        def tx(sql, args=(), *more):
            if self.full:
                from app.store import store_error
                raise store_error(sqlite3.OperationalError("database or disk is full"), store.path)
            return real(sql, args, *more)

        monkeypatch.setattr(store, "_tx", tx)


def test_a_job_that_cannot_store_its_result_fails_with_the_disk_full_message(tmp_path, monkeypatch):
    import time

    from app.services import Jobs

    store = Store(tmp_path)
    disk = _Disk(store, monkeypatch)
    jobs = Jobs(store, 1)

    def body(ctx, params):
        disk.full = True  # ≈ 12 KB free: the progress and the result no longer fit
        ctx.progress(0.5, "half", force=True)
        return {"x": 1}, {}

    jid = jobs.submit("calibration", {}, body)
    for _ in range(200):
        if not jobs.active():
            break
        time.sleep(0.02)
    j = store.job(jid)
    assert j["status"] == "failed" and j["error"] == j["message"]
    assert j["error"].endswith("the disk holding the store is full (database or disk is full): free some space; "
                               "nothing was half-written")
    disk.full = False  # space freed: the next write stores the failure too
    store.add_job("calibration", {})
    jobs.shutdown(0.1)
    store.close()
    again = Store(tmp_path).job(jid)
    assert again["status"] == "failed" and again["error"] == j["error"]


def test_a_stuck_job_is_failed_when_read(tmp_path):
    import time

    from fastapi.testclient import TestClient

    from app.server import Settings, create_app

    store = Store(tmp_path)
    app = create_app(Settings(data_dir=tmp_path, headless=True))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        s = app.state.cockpit.store
        jid = s.add_job("calibration", {"dataset": "x"})
        s.update_job(jid, status="running", progress=0.0)  # no thread runs it (its thread died)
        s._db.execute("UPDATE jobs SET updated=? WHERE id=?", (time.time() - 60, jid))
        j = c.get(f"/api/calibrations/{jid}").json()
        msg = "interrupted: the job stopped without storing its outcome (see the server's log)"
        assert (j["status"], j["error"], j["message"]) == ("failed", msg, msg)
        assert c.get("/api/calibrations").json()[0]["status"] == "failed"
        r = c.delete(f"/api/calibrations/{jid}")
        assert (r.status_code, r.json()["detail"]) == (409, f"calibration {jid} is failed: nothing to cancel")
    store.close()


def test_interrupted_jobs_say_so_in_their_message(tmp_path):
    store = Store(tmp_path)
    jid = store.add_job("measurement", {})
    store.update_job(jid, status="running", message="pose 127 of 200")
    store.close()
    j = Store(tmp_path).job(jid)
    assert (j["status"], j["message"]) == ("failed", "interrupted: the server stopped before the job finished")
