"""Issue 27 #13: OPTIONS names every method of a path; booleans are not counts; a finished job's message; the job
form of a pose set refuses what the request form refuses; numbers with a non-ASCII space in a CSV are refused."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from app.server import Settings, create_app
from kinematics.errors import DataFileError


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("d"), headless=True))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        yield c


@pytest.mark.parametrize("path,allow", [("/api/robots", "GET, HEAD, OPTIONS, POST"),
                                        ("/api/calibrations/abc", "DELETE, GET, HEAD, OPTIONS"),
                                        ("/api/health", "GET, HEAD, OPTIONS")])
def test_options_names_every_method_of_the_path(client, path, allow):
    r = client.options(path)
    assert (r.status_code, r.headers["allow"]) == (204, allow)


def test_options_of_an_unknown_path_is_404(client):
    assert client.options("/api/nothing-here").status_code == 404


@pytest.mark.parametrize("key", ["repeats", "count", "seed"])
def test_a_boolean_is_not_a_count(client, key):
    r = client.post("/api/posesets", json={"count": 10, key: False})
    assert r.status_code == 422
    assert [(d["loc"], d["msg"]) for d in r.json()["detail"]] == [(["body", key], "Input should be a valid integer")]


@pytest.mark.parametrize("path", ["posesets", "poseset-jobs"])
@pytest.mark.parametrize("volume,detail", [
    ([90000, 90000, 90000, 91000, 91000, 91000], "only 0 of 10 poses of kr360-rail are reachable in the volume "
     "[90000.0, 90000.0, 90000.0, 91000.0, 91000.0, 91000.0] with their targets facing the tracker (a probe): widen "
     "the volume, the orientation range or the rail range"),
    ([0, 1500, 300, 0, 3200, 2300], "volume must span a box: X0,Y0,Z0,X1,Y1,Z1 with every side longer than zero"),
])
def test_poseset_job_refuses_what_the_request_refuses(client, path, volume, detail):
    r = client.post(f"/api/{path}", json={"count": 10, "volume": volume})
    assert (r.status_code, r.json()["detail"]) == (422, detail)


def test_a_volume_must_be_finite(client):
    r = client.post("/api/poseset-jobs", content='{"count": 10, "volume": [0, 1500, 300, 4000, 3200, NaN]}',
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 422
    assert [(d["loc"], d["msg"]) for d in r.json()["detail"]] == [(["body", "volume", 5],
                                                                    "Input should be a finite number")]


def test_a_finished_job_does_not_keep_a_throttled_progress_message(tmp_path):
    from app.store import Store

    s = Store(tmp_path)
    a, b = s.add_job("measurement", {}), s.add_job("study", {})
    s.update_job(a, status="running", progress=0.635, message="pose 127 of 200")
    s.update_job(b, status="running", progress=1.0, message="4 / 4 runs")
    s.finish_job(a, {}, {})
    s.finish_job(b, {}, {})
    assert (s.job(a)["message"], s.job(b)["message"]) == ("done", "4 / 4 runs")
    s.close()


@pytest.mark.parametrize("space", ["\u00a0", "\u2009", "\u3000"])
def test_a_number_with_a_non_ascii_space_is_refused(kr360, space):
    from kinematics.measurements import read_measurements

    text = (f"pose,e1,q1,q2,q3,q4,q5,q6,smr,x,y,z\n1,0,0,0,0,0,0,10{space},S1,1,2,3\n")
    with pytest.raises(DataFileError) as exc:
        read_measurements("m.csv", kr360, text=text)
    assert str(exc.value) == (f"m.csv:2: column 'q6': {('10' + space)!r} is not a number (give an ASCII decimal "
                              "number such as -12.5 or 1e3)")
