"""The SQLite store on its own: records round-trip, a write is all or nothing, interrupted jobs come back failed."""

import sqlite3

import pytest

from app.errors import NotFound
from app.store import Store


@pytest.fixture()
def store(tmp_path):
    s = Store(tmp_path)
    yield s
    s.close()


def test_records_round_trip(store):
    did = store.add_dataset("kr360-rail", "m.csv", 3, 9, "upload", "pose,e1\n")
    d = store.dataset(did)
    assert d is not None and (d["name"], d["n_poses"], d["n_readings"], d["source"]) == ("m.csv", 3, 9, "upload")
    assert "csv" not in d and store.dataset(did, with_csv=True)["csv"] == "pose,e1\n"
    pid = store.add_poseset("kr360-rail", {"count": 2}, {"count": 2, "method": "random"}, "pose,q1\n1,0\n")
    p = store.need_poseset(pid)
    assert p["params"] == {"count": 2} and p["summary"]["method"] == "random" and p["csv"].endswith("1,0\n")
    assert [r["id"] for r in store.datasets()] == [did] and [r["id"] for r in store.posesets()] == [pid]
    store.add_robot("mine", "name = 'mine'", None, None)
    assert store.robot("mine")["cell"] == "name = 'mine'" and [r["name"] for r in store.robots()] == ["mine"]


def test_missing_records_are_not_found(store):
    assert store.dataset("nope") is None and store.poseset("nope") is None and store.job("nope") is None
    with pytest.raises(NotFound, match="no dataset 'nope'"):
        store.need_dataset("nope")
    with pytest.raises(NotFound, match="no pose set 'nope'"):
        store.need_poseset("nope")


def test_job_life_and_result_with_artifacts_in_one_write(store):
    jid = store.add_job("calibration", {"dataset": "d"})
    j = store.job(jid)
    assert (j["status"], j["progress"], j["result"]) == ("queued", 0.0, None)
    store.update_job(jid, status="running", progress=0.5, message="iteration 3")
    assert store.job(jid)["message"] == "iteration 3"
    with pytest.raises(ValueError, match="status must be one of"):
        store.update_job(jid, status="exploded")
    store.finish_job(jid, {"rms_mm": 0.1}, {"params.json": ("application/json", "{}")})
    j = store.job(jid)
    assert j["status"] == "done" and j["progress"] == 1.0 and j["result"] == {"rms_mm": 0.1}
    assert store.artifact(jid, "params.json") == ("application/json", "{}") and store.artifact(jid, "x") is None
    assert [x["id"] for x in store.jobs("calibration")] == [jid] and store.jobs("diagnosis") == []


def test_a_failed_write_leaves_nothing_half_written(store):
    jid = store.add_job("calibration", {})
    bad = {"a.json": ("application/json", "{}"), "b.json": ("application/json", None)}  # NOT NULL body
    with pytest.raises(sqlite3.IntegrityError):
        store.finish_job(jid, {"rms_mm": 1.0}, bad)  # type: ignore[dict-item]
    j = store.job(jid)
    assert j["status"] == "queued" and j["result"] is None and store.artifact(jid, "a.json") is None
    store.update_job(jid, status="running")  # the store still works after the rollback
    assert store.job(jid)["status"] == "running"


def test_reopening_fails_the_jobs_that_were_running(tmp_path):
    s = Store(tmp_path)
    running, queued, done = s.add_job("calibration", {}), s.add_job("diagnosis", {}), s.add_job("measurement", {})
    s.update_job(running, status="running", progress=0.3)
    s.finish_job(done, {"dataset": "x"}, {})
    s.close()
    s = Store(tmp_path)
    for jid in (running, queued):
        j = s.job(jid)
        assert j["status"] == "failed" and j["error"] == "interrupted: the server stopped before the job finished"
        assert j["result"] is None
    assert s.job(done)["status"] == "done" and s.job(done)["result"] == {"dataset": "x"}
    s.close()
