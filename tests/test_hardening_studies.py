"""Issue 27 #3: a study's grid is limited (the 422 says how many fit), computed on the study's engine (not in the
server's process), and a cancel stops the wait for results at once."""

from __future__ import annotations

import threading

import pytest
from fastapi.testclient import TestClient

from app.server import Settings, create_app

BODY = {"volume": [0, 1500, 300, 4000, 3200, 2300], "counts": [12], "methods": ["random"], "model": "rigid",
        "truth": "rigid", "runs": 1, "seed": 5, "grid": [3, 2, 2], "workers": 0}


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("d"), headless=True))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        yield c


@pytest.mark.parametrize("grid,detail", [
    ([130, 130, 130], "grid [130, 130, 130]: 2197000 test poses, more than the limit of 4096 (the product of the three "
     "counts; e.g. [16, 16, 16] fits)"),
    ([17, 16, 16], "grid [17, 16, 16]: 4352 test poses, more than the limit of 4096 (the product of the three counts; "
     "e.g. [16, 16, 16] fits)"),
])
def test_study_grid_is_limited(api, grid, detail):
    r = api.post("/api/studies", json={**BODY, "grid": grid})
    assert (r.status_code, r.json()["detail"]) == (422, detail)
    assert api.get("/api/studies").json() == []


def test_a_grid_count_past_the_limit_is_a_validation_error(api):
    r = api.post("/api/studies", json={**BODY, "grid": [1, 1, 10**9]})
    assert r.status_code == 422
    assert [(d["loc"], d["msg"]) for d in r.json()["detail"]] == [
        (["body", "grid", 2], "Input should be less than or equal to 4096")]


def test_the_grid_is_computed_on_the_engine(monkeypatch):
    """The job hands the grid to run_study computed by the engine's job (app.workers.study_grid), so run_study
    itself does not compute it (in the server's process)."""
    import kinematics.study as study
    from app.routes.studies import StudyCreate, config_of, study_job
    from kinematics.robot import BUILTIN

    cfg = config_of(StudyCreate(**BODY), lambda n: n if n in BUILTIN else "")
    calls = []
    real = study.grid_poses

    def counted(robot, c):
        calls.append(threading.current_thread().name)
        return real(robot, c)

    monkeypatch.setattr(study, "grid_poses", counted)

    class Ctx:
        def progress(self, *a, **k):
            pass

        def should_stop(self):
            return False

    doc, _ = study_job(cfg, 0, "kr360-rail")(Ctx(), {})
    assert len(calls) == 1 and doc["summary"][0]["runs"] == 1  # once: by the engine's job, not again by run_study


GATE = threading.Event()  # module level: the in-process cluster's tasks are pickled (an Event is not)


def _block():
    GATE.wait(30)
    return "late"


def test_prompt_cancel_stops_waiting_while_a_job_computes():
    """should_stop() is asked while a job computes: the iteration ends with the job still running (before, the wait
    lasted until a result came back: 188 s after a cancel)."""
    from distributed import Client, LocalCluster

    from app.workers import PromptCancel
    from kinematics.engine import DaskEngine

    stop = threading.Event()
    with LocalCluster(n_workers=1, processes=False, threads_per_worker=1,  # in-process; its HTTP on loopback
                      dashboard_address="127.0.0.1:0") as cluster, \
            Client(cluster) as client:
        engine = PromptCancel(DaskEngine(client, {"kind": "local", "workers": 1}), stop.is_set)
        threading.Timer(0.3, stop.set).start()
        got = list(engine.map_unordered(_block, [()]))
        assert got == [] and not GATE.is_set()
        GATE.set()
        assert list(PromptCancel(DaskEngine(client, {}), lambda: False).map_unordered(_block, [()])) == [(0, "late")]


class _Ctx:
    """A job context: records progress; ``stop_after`` progress reports, it says stop."""

    def __init__(self, stop_after: int | None = None):
        self.seen: list[tuple[float, str]] = []
        self.stop_after = stop_after

    def progress(self, frac, message="", force=False, **live):
        self.seen.append((frac, message))

    def should_stop(self):
        return self.stop_after is not None and len(self.seen) >= self.stop_after


def test_a_study_runs_in_a_process_of_its_own():
    """The study (engine, scheduler, grid and runs) in a child process; progress comes back through the pipe."""
    from app.routes.studies import StudyCreate, config_of
    from app.workers import run_study_in
    from kinematics.robot import BUILTIN

    cfg = config_of(StudyCreate(**{**BODY, "runs": 2}), lambda n: n if n in BUILTIN else "")
    ctx = _Ctx()
    doc = run_study_in(ctx, cfg, 0)
    assert [r["run"] for r in doc["runs"]] == [0, 1] and ctx.seen[-1] == (1.0, "2 / 2 runs")


def test_a_cancelled_study_process_returns_at_once():
    from app.routes.studies import StudyCreate, config_of
    from app.workers import _STUDIES, run_study_in
    from kinematics.robot import BUILTIN
    from kinematics.solver import Cancelled

    cfg = config_of(StudyCreate(**{**BODY, "runs": 50}), lambda n: n if n in BUILTIN else "")
    ctx = _Ctx(stop_after=1)
    with pytest.raises(Cancelled):
        run_study_in(ctx, cfg, 0)
    assert len(ctx.seen) == 1 and ctx.seen[0][1] == "1 / 50 runs"
    for proc in list(_STUDIES):  # the process stops by itself (the stop event), or is killed after the grace
        proc.join(10)
    assert not any(p.is_alive() for p in _STUDIES)
