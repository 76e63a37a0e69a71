"""The job runner on its own: results, failures without tracebacks, cancel, bounded bookkeeping, shutdown."""

import threading
import time

import pytest

from app.services import JobContext, Jobs
from app.store import Store
from kinematics.errors import DataFileError


def _wait(store, jid, timeout=20.0):
    t_end = time.time() + timeout
    while time.time() < t_end:
        j = store.job(jid)
        if j["status"] in ("done", "failed", "cancelled"):
            return j
        time.sleep(0.02)
    raise AssertionError(f"job {jid} did not end")


@pytest.fixture()
def jobs(tmp_path):
    store = Store(tmp_path)
    j = Jobs(store, workers=2)
    yield j
    j.shutdown(wait_s=1.0)
    store.close()


def test_a_job_runs_and_its_bookkeeping_goes_when_it_ends(jobs):
    def body(ctx: JobContext, params: dict):
        ctx.progress(0.5, "half", force=True, iteration=3)
        return {"twice": 2 * params["x"]}, {"out.txt": ("text/plain", "hi")}

    jid = jobs.submit("calibration", {"x": 21}, body)
    j = _wait(jobs.store, jid)
    assert j["status"] == "done" and j["result"] == {"twice": 42}
    assert jobs.store.artifact(jid, "out.txt") == ("text/plain", "hi")
    time.sleep(0.05)
    assert jobs.active() == [] and jobs.live(jid) == {} and not jobs.cancel(jid)


@pytest.mark.parametrize("exc,message", [
    (DataFileError("m.csv", 4, "x is not a number"), "m.csv:4: x is not a number"),
    (ValueError("need at least 7 poses"), "need at least 7 poses"),
    (KeyError("q7"), "internal error: the server could not complete the request (see the server's log)"),
    (ZeroDivisionError("division by zero"), "internal error: the server could not complete the request "
                                           "(see the server's log)"),
])
def test_a_failure_stores_a_sentence_never_a_traceback(jobs, exc, message):
    def body(ctx, params):
        raise exc

    j = _wait(jobs.store, jobs.submit("diagnosis", {}, body))
    assert j["status"] == "failed" and j["error"] == message and j["message"] == message
    assert "Traceback" not in j["message"] and "File \"" not in j["message"] and "Error(" not in j["message"]


def test_cancel_stops_a_running_job_and_live_values_show_while_it_runs(jobs):
    started = threading.Event()

    def body(ctx, params):
        for k in range(1000):
            ctx.progress(k / 1000, f"step {k}", force=True, step=k)
            started.set()
            time.sleep(0.01)
        return {}, {}

    jid = jobs.submit("calibration", {}, body)
    assert started.wait(10)
    assert jobs.live(jid)["step"] >= 0 and jobs.active() == [jid]
    assert jobs.cancel(jid)
    j = _wait(jobs.store, jid)
    assert j["status"] == "cancelled" and j["message"] == "cancelled" and j["result"] is None
    time.sleep(0.05)
    assert jobs.active() == []


def test_shutdown_marks_a_job_that_does_not_stop_failed(tmp_path):
    store = Store(tmp_path)
    jobs = Jobs(store, workers=1)
    release = threading.Event()
    started = threading.Event()

    def stubborn(ctx, params):  # ignores its cancel flag
        started.set()
        release.wait(10)
        return {}, {}

    jid = jobs.submit("calibration", {}, stubborn)
    queued = jobs.submit("calibration", {}, stubborn)
    assert started.wait(10)
    t0 = time.time()
    jobs.shutdown(wait_s=0.5)
    assert time.time() - t0 < 3
    for i in (jid, queued):
        j = store.job(i)
        assert j["status"] == "failed" and "interrupted" in j["error"], j
    release.set()
    time.sleep(0.2)
    assert store.job(jid)["status"] == "failed"  # a body that ends after shutdown changes nothing
