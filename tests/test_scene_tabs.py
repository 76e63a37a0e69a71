"""Each browser tab has its own 3D scene (issue 22 #4), without a browser: viser clients connect through the
cockpit's relay naming their tab (``/scene?tab=ID``, as the page's scene frame does), and ``?client=ID`` on
``/api/scene/*`` reaches that tab's scene only; a malformed id is refused (422), one with no scene connected is
a conflict (409), and a tab that disconnects frees its scene. (tests/test_first_hour_page.py drives two real
tabs: a calibration's vectors in one, another robot in the other.)"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import msgspec
import pytest
import viser
from fastapi.testclient import TestClient
from test_scene_proxy import PROTOCOL, WS, _free_port
from viser._messages import ViewerCameraMessage

from app.server import Settings, create_app

TOKEN = "tabs-s3cret"
HEADERS = {"X-Cockpit-Token": TOKEN}
A, B = "tab-aaaaaa", "tab-bbbbbb"


@pytest.fixture()
def client(tmp_path) -> Iterator[TestClient]:
    app = create_app(Settings(data_dir=tmp_path, token=TOKEN, viser_port=_free_port()))
    with TestClient(app, base_url="http://127.0.0.1:8000", headers=HEADERS) as c:
        yield c


@contextlib.contextmanager
def tab(c: TestClient, tab_id: str) -> Iterator[None]:
    """A viser client of the tab ``tab_id`` connected through the relay, as the page's frame connects: viser
    counts a client as connected once it has sent its camera."""
    camera = ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(3.0, 3.0, 3.0), fov=1.0, near=0.01, far=100.0,
                                 image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))
    with c.websocket_connect(f"{WS}?tab={tab_id}", subprotocols=[PROTOCOL], headers=HEADERS) as ws:
        assert ws.accepted_subprotocol == f"viser-v{viser.__version__}"
        ws.send_bytes(msgspec.msgpack.encode(camera.as_serializable_dict()))
        yield


def state(c: TestClient, tab_id: str, timeout: float = 30.0) -> dict:
    """The tab's scene state, once its scene is built (409 until its client has connected)."""
    t_end = time.time() + timeout
    while (r := c.get(f"/api/scene/state?client={tab_id}")).status_code == 409 and time.time() < t_end:
        assert "not connected" in r.json()["detail"]
        time.sleep(0.1)
    assert r.status_code == 200, r.text
    return r.json()


def test_client_ids_are_checked(client):
    c = client
    for bad in ("short", "x" * 65, "tab%20id", "tab/../x", "<script>"):
        assert c.get(f"/api/scene/state?client={bad}").status_code == 422, bad
        assert c.post(f"/api/scene/focus?client={bad}", json={"kind": "clear"}).status_code == 422, bad
    for unknown in ("abcdef", "nobody-connected-0123"):
        r = c.get(f"/api/scene/state?client={unknown}")
        assert r.status_code == 409 and r.json()["detail"] == f"client {unknown}: its 3D scene is not connected (yet)"
        r = c.post(f"/api/scene/focus?client={unknown}", json={"kind": "robot", "id": "ur10-tmac"})
        assert r.status_code == 409 and "not connected" in r.json()["detail"]


def test_two_tabs_have_their_own_scenes_and_a_closed_tab_frees_its_own(client):
    c = client
    vol = c.get("/api/robots/kr360-rail/volume").json()["volume"]
    ps = c.post("/api/posesets", json={"robot": "kr360-rail", "volume": vol, "count": 8, "seed": 2}).json()
    with tab(c, A):
        with tab(c, B):
            a0, b0 = state(c, A), state(c, B)
            assert a0["robot"] == b0["robot"] == "kr360-rail"
            assert c.post(f"/api/scene/focus?client={A}", json={"kind": "poseset", "id": ps["id"]}).status_code == 200
            assert c.post(f"/api/scene/focus?client={B}", json={"kind": "robot", "id": "ur10-tmac"}).status_code == 200
            a, b = state(c, A), state(c, B)
            assert a["robot"] == "kr360-rail" and a["framing"] == a0["framing"]  # B's robot is not A's
            assert b["robot"] == "ur10-tmac" and b["framing"] != a["framing"]
            # clearing B's scene leaves A's as it was
            assert c.post(f"/api/scene/focus?client={B}", json={"kind": "clear"}).status_code == 200
            assert state(c, A) == a
        # B's tab closed: its scene is freed, A's stays
        t_end = time.time() + 10
        while c.get(f"/api/scene/state?client={B}").status_code != 409 and time.time() < t_end:
            time.sleep(0.1)
        r = c.get(f"/api/scene/state?client={B}")
        assert r.status_code == 409 and "not connected" in r.json()["detail"]
        assert state(c, A) == a
        assert len(c.app.state.cockpit.scene.tabs) == 1  # type: ignore[attr-defined]
    # no request named the server-wide scene: nothing was drawn for every client
    assert c.app.state.cockpit.scene._shared is None  # type: ignore[attr-defined]
