"""Issue 27 #4: viser's own port answers only the /scene/ relay (a per-start secret it adds): a page of another
site or a local process reaching it directly gets 403, with or without a token; through /scene/ the scene works."""

from __future__ import annotations

import asyncio
import socket
import urllib.error
import urllib.request

import pytest
import viser
from fastapi.testclient import TestClient

from app.server import Settings, create_app

PROTOCOL = f"viser-v{viser.__version__}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("d"), viser_port=_free_port(), token="t0ken"))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        yield c, int(app.state.cockpit.scene.server.get_port())


def test_viser_page_on_its_own_port_is_refused(scene):
    _, port = scene
    with pytest.raises(urllib.error.HTTPError) as exc:
        urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10)
    assert exc.value.code == 403
    assert exc.value.read().decode() == "the 3D scene is reached through the cockpit's /scene/ (behind its token)\n"


@pytest.mark.parametrize("headers", [{"Origin": "http://evil.example"}, {"X-Cockpit-Token": "t0ken"}, {}])
def test_viser_websocket_on_its_own_port_is_refused(scene, headers):
    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidStatus

    _, port = scene

    async def attempt() -> int:
        try:
            async with connect(f"ws://127.0.0.1:{port}/", subprotocols=[PROTOCOL], additional_headers=headers,
                               open_timeout=10) as ws:
                await ws.recv()
                return 101
        except InvalidStatus as exc:
            return exc.response.status_code

    assert asyncio.run(attempt()) == 403


def test_the_relay_still_serves_the_scene(scene):
    c, _ = scene
    page = c.get("/scene/", headers={"X-Cockpit-Token": "t0ken"})
    assert page.status_code == 200 and "<html" in page.text.lower()
    assert c.get("/scene/").status_code == 401
    with c.websocket_connect("ws://127.0.0.1:8000/scene", subprotocols=[PROTOCOL],
                             headers={"X-Cockpit-Token": "t0ken", "Origin": "http://127.0.0.1:8000"}) as ws:
        assert len(ws.receive_bytes()) > 0  # viser's scene state, relayed
