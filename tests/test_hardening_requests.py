"""Issue 27 #11, #12: the scene's joint values are checked; a Host header that is not a host and port is refused."""

from __future__ import annotations

import socket

import pytest
from fastapi.testclient import TestClient

from app.server import Settings, create_app


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("host", ["127.0.0.1:8000@evil", "127.0.0.1:8000@evil.example:80", "localhost:80/x",
                                  "127.0.0.1 :8000", "127.0.0.1:http"])
def test_host_with_more_than_a_name_and_port_is_refused(tmp_path, host):
    for s in (Settings(data_dir=tmp_path, headless=True),
              Settings(data_dir=tmp_path, headless=True, host="0.0.0.0", token="t")):  # any name, but a name
        with TestClient(create_app(s), base_url="http://127.0.0.1:8000") as c:
            r = c.get("/api/health", headers={"Host": host, "X-Cockpit-Token": "t"})
            assert (r.status_code, r.json()) == (400, {"detail": f"Host {host!r} is not a name this server is "
                                                                 "bound to"})
            assert c.get("/api/health", headers={"X-Cockpit-Token": "t"}).status_code == 200


@pytest.fixture(scope="module")
def scene_client(tmp_path_factory):
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("d"), viser_port=_free_port()))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        yield c


@pytest.mark.parametrize("joints,message", [
    ({"q1": 1e308}, "joints: q1 = 1e+308 deg is outside its limits [-185, 185] deg"),
    ({"e1": -5}, "joints: e1 = -5 mm is outside its limits [0, 4000] mm"),
    ({"nope": 1}, "joints: kr360-rail has no joint 'nope'; its joints: e1, q1, q2, q3, q4, q5, q6"),
])
def test_scene_focus_checks_joint_names_and_limits(scene_client, joints, message):
    r = scene_client.post("/api/scene/focus", json={"kind": "pose", "joints": joints})
    assert (r.status_code, r.json()) == (422, {"detail": message})


@pytest.mark.parametrize("value", ["NaN", "Infinity", "-Infinity"])
def test_scene_focus_refuses_non_finite_joint_values(scene_client, value):
    r = scene_client.post("/api/scene/focus", content=f'{{"kind": "pose", "joints": {{"q1": {value}}}}}',
                          headers={"Content-Type": "application/json"})
    assert r.status_code == 422
    assert [(d["loc"], d["msg"]) for d in r.json()["detail"]] == [(["body", "joints", "q1"],
                                                                    "Input should be a finite number")]
    assert scene_client.post("/api/scene/focus", json={"kind": "pose", "joints": {"q1": 10}}).status_code == 200
