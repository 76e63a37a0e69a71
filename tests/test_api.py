"""The REST API with FastAPI's test client: every endpoint, every error path, restart without loss."""

import io
import time

import pytest
from fastapi.testclient import TestClient

from app.server import Settings, create_app
from app.store import Store
from kinematics.errors import CockpitError

LOOPBACK = "http://127.0.0.1:8000"  # a Host the server answers to (app/security.py)


def _wait(c, kind, jid, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        j = c.get(f"/api/{kind}/{jid}").json()
        if j["status"] in ("done", "failed", "cancelled"):
            return j
        time.sleep(0.1)
    raise AssertionError(f"{kind} {jid} did not finish")


@pytest.fixture()
def client(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, headless=True))
    with TestClient(app, base_url=LOOPBACK) as c:
        yield c


@pytest.fixture()
def measured(client):
    ps = client.post("/api/posesets", json={"count": 50, "seed": 3}).json()
    job = client.post("/api/measurements", json={"poseset": ps["id"]}).json()
    j = _wait(client, "measurements", job["id"])
    assert j["status"] == "done", j
    return ps, j["result"]["dataset"]


def test_health_robots_cell(client):
    assert client.get("/api/health").json() == {"status": "ok"}
    names = [r["name"] for r in client.get("/api/robots").json()]
    assert names == ["kr360-rail", "ur10-tmac", "tiago-hand"]
    cell = client.get("/api/cell").json()
    assert cell["simulated"] and cell["headless"] and cell["viser_port"] is None
    assert client.get("/").status_code == 200 and "Calibration cockpit" in client.get("/").text
    assert client.get("/openapi.json").json()["info"]["title"].startswith("Accurate-robot")
    docs = client.get("/docs")
    assert docs.status_code == 200 and "/openapi.json" in docs.text and "cdn" not in docs.text.lower()


def test_posesets(client):
    r = client.post("/api/posesets", json={"count": 20, "method": "random", "orientation_deg": 25})
    assert r.status_code == 201
    ps = r.json()
    assert ps["count"] == 20 and len(ps["poses"]) == 20 and set(ps["poses"][0]["joints"]) == {
        "e1", "q1", "q2", "q3", "q4", "q5", "q6"}
    assert client.get(f"/api/posesets/{ps['id']}").json()["summary"]["count"] == 20
    assert [p["id"] for p in client.get("/api/posesets").json()] == [ps["id"]]
    csv = client.get(f"/api/posesets/{ps['id']}/csv")
    assert csv.text.startswith("pose,e1,q1") and len(csv.text.splitlines()) == 21
    opt = client.post("/api/posesets", json={"count": 10, "method": "optimal"}).json()
    assert opt["condition_number"] > 1


@pytest.mark.parametrize("body,status,text", [
    ({"count": 0}, 422, "greater than or equal to 1"),
    ({"count": 5, "method": "clever"}, 422, "pattern"),
    ({"count": 5, "volume": [0, 0, 0, 0, 1, 1]}, 422, "volume must span a box"),
    ({"count": 5, "robot": "kr999"}, 404, "unknown robot 'kr999'"),
    ({"count": 50, "volume": [0, -9000, 0, 10, -8990, 10]}, 422, "only 0 of 50 poses"),
])
def test_poseset_errors(client, body, status, text):
    r = client.post("/api/posesets", json=body)
    assert r.status_code == status and text in r.text
    assert client.get("/api/posesets/nope").status_code == 404
    assert client.get("/api/posesets/nope/csv").status_code == 404


def test_datasets_upload_and_errors(client, measured):
    _, ds = measured
    csv = client.get(f"/api/datasets/{ds}/csv").text
    r = client.post("/api/datasets", files={"file": ("../../etc/m.csv", io.BytesIO(csv.encode()))},
                    data={"robot": "kr360-rail"})
    assert r.status_code == 201 and r.json()["poses"] == 50
    up = client.get(f"/api/datasets/{r.json()['id']}").json()
    assert up["name"] == "m.csv" and up["source"] == "upload"  # a name only: no path from the request
    assert len(client.get("/api/datasets").json()) == 2
    nominal = client.get(f"/api/datasets/{ds}/nominal").json()
    assert nominal["targets"]["rms_mm"] > 0.05
    bad = client.post("/api/datasets", files={"file": ("bad.csv", b"pose,e1\n1,2\n")}, data={"robot": "kr360-rail"})
    assert bad.status_code == 422
    assert bad.json()["detail"].startswith("bad.csv:1: missing columns 'q1'")
    nan = csv.replace(csv.splitlines()[3].split(",")[9], "nan", 1)
    r = client.post("/api/datasets", files={"file": ("n.csv", nan.encode())}, data={"robot": "kr360-rail"})
    assert r.status_code == 422 and "n.csv:4" in r.json()["detail"]
    r = client.post("/api/datasets", files={"file": ("b.csv", b"\xff\xfe\x00bad")}, data={"robot": "kr360-rail"})
    assert r.status_code == 422 and "not a UTF-8 text file" in r.json()["detail"]
    assert client.get("/api/datasets/nope").status_code == 404
    assert client.get("/api/datasets/nope/csv").status_code == 404
    assert len(client.get("/api/datasets").json()) == 2  # nothing half-stored by the failed uploads


def test_upload_size_limit(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, headless=True, max_upload=1000))
    with TestClient(app, base_url=LOOPBACK) as c:
        r = c.post("/api/datasets", files={"file": ("big.csv", b"x" * 2000)}, data={"robot": "kr360-rail"})
        assert r.status_code == 413 and "larger than" in r.text


def test_calibration_job_and_exports(client, measured):
    _, ds = measured
    r = client.post("/api/calibrations", json={"dataset": ds, "robot": "kr360-rail", "model": "seed"})
    assert r.status_code == 202 and r.json()["status"] == "queued"
    j = _wait(client, "calibrations", r.json()["id"])
    assert j["status"] == "done", j
    hold = j["result"]["holdout"]
    assert hold["calibrated"]["targets"]["rms_mm"] < hold["nominal"]["targets"]["rms_mm"]
    res = j["result"]["residuals"]
    assert len(res["calibrated_mm"]) == len(res["nominal_mm"]) == hold["readings"]
    assert client.get(f"/api/calibrations/{j['id']}/params").json()["robot"] == "kr360-rail"
    assert "<robot" in client.get(f"/api/calibrations/{j['id']}/urdf").text
    report = client.get(f"/api/calibrations/{j['id']}/report").json()
    assert report["n_parameters_fitted"] > 10
    # seed beyond rigid: its leave-block-out RMS compared with rigid's on the same poses; a warning only when worse
    vs = report["against_rigid"]
    assert vs["ratio"] == pytest.approx(vs["cv_block_rms_mm"] / vs["rigid_cv_block_rms_mm"])
    assert vs["cv_block_rms_mm"] == report["model_error"]["cv_block_rms_mm"]
    assert (vs.get("text") in report["warnings"]) == vs["worse"] == (vs["ratio"] > 1.05)
    assert report["pinned"] == [] or set(report["pinned"]).isdisjoint(f["name"] for f in report["implausible"])
    assert client.get(f"/api/calibrations/{j['id']}/html").status_code == 404
    assert client.get(f"/api/calibrations/{j['id']}/zip").status_code == 404
    assert [x["id"] for x in client.get("/api/calibrations").json()] == [j["id"]]
    assert client.delete(f"/api/calibrations/{j['id']}").status_code == 409  # done: nothing to cancel


@pytest.mark.parametrize("body,status,text", [
    ({"dataset": "nope"}, 404, "no training dataset 'nope'"),
    ({"dataset": "DS", "holdout": "nope"}, 404, "no held-out dataset 'nope'"),
    ({"dataset": "DS", "model": "rigid+bogus"}, 422, "unknown effect 'bogus'"),
    ({"dataset": "DS", "select": "maybe"}, 422, "pattern"),
    ({"dataset": "DS", "keep_all": "maybe"}, 422, "valid boolean"),
])
def test_calibration_errors(client, measured, body, status, text):
    _, ds = measured
    body = {k: (ds if v == "DS" else v) for k, v in body.items()}
    r = client.post("/api/calibrations", json=body)
    assert r.status_code == status and text in r.text
    assert client.get("/api/calibrations/nope").status_code == 404
    assert client.delete("/api/calibrations/nope").status_code == 404


def test_cancel_a_running_calibration(client, measured):
    _, ds = measured
    jid = client.post("/api/calibrations", json={"dataset": ds, "model": "full", "select": "bic"}).json()["id"]
    for _ in range(100):
        if client.get(f"/api/calibrations/{jid}").json()["status"] == "running":
            break
        time.sleep(0.05)
    assert client.delete(f"/api/calibrations/{jid}").json()["status"] == "cancelling"
    j = _wait(client, "calibrations", jid)
    assert j["status"] == "cancelled" and "result" not in j
    assert client.get(f"/api/calibrations/{jid}/params").status_code == 404  # no half result


def test_diagnosis_job(client, measured):
    _, ds = measured
    r = client.post("/api/diagnoses", json={"dataset": ds, "model": "rigid"})
    assert r.status_code == 202
    j = _wait(client, "diagnoses", r.json()["id"])
    assert j["status"] == "done", j
    rep = j["result"]["report"]
    assert {"noise_floor_mm", "baseline", "where", "candidates", "steps", "verdict"} <= set(rep)
    assert client.get(f"/api/diagnoses/{j['id']}/html").text.startswith("<!doctype html>")
    assert client.get(f"/api/diagnoses/{j['id']}/report").json()["verdict"] == rep["verdict"]
    assert client.get(f"/api/diagnoses/{j['id']}/params").status_code == 200
    assert client.post("/api/diagnoses", json={"dataset": "nope"}).status_code == 404
    assert client.post("/api/diagnoses", json={"dataset": ds, "noise_mm": -1}).status_code == 422
    assert client.get("/api/diagnoses/nope").status_code == 404


def _upload(client, name, text):
    r = client.post("/api/datasets", files={"file": (name, text.encode())}, data={"robot": "kr360-rail"})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_diagnosis_refuses_bad_input_with_a_4xx_not_a_failed_job(client, measured):
    """Review of issue 10: what the diagnosis cannot take is a 422 naming the problem at the POST, as the CLI's
    exit 2 — an infinite σ ran to a report with a null floor, a negative seed failed the job with numpy's
    'expected non-negative integer', a 1-pose file or one of a single target without noise_mm a failed job."""
    _, ds = measured
    for body in ('{"dataset": "%s", "noise_mm": Infinity}', '{"dataset": "%s", "noise_mm": NaN}',
                 '{"dataset": "%s", "noise_mm": 1e308}', '{"dataset": "%s", "seed": -5}',
                 '{"dataset": "%s", "holdout_tracker": "other"}'):
        r = client.post("/api/diagnoses", content=body % ds, headers={"Content-Type": "application/json"})
        assert r.status_code == 422, (body, r.text)
    assert client.post("/api/calibrations", json={"dataset": ds, "seed": -1}).status_code == 422
    csv = client.get(f"/api/datasets/{ds}/csv").text
    lines = [ln for ln in csv.splitlines() if ln and not ln.startswith("#")]
    one = _upload(client, "one.csv", "\n".join(lines[:2]) + "\n")
    r = client.post("/api/diagnoses", json={"dataset": one, "noise_mm": 0.02})
    assert r.status_code == 422 and "1 reading" in r.json()["detail"], r.text
    r = client.post("/api/diagnoses", json={"dataset": ds, "holdout": one, "holdout_tracker": "refit", "noise_mm": 0.02})
    assert r.status_code == 422 and "1 reading" in r.json()["detail"], r.text
    smr = lines[0].split(",").index("smr")
    single = _upload(client, "s1.csv", "\n".join([lines[0]] + [ln for ln in lines[1:] if ln.split(",")[smr] == "S1"]))
    r = client.post("/api/diagnoses", json={"dataset": single})
    assert r.status_code == 422 and "noise_mm" in r.json()["detail"], r.text
    assert "Traceback" not in r.text


@pytest.mark.slow
def test_diagnosis_holdout_tracker_and_recorded_split(client, measured):
    """The REST diagnosis takes holdout_tracker (C -> D on another tracker station, as the CLI) and records the
    ids of the poses it held out, as the CLI's report does."""
    _, ds = measured
    r = client.post("/api/diagnoses", json={"dataset": ds, "holdout": ds, "holdout_tracker": "refit", "noise_mm": 0.02})
    assert r.status_code == 202, r.text
    j = _wait(client, "diagnoses", r.json()["id"])
    assert j["status"] == "done", j
    assert j["result"]["report"]["data"]["holdout_tracker"] == "refit"
    data = j["result"]["report"]["data"]  # the same dataset held out: every pose said to repeat a training one
    assert data["holdout_poses_in_training"] == data["holdout_poses"] > 0
    r = client.post("/api/diagnoses", json={"dataset": ds, "noise_mm": 0.02})
    j = _wait(client, "diagnoses", r.json()["id"])
    rep = j["result"]["report"]
    assert len(rep["holdout_pose_ids"]) == rep["data"]["holdout_poses"] > 0


def test_poseset_with_repeated_configurations(client):
    """Issue 10: a pose set can revisit configurations spread over the collection (ISO 9283 repeatability), as
    `cockpit poses --repeats` does, so that a data set measured from the page can measure the repeatability; the
    revisits are named after their pose (4r1, 4r2) in the poses, the pose file and the measured dataset."""
    r = client.post("/api/posesets", json={"count": 20, "seed": 3, "repeats": 3})
    assert r.status_code == 201, r.text
    ps = r.json()
    ids = [p["pose"] for p in ps["poses"]]
    assert ps["count"] == 26 and ps["revisits"] == 6 and sum("r" in i for i in ids) == 6 and len(set(ids)) == 26
    by_id = {p["pose"]: p["joints"] for p in ps["poses"]}
    assert all(by_id[i] == by_id[i.split("r")[0]] for i in ids if "r" in i)
    csv_ids = [ln.split(",")[0] for ln in client.get(f"/api/posesets/{ps['id']}/csv").text.splitlines()[1:] if ln]
    assert csv_ids == ids
    plain = client.post("/api/posesets", json={"count": 20, "seed": 3}).json()  # default: none (as before)
    assert plain["count"] == 20 and plain["revisits"] == 0
    assert client.post("/api/posesets", json={"count": 20, "repeats": -1}).status_code == 422


def test_measurement_errors_and_scene_headless(client):
    assert client.post("/api/measurements", json={"poseset": "nope"}).status_code == 404
    assert client.get("/api/measurements/nope").status_code == 404
    r = client.post("/api/scene/focus", json={"kind": "pose", "joints": {"q1": 10}})
    assert r.status_code == 409 and "headless" in r.text


def test_token_is_checked_on_every_api_call(tmp_path):
    with pytest.raises(CockpitError, match="binding 0.0.0.0 needs a token"):
        create_app(Settings(data_dir=tmp_path, headless=True, host="0.0.0.0"))
    app = create_app(Settings(data_dir=tmp_path, headless=True, host="0.0.0.0", token="s3cret"))
    with TestClient(app, base_url=LOOPBACK) as c:
        assert c.get("/api/health").status_code == 401
        assert c.get("/api/health", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/api/health", headers={"Authorization": "Bearer s3cret"}).json() == {"status": "ok"}
        assert c.get("/api/robots", headers={"X-Cockpit-Token": "s3cret"}).status_code == 200
        assert c.post("/api/posesets", json={"count": 3}).status_code == 401
        # ?token= is for the page only: it sets an HttpOnly cookie that the page's links carry; never on the API
        assert c.get("/api/datasets?token=s3cret").status_code == 401
        assert c.get("/?token=wrong").status_code == 200 and "cockpit_token" not in c.cookies
        page = c.get("/?token=s3cret")
        assert "HttpOnly" in page.headers["set-cookie"] and "SameSite=strict" in page.headers["set-cookie"]
        assert c.get("/api/datasets").status_code == 200  # the cookie the page got
        c.cookies.clear()
        assert c.get("/api/datasets").status_code == 401
        odd = {"X-Cockpit-Token": "s3crét".encode("latin-1")}
        assert c.get("/api/health", headers=odd).status_code == 401  # a non-ASCII token: 401, not 500


def test_restart_loses_nothing_and_interrupted_jobs_fail(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, headless=True))
    with TestClient(app, base_url=LOOPBACK) as c:
        ps = c.post("/api/posesets", json={"count": 30, "seed": 1}).json()
        j = _wait(c, "measurements", c.post("/api/measurements", json={"poseset": ps["id"]}).json()["id"])
        ds = j["result"]["dataset"]
        cal = _wait(c, "calibrations", c.post("/api/calibrations", json={"dataset": ds, "model": "rigid"}).json()["id"])
    # a job that was running when the server died
    store = Store(tmp_path)
    ghost = store.add_job("calibration", {"dataset": ds})
    store.update_job(ghost, status="running", progress=0.4)
    store.close()
    app2 = create_app(Settings(data_dir=tmp_path, headless=True))
    with TestClient(app2, base_url=LOOPBACK) as c:
        assert c.get(f"/api/posesets/{ps['id']}").json()["summary"]["count"] == 30
        assert c.get(f"/api/datasets/{ds}").json()["n_poses"] == j["result"]["poses"]
        again = c.get(f"/api/calibrations/{cal['id']}").json()
        assert again["status"] == "done" and again["result"] == cal["result"]
        g = c.get(f"/api/calibrations/{ghost}").json()
        assert g["status"] == "failed" and "interrupted" in g["error"] and "result" not in g


def test_add_a_robot_from_urdf_and_cell(client):
    from kinematics.robot import ROBOTS_DIR

    urdf = (ROBOTS_DIR / "kr360_rail.urdf").read_bytes()
    cell = (ROBOTS_DIR / "kr360-rail.toml").read_text().replace('name = "kr360-rail"', 'name = "my-kr360"')
    r = client.post("/api/robots", files={"cell": ("mine.toml", cell.encode()), "urdf": ("kr360_rail.urdf", urdf)})
    assert r.status_code == 201, r.text
    assert r.json()["name"] == "my-kr360" and r.json()["custom"]
    assert "my-kr360" in [x["name"] for x in client.get("/api/robots").json()]
    vol = client.get("/api/robots/my-kr360/volume").json()["volume"]
    assert len(vol) == 6
    ps = client.post("/api/posesets", json={"robot": "my-kr360", "count": 10})
    assert ps.status_code == 201 and ps.json()["robot"] == "my-kr360"
    j = _wait(client, "measurements", client.post("/api/measurements", json={"poseset": ps.json()["id"]}).json()["id"])
    assert j["status"] == "done" and client.get(f"/api/datasets/{j['result']['dataset']}").json()["robot"] == "my-kr360"
    ur = client.get("/api/robots/ur10-tmac/volume").json()["volume"]
    assert ur[3] > ur[0] and abs(ur[0]) < 2000


@pytest.mark.parametrize("cell,urdf,text", [
    ("name = [", None, "mine.toml: not a valid TOML cell file"),
    ('name = "kr360-rail"\nurdf = "x.urdf"', b"<robot/>", "'kr360-rail' is a built-in robot"),
    ('name = "bad name!"\nurdf = "x.urdf"', b"<robot/>", "'name' must be 1–64 letters"),
    ('name = "r1"\nurdf = "../../etc/x.urdf"', b"<robot/>", "'urdf' must be a plain file name"),
    ('name = "r1"\nurdf = "x.urdf"\nbase_link = "a"\ntool_link = "b"\ntargets = []', None,
     "names the URDF 'x.urdf': upload it with the cell file"),
    ('name = "r1"\nurdf = "x.urdf"\nbase_link = "a"\ntool_link = "b"\ntargets = []', b"<robot name='r'/>",
     "mine.toml: link 'a' is not in x.urdf"),
])
def test_add_robot_errors(client, cell, urdf, text):
    files = {"cell": ("mine.toml", cell.encode())}
    if urdf is not None:
        files["urdf"] = ("x.urdf", urdf)
    r = client.post("/api/robots", files=files)
    assert r.status_code == 422 and text in r.json()["detail"], r.text
    assert [x["name"] for x in client.get("/api/robots").json()] == ["kr360-rail", "ur10-tmac", "tiago-hand"]
    assert client.get("/api/robots/nope/volume").status_code == 404


def test_openapi_documents_every_response(client):
    """Every route has a response schema for its success and documents its errors; 422 is one declared shape."""
    spec = client.get("/openapi.json").json()
    assert len(spec["paths"]) >= 20
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            ok = [s for s in op["responses"] if s.startswith("2")]
            assert ok, (method, path)
            content = op["responses"][ok[0]]["content"]
            assert any(c.get("schema") for c in content.values()), (method, path, content)
            assert "401" in op["responses"]
            if path != "/api/health":
                assert {"404", "422"} <= set(op["responses"]), (method, path)
    v = spec["components"]["schemas"]["ValidationBody"]["properties"]["detail"]
    assert {"array", "string"} == {x.get("type") for x in v["anyOf"]}
    assert "409" in spec["paths"]["/api/calibrations/{jid}"]["delete"]["responses"]
    assert "413" in spec["paths"]["/api/datasets"]["post"]["responses"]


def test_one_status_per_library_error(client, measured):
    """The same library error gives the same status on every route: a spec error is 422 with its message."""
    _, ds = measured
    for path in ("/api/calibrations", "/api/diagnoses"):
        r = client.post(path, json={"dataset": ds, "model": "rigid+bogus"})
        assert r.status_code == 422 and "unknown effect 'bogus'" in r.json()["detail"]
    r = client.post("/api/posesets", json={"count": "many"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "count"]
    assert set(r.json()["detail"][0]) == {"loc", "msg", "type"}


def test_dataset_of_another_robot_is_refused_up_front(client, measured):
    _, ds = measured
    for path in ("/api/calibrations", "/api/diagnoses"):
        r = client.post(path, json={"dataset": ds, "robot": "ur10-tmac", "model": "rigid"})
        assert r.status_code == 422, r.text
        assert r.json()["detail"] == (f"dataset {ds} was measured on 'kr360-rail', not on 'ur10-tmac': choose its "
                                      "robot or another dataset")
    assert client.get("/api/calibrations").json() == [] and client.get("/api/diagnoses").json() == []


def test_a_re_uploaded_robot_serves_the_new_model(client):
    """Issue 11 #12: the same name uploaded again with another TCP → the server uses the new file at once."""
    from kinematics.robot import ROBOTS_DIR

    urdf = (ROBOTS_DIR / "kr360_rail.urdf").read_bytes()
    cell = (ROBOTS_DIR / "kr360-rail.toml").read_text().replace('name = "kr360-rail"', 'name = "my-kr360"')
    tcp = {r["name"]: r["tcp_mm"] for r in client.get("/api/robots").json()}["kr360-rail"]
    head, _, tail = cell.partition("[tcp]")
    moved = head + "[tcp]\nposition_mm = [500, 0, 10]\n" + tail.split("\n", 2)[2]
    assert moved != cell
    for text, want in ((cell, tcp), (moved, [500.0, 0.0, 10.0])):
        r = client.post("/api/robots", files={"cell": ("c.toml", text.encode()), "urdf": ("kr360_rail.urdf", urdf)})
        assert r.status_code == 201 and r.json()["tcp_mm"] == want
        listed = {x["name"]: x for x in client.get("/api/robots").json()}["my-kr360"]
        assert listed["tcp_mm"] == want
        assert client.app.state.cockpit.registry.get("my-kr360").T_flange_tcp[:3, 3].tolist() == [v / 1000 for v in want]


def test_pose_sets_are_bounded_and_large_ones_are_jobs(client):
    """Issue 11 #7: a request within limits is answered (201); past them a 422 says how many fit; the job form
    computes a larger set with progress and can be cancelled."""
    r = client.post("/api/posesets", json={"count": 5000, "method": "optimal", "model": "full"})
    assert r.status_code == 422
    assert r.json()["detail"] == ("an optimal pose set of 5000 poses for model 'full' (373 parameters) is too large to "
                                  "compute in one request: at most 23 poses")
    r = client.post("/api/posesets", json={"count": 150, "method": "optimal"})
    assert r.status_code == 422 and r.json()["detail"].endswith(
        "at most 99 poses: ask for it as a job (POST /api/poseset-jobs, with progress and cancel) or use fewer poses")
    assert client.post("/api/posesets", json={"count": 2001}).json()["detail"] == (
        "a random pose set has at most 2000 poses, got 2001")
    assert client.post("/api/poseset-jobs", json={"count": 5000, "method": "optimal", "model": "full"}
                       ).status_code == 422
    job = client.post("/api/poseset-jobs", json={"count": 12, "method": "optimal", "seed": 4})
    assert job.status_code == 202
    j = _wait(client, "poseset-jobs", job.json()["id"])
    assert j["status"] == "done" and j["result"]["count"] == 12, j
    ps = client.get(f"/api/posesets/{j['result']['poseset']}").json()
    assert ps["summary"]["method"] == "optimal" and len(ps["csv"].splitlines()) == 13
    big = client.post("/api/poseset-jobs", json={"count": 400, "method": "optimal"}).json()["id"]
    for _ in range(400):
        if client.get(f"/api/poseset-jobs/{big}").json()["status"] == "running":
            break
        time.sleep(0.05)
    assert client.delete(f"/api/poseset-jobs/{big}").json()["status"] == "cancelling"
    assert _wait(client, "poseset-jobs", big)["status"] == "cancelled"
    assert [p["id"] for p in client.get("/api/posesets").json()] == [ps["id"]]


def test_no_job_message_carries_a_traceback(client, measured):
    """Issue 12 #4: every job kind fed a failing input ends `failed` with a sentence, never a traceback or repr."""
    store = client.app.state.cockpit.store  # inputs that pass the checks up front but fail in the job
    broken = store.add_poseset("kr360-rail", {}, {"count": 1}, "pose,e1,q1,q2,q3,q4,q5,q6\n1,abc,0,0,0,0,0,0\n")
    bad = store.add_dataset("kr360-rail", "bad.csv", 1, 1, "upload", "pose,e1,q1,q2,q3,q4,q5,q6,smr,x,y,z\n1,0,0\n")
    # a stored file the parser refuses is a 422 for the diagnosis before any job (check_diagnosis_data)
    r = client.post("/api/diagnoses", json={"dataset": bad})
    assert r.status_code == 422 and "3 fields, but the header has 12" in r.json()["detail"], r.text
    rows = "".join(f"{p},{p * 100},{p},{-p},{2 * p},0,{p},0,{t},{p + k},{k},{p}\n" for p in range(1, 5)
                   for k, t in enumerate(("S1", "S2", "S3")))
    few = store.add_dataset("kr360-rail", "few.csv", 4, 12, "upload", "pose,e1,q1,q2,q3,q4,q5,q6,smr,x,y,z\n" + rows)
    r = client.post("/api/diagnoses", json={"dataset": few, "model": "seed", "noise_mm": 0.02})  # too few: at once
    assert r.status_code == 422 and "identifiable parameters" in r.json()["detail"], r.text
    # x, y, z in metres: passes the checks up front, the fit itself fails in the job (absurd RMS, the unit hint)
    lines = client.get(f"/api/datasets/{measured[1]}/csv").text.splitlines()
    head = [ln for ln in lines if ln and not ln.startswith("#")][0].split(",")
    ix = [head.index(c) for c in ("x", "y", "z")]
    metres = "\n".join(ln if ln.startswith("#") or ln.startswith("pose") or not ln else ",".join(
        f"{float(v) / 1000:.9f}" if i in ix else v for i, v in enumerate(ln.split(","))) for ln in lines) + "\n"
    m_ds = store.add_dataset("kr360-rail", "metres.csv", 50, 100, "upload", metres)
    runs = [("measurements", {"poseset": broken}), ("calibrations", {"dataset": bad, "model": "seed"}),
            ("diagnoses", {"dataset": m_ds, "model": "rigid", "noise_mm": 0.02})]
    # an unreachable volume is refused up front by the job form too (issue 27 #13), never a failed job later
    r = client.post("/api/poseset-jobs", json={"count": 50, "volume": [0, -9000, 0, 10, -8990, 10]})
    assert r.status_code == 422 and "only 0 of 50 poses" in r.json()["detail"], r.text
    for path, body in runs:
        r = client.post(f"/api/{path}", json=body)
        assert r.status_code == 202, (path, r.text)
        j = _wait(client, path, r.json()["id"])
        assert j["status"] == "failed", (path, j)
        for text in (j["error"], j["message"]):
            assert text and "Traceback" not in text and 'File "' not in text
            assert not any(f"{e}(" in text or f"{e}:" in text for e in (
                "IndexError", "KeyError", "ValueError", "TypeError", "LinAlgError", "AttributeError")), (path, text)
