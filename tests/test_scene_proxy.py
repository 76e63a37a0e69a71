"""The 3D scene obeys the token: viser listens on loopback only and is reached through the API's port (issue 11 #4)."""

import socket

import pytest
import viser
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.server import Settings, create_app

WS = "ws://127.0.0.1:8000/scene"  # the test client's websockets ignore base_url
PROTOCOL = f"viser-v{viser.__version__}"  # viser's client announces its version as the subprotocol


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> set[str]:
    """Local addresses listening on ``port`` (from /proc/net/tcp and tcp6)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if int(p, 16) == port and state == "0A":
                found.add(addr)
    return found


@pytest.fixture()
def scene_app(tmp_path):
    vport = _free_port()
    app = create_app(Settings(data_dir=tmp_path, host="0.0.0.0", token="s3cret", viser_port=vport))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        yield c, app.state.cockpit.scene.server.get_port()


def test_viser_listens_on_loopback_only_and_is_proxied_behind_the_token(scene_app):
    c, vport = scene_app
    assert _listening(vport) == {"0100007F"}  # 127.0.0.1, whatever --host says
    assert c.get("/api/cell", headers={"X-Cockpit-Token": "s3cret"}).json()["scene_url"] == "/scene/"
    assert c.get("/scene/").status_code == 401
    page = c.get("/scene/", headers={"X-Cockpit-Token": "s3cret"})
    assert page.status_code == 200 and "<title>Viser</title>" in page.text
    assert "script-src" not in page.headers["content-security-policy"]  # viser's inline client may run in its frame
    assert c.get("/scene/../../etc/passwd", headers={"X-Cockpit-Token": "s3cret"}).status_code in (404, 401)


def test_the_scene_websocket_needs_the_token_and_our_origin(scene_app):
    c, _ = scene_app
    with pytest.raises(WebSocketDisconnect):
        with c.websocket_connect(WS, subprotocols=[PROTOCOL]) as ws:
            ws.receive_bytes()
    with pytest.raises(WebSocketDisconnect):
        with c.websocket_connect(WS, headers={"X-Cockpit-Token": "s3cret", "Origin": "http://evil.example"}):
            pass
    cookie = c.get("/?token=s3cret").headers["set-cookie"].split(";")[0]  # the page's cookie, as the frame carries it
    with c.websocket_connect(WS, subprotocols=[PROTOCOL],
                             headers={"Origin": "http://127.0.0.1:8000", "Cookie": cookie}) as ws:
        assert ws.accepted_subprotocol == PROTOCOL
        first = ws.receive_bytes()  # viser's scene messages (msgpack) come through the proxy
        assert len(first) > 0
