"""Issue 23, studies and fleets on dask: a cluster without workers ends in bounded time keeping what is done, a lost
worker recomputes nothing already returned, shared arguments travel once, the workers that took part are counted,
Ctrl-C keeps the runs done. In-process clusters (worker threads; no process start) keep these tests short."""

from __future__ import annotations

import collections
import json
import threading
import time

import pytest
from distributed import Client, LocalCluster

from app.cli import main
from kinematics.engine import DaskEngine, NoWorkers, SerialEngine, open_engine
from kinematics.study import StudyConfig, run_study

VOLUME = (0.0, 1.5, 0.3, 4.0, 3.2, 2.3)
CFG = StudyConfig("kr360-rail", VOLUME, (12,), ("random",), model="rigid", truth="rigid", runs=4, seed=5,
                  grid=(3, 2, 2))
CALLS: collections.Counter = collections.Counter()  # module level: in-process workers share this process
GATE = threading.Event()


def _square(i: int) -> int:
    CALLS[i] += 1
    time.sleep(0.02)
    return i * i


def _wait_then(i: int) -> int:
    GATE.wait(20)
    return i


@pytest.fixture(scope="module")
def serial():
    return run_study(CFG).document


def _cluster(n: int) -> LocalCluster:
    return LocalCluster(n_workers=n, processes=False, threads_per_worker=1, dashboard_address=None)


def test_a_scheduler_without_workers_stops_in_bounded_time_naming_it():
    """A scheduler with no worker: the study waited forever. Now it stops after the timeout with the message."""
    with _cluster(0) as cluster:
        addr = cluster.scheduler_address
        with open_engine(scheduler=addr, no_worker_timeout_s=1.0) as eng:
            t0 = time.monotonic()
            study = run_study(CFG, eng)
            took = time.monotonic() - t0
    assert study.stopped == (f"the dask scheduler at {addr} has had no worker for 1 s; 0 of 4 jobs came back (the "
                             f"rest are cancelled; start workers with `dask worker {addr}`)")
    assert study.document["stopped"] == study.stopped and study.document["runs"] == [] and study.done == 0
    assert took < 15  # bounded: the timeout plus the polls, never the forever of before


def test_the_last_worker_lost_mid_study_keeps_the_runs_done(serial):
    with _cluster(1) as cluster, Client(cluster) as client:
        eng = DaskEngine(client, {"kind": "scheduler", "address": cluster.scheduler_address, "workers": 1}, 1.0)
        (name,) = list(cluster.workers)

        def progress(done: int, total: int) -> None:
            if done == 1:  # the last worker goes away after the first run came back
                client.sync(cluster.workers[name].close)

        study = run_study(CFG, eng, progress)
    done = study.done
    assert 1 <= done < 4
    assert study.stopped is not None and study.stopped.startswith(
        f"the dask scheduler at {cluster.scheduler_address} has had no worker for 1 s; {done} of 4 jobs came back")
    by_key = {(r["design"], r["run"]): r for r in serial["runs"]}
    assert all(r == by_key[r["design"], r["run"]] for r in study.document["runs"])  # what is kept is right


def test_a_lost_worker_recomputes_nothing_already_returned():
    """The client kept every future until the end, so the results a lost worker held were computed again."""
    CALLS.clear()
    with _cluster(2) as cluster, Client(cluster) as client:
        eng = DaskEngine(client, {"kind": "local", "workers": 2})
        got: dict[int, int] = {}
        returned_before_loss: set[int] = set()
        for i, out in eng.map_unordered(_square, [(i,) for i in range(40)]):
            got[i] = out
            if len(got) == 12:
                returned_before_loss = set(got)
                name = next(iter(cluster.workers))
                client.sync(cluster.workers[name].close)
        assert got == {i: i * i for i in range(40)}
    assert len(returned_before_loss) == 12
    assert {i: CALLS[i] for i in returned_before_loss} == {i: 1 for i in returned_before_loss}


def test_shared_arguments_travel_once_and_give_the_serial_results():
    with _cluster(1) as cluster, Client(cluster) as client:
        eng = DaskEngine(client, {"kind": "local", "workers": 1})
        big = list(range(100_000))
        (handle,) = eng.share(big)
        assert type(handle).__name__ == "Future" and handle.status == "finished"
        items = [(handle, k) for k in range(5)]
        assert dict(eng.map_unordered(_nth, items)) == dict(SerialEngine().map_unordered(_nth, [(big, k)
                                                                                                 for k in range(5)]))
        # one copy on the cluster, under the handle's key: the jobs' specs carry the key, not the list
        assert list(client.who_has([handle]).keys()) == [handle.key]
    assert SerialEngine().share(big, 3) == (big, 3)


def _nth(xs: list, k: int) -> int:
    return xs[k] * 2


def test_workers_that_joined_are_counted():
    """``workers`` in STUDY.json was the count at connect time (0 here, though one worker did every run)."""
    with _cluster(0) as cluster:
        addr = cluster.scheduler_address
        with open_engine(scheduler=addr, no_worker_timeout_s=20.0) as eng:
            assert eng.description["workers"] == 0
            cluster.scale(1)
            study = run_study(CFG, eng)
    assert study.done == 4 and study.stopped is None
    assert study.document["engine"] == {"kind": "scheduler", "address": addr, "workers": 1}


def test_ctrl_c_keeps_the_runs_done_and_prints_no_traceback(tmp_path, capsys, monkeypatch, serial):
    import kinematics.study as study

    real, calls = study.run_one, []

    def interrupted(*args):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(study, "run_one", interrupted)
    out = tmp_path / "s.json"
    code = main(["study", "--volume", "0,1500,300,4000,3200,2300", "--count", "12", "--method", "random",
                 "--model", "rigid", "--truth", "rigid", "--runs", "4", "--seed", "5", "--grid", "3,2,2",
                 "--workers", "0", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 130
    assert f"cockpit study: stopped: interrupted; 2 of 4 runs done (kept in {out})" in err
    assert "Traceback" not in err
    doc = json.loads(out.read_text())
    assert doc["done"] == 2 and doc["stopped"] == "interrupted; 2 of 4 runs done"
    assert doc["runs"] == serial["runs"][:2]


def test_no_workers_error_carries_the_counts():
    exc = NoWorkers("x", 3, 7)
    assert (exc.done, exc.total, str(exc)) == (3, 7, "x")


class _Recording:
    """An engine that records what it is asked to share and what the jobs receive (wrapping a real one)."""

    def __init__(self, engine):
        self.engine, self.description = engine, engine.description
        self.shared: list[tuple] = []
        self.args: list[list[tuple]] = []

    def share(self, *objs):
        handles = self.engine.share(*objs)
        self.shared.append((objs, handles))
        return handles

    def map_unordered(self, fn, items):
        self.args.append(list(items))
        return self.engine.map_unordered(fn, items)


def test_the_diagnosis_scatters_base_and_train_once_per_step(kr360):
    """Issue 23 #3: base and train went with every candidate task (0.6-2.6 MB each on series D). Now each step shares
    them once; the tasks carry the handles, and the diagnosis is the one of this process."""
    import numpy as np

    from kinematics.diagnosis import DiagnoseOptions, diagnose
    from kinematics.poses import random_pose_set
    from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

    rng = np.random.default_rng(3)
    truth = draw_truth(kr360, effects_for(kr360, "rigid+joint_compliance@q3"), rng)
    q = random_pose_set(kr360, np.array(VOLUME), 160, np.radians(35), rng).q
    d = simulate(kr360, q, truth, rng, SimOptions()).data
    train, hold = d.subset(np.arange(80)), d.subset(np.arange(80, d.n_poses))
    here = diagnose(kr360, train, hold, "rigid", DiagnoseOptions(max_steps=1)).report
    with _cluster(1) as cluster, Client(cluster) as client:
        eng = _Recording(DaskEngine(client, {"kind": "local", "workers": 1}))
        there = diagnose(kr360, train, hold, "rigid", DiagnoseOptions(max_steps=1, engine=eng)).report
    assert len(eng.shared) == len(eng.args) >= 1  # one share per step's batch of candidates
    for (objs, handles), items in zip(eng.shared, eng.args, strict=True):
        assert objs[1] is train and type(objs[0]).__name__ == "Base"
        assert all(type(h).__name__ == "Future" for h in handles)
        assert all(it[0] is handles[0] and it[2] is handles[1] for it in items) and len(items) > 1
    assert [s["label"] for s in there["steps"]] == [s["label"] for s in here["steps"]]
    assert [c["cv_rms_mm"] for c in there["candidates"]] == [c["cv_rms_mm"] for c in here["candidates"]]


def _worker_state() -> tuple:
    import os

    from kinematics import threads

    return os.environ.get("MALLOC_TRIM_THRESHOLD_"), threads._kept


def test_every_worker_process_keeps_freed_memory():
    """Issue 23 #4: a worker cost ~15 % more CPU per run than this process: the nanny starts it with
    MALLOC_TRIM_THRESHOLD_=65536 (freed pages handed back at once) and keep_freed_memory was never called there.
    Every worker of an engine now runs WorkerSetup (mallopt after the nanny's setting)."""
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("mallopt is glibc's")
    with open_engine(workers=1) as eng:
        states = list(eng.client.run(_worker_state).values())
    assert states == [("65536", True)]  # the nanny's setting is there, and overridden by mallopt
