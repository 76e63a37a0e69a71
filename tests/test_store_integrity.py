"""The store checked at start (issue 11 #11): a damaged cockpit.sqlite is refused with a clear message and left as
it is; a full disk and a read-only directory are said as such (no traceback, no "cannot rollback")."""

from __future__ import annotations

import os
import sqlite3

import pytest

from app.cli import main
from app.errors import StoreError, status_of
from app.store import Store, store_error


def _filled(tmp_path, n: int = 30) -> str:
    s = Store(tmp_path)
    for i in range(n):
        s.add_dataset("kr360-rail", f"d{i}", 1, 1, "upload", "x" * 3000)
    s.close()
    return str(tmp_path / "cockpit.sqlite")


def test_empty_file_is_refused_not_replaced(tmp_path):
    p = tmp_path / "cockpit.sqlite"
    p.write_bytes(b"")
    with pytest.raises(StoreError) as exc:
        Store(tmp_path)
    assert str(exc.value).startswith(f"{p}: the store file is empty (0 bytes)")
    assert "move it away" in str(exc.value)
    assert p.read_bytes() == b""  # never replaced silently


def test_garbage_file_is_refused(tmp_path):
    p = tmp_path / "cockpit.sqlite"
    p.write_bytes(b"this is not a database " * 100)
    with pytest.raises(StoreError, match=r"is not a SQLite database \(damaged or overwritten\)"):
        Store(tmp_path)
    assert p.read_bytes().startswith(b"this is not")


def test_truncated_file_is_refused(tmp_path):
    path = _filled(tmp_path)
    data = open(path, "rb").read()
    with open(path, "wb") as fh:
        fh.write(data[: len(data) // 3])
    with pytest.raises(StoreError, match=r"cockpit.sqlite: the store is damaged"):
        Store(tmp_path)
    assert os.path.getsize(path) == len(data) // 3


def test_overwritten_page_is_refused_at_start(tmp_path):
    path = _filled(tmp_path)
    with open(path, "r+b") as fh:
        page = 4096
        fh.seek(2 * page)
        fh.write(os.urandom(page))
    with pytest.raises(StoreError, match=r"the store is damaged"):
        Store(tmp_path)


def test_a_full_disk_is_said_as_such_and_loses_nothing(tmp_path):
    s = Store(tmp_path)
    keep = s.add_dataset("kr360-rail", "kept", 1, 1, "upload", "x")
    pages = s._db.execute("PRAGMA page_count").fetchone()[0]
    s._db.execute(f"PRAGMA max_page_count = {pages + 2}")  # the disk is full after two more pages
    with pytest.raises(StoreError) as exc:
        s.add_dataset("kr360-rail", "big", 1, 1, "upload", "y" * 200_000)
    assert "disk is full" in str(exc.value) and "rollback" not in str(exc.value)
    assert status_of(exc.value) == 507
    assert [d["name"] for d in s.datasets()] == ["kept"] and s.dataset(keep) is not None
    s.close()


def test_read_only_is_said_as_such(tmp_path, monkeypatch):
    path = _filled(tmp_path, 2)
    # SQLite's own error on a read-only database becomes "read-only", not a traceback
    ro = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    with pytest.raises(sqlite3.OperationalError) as raw:
        ro.execute("INSERT INTO robots VALUES ('x', '', NULL, NULL, 0)")
    ro.close()
    assert "read-only" in str(store_error(raw.value, tmp_path / "cockpit.sqlite"))
    # a data directory the server may not write to is refused at start (root writes anyway: simulate the check)
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if mode == os.W_OK else real(p, mode))
    with pytest.raises(StoreError, match=r"the data directory or the store is read-only"):
        Store(tmp_path)


def test_serve_refuses_a_damaged_store(tmp_path, capsys):
    (tmp_path / "cockpit.sqlite").write_bytes(b"")
    assert main(["serve", "--headless", "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "the store file is empty (0 bytes)" in err and "Traceback" not in err


def test_a_good_store_opens_and_checks(tmp_path):
    _filled(tmp_path, 3)
    s = Store(tmp_path)
    assert len(s.datasets()) == 3
    assert sqlite3.connect(tmp_path / "cockpit.sqlite").execute("PRAGMA quick_check").fetchone() == ("ok",)
    s.close()


def test_a_page_damaged_while_running_is_a_503_not_a_500(tmp_path):
    path = _filled(tmp_path)
    s = Store(tmp_path)
    ids = [d["id"] for d in s.datasets()]
    s._db.execute("PRAGMA cache_size=1")  # read the pages from the file again
    with open(path, "r+b") as fh:
        fh.seek(5 * 4096)
        fh.write(os.urandom(10 * 4096))
    with pytest.raises(StoreError) as exc:
        for i in ids:
            s.dataset(i, with_csv=True)
    assert "the store is damaged (database disk image is malformed). Stop the server" in str(exc.value)
    assert status_of(exc.value) == 503
    s.close()
