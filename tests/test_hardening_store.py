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
