"""A bounded schemathesis run against the app with the token on and a valid data set stored: every generated
request (schema-valid and schema-violating) gets an answer that /openapi.json declares — 0 server errors, 0
schema violations (issue 11, "Done when"). Bounded: a few examples per operation, small pose-set limits."""

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from app import services
from app.server import Settings, create_app

TOKEN = "fuzz-token"
AUTH = {"X-Cockpit-Token": TOKEN}
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """The app with a measured data set, a pose set and a finished calibration in its store."""
    mp = pytest.MonkeyPatch()
    mp.setattr(services, "MAX_RANDOM_POSES", 40)  # keep generated pose sets small: the run stays bounded
    mp.setattr(services, "POSESET_WORK", {"request": 2e7, "job": 4e7})
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("fuzz"), headless=True, token=TOKEN, workers=1,
                                allowed_hosts=("testserver", "localhost")))  # the ASGI client's Host
    with TestClient(app, base_url="http://127.0.0.1:8000", headers=AUTH) as c:
        ps = c.post("/api/posesets", json={"count": 30, "seed": 1}).json()
        m = c.post("/api/measurements", json={"poseset": ps["id"]}).json()
        ds = _wait(c, f"/api/measurements/{m['id']}")["result"]["dataset"]
        cal = c.post("/api/calibrations", json={"dataset": ds, "model": "rigid"}).json()
        assert _wait(c, f"/api/calibrations/{cal['id']}")["status"] == "done"
        yield {"app": app, "poseset": ps["id"], "dataset": ds, "calibration": cal["id"]}
    mp.undo()


def _wait(c, path):
    import time

    for _ in range(600):
        j = c.get(path).json()
        if j["status"] in ("done", "failed", "cancelled"):
            return j
        time.sleep(0.1)
    raise AssertionError(path)


@pytest.fixture(scope="module")
def api_schema(stored):
    return schemathesis.openapi.from_asgi("/openapi.json", stored["app"])


schema = schemathesis.pytest.from_fixture("api_schema")


@pytest.mark.slow
@schema.parametrize()
@settings(max_examples=6, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
def test_every_generated_request_gets_a_declared_answer(case):
    case.call_and_validate(headers=AUTH, checks=CHECKS)


def test_stored_records_answer_as_declared(stored, api_schema):
    """The real records (not only 404s for generated ids) validate against their response schemas."""
    ids = {"pid": stored["poseset"], "did": stored["dataset"], "jid": stored["calibration"]}
    paths = [("/api/posesets/{pid}", {"pid"}), ("/api/posesets/{pid}/csv", {"pid"}), ("/api/datasets/{did}", {"did"}),
             ("/api/datasets/{did}/csv", {"did"}), ("/api/datasets/{did}/nominal", {"did"}),
             ("/api/calibrations/{jid}", {"jid"}), ("/api/calibrations", set()), ("/api/datasets", set()),
             ("/api/posesets", set()), ("/api/robots", set()), ("/api/cell", set())]
    for path, params in paths:
        case = api_schema[path]["GET"].Case(path_parameters={k: ids[k] for k in params})
        r = case.call_and_validate(headers=AUTH, checks=CHECKS)
        assert r.status_code == 200, (path, r.text[:200])
