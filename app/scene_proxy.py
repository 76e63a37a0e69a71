"""The 3D scene through the API's port: viser listens on 127.0.0.1 only, and ``/scene/`` (its page) and the
``/scene`` websocket are relayed to it behind the same token and Origin checks as the API (issue 11 #4).

viser's client opens its websocket at its own page's URL (``/scene/`` → ``ws://HOST/scene``), so nothing in
viser needs to know it is proxied.
"""

from __future__ import annotations

import asyncio
import urllib.error
import urllib.request

from fastapi import APIRouter, Depends, Response, WebSocket
from fastapi.concurrency import run_in_threadpool

from .errors import Conflict
from .routes.deps import TOKEN_COOKIE, CockpitDep, check_token, token_ok

router = APIRouter(include_in_schema=False)
MAX_MESSAGE = 50 * 1024 * 1024  # viser's own websocket limit


def _port(cockpit: CockpitDep) -> int:
    if cockpit.scene is None:
        raise Conflict("the server is headless: no 3D scene")
    return int(cockpit.scene.server.get_port())


def _fetch(url: str) -> tuple[int, str, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=10) as r:  # loopback only: the URL is ours, not the request's
            return r.status, r.headers.get("Content-Type", "application/octet-stream"), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, "text/plain", b"not found"


@router.get("/scene/{path:path}", dependencies=[Depends(check_token)])
async def scene_file(cockpit: CockpitDep, path: str) -> Response:
    segments = [s for s in path.split("/") if s not in ("", ".")]
    if any(s == ".." or not s.replace(".", "").replace("-", "").replace("_", "").isalnum() for s in segments):
        return Response("not found", status_code=404, media_type="text/plain")
    status, media, body = await run_in_threadpool(_fetch, f"http://127.0.0.1:{_port(cockpit)}/{'/'.join(segments)}")
    return Response(body, status_code=status, media_type=media, headers={"Cache-Control": "no-store"})


@router.websocket("/scene")
async def scene_socket(ws: WebSocket) -> None:
    import websockets
    from websockets.asyncio.client import connect
    from websockets.typing import Subprotocol

    cockpit = ws.app.state.cockpit
    settings = cockpit.settings
    given = ws.headers.get("x-cockpit-token") or ws.cookies.get(TOKEN_COOKIE)
    if (settings.token and not token_ok(given, settings.token)) or cockpit.scene is None:
        await ws.close(code=1008)
        return
    protocols = [Subprotocol(p.strip()) for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    try:
        upstream = await connect(f"ws://127.0.0.1:{_port(cockpit)}/", subprotocols=protocols or None,
                                 max_size=MAX_MESSAGE, compression=None, open_timeout=5)
    except (TimeoutError, OSError, websockets.exceptions.WebSocketException):
        await ws.close(code=1011)
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def down() -> None:
        async for m in upstream:
            await (ws.send_bytes(m) if isinstance(m, bytes) else ws.send_text(m))

    async def up() -> None:
        while True:
            m = await ws.receive()
            if m["type"] == "websocket.disconnect":
                return
            data = m.get("bytes") if m.get("bytes") is not None else m.get("text")
            if data is not None:
                await upstream.send(data)

    tasks = [asyncio.ensure_future(down()), asyncio.ensure_future(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        await upstream.close()
        try:
            await ws.close()
        except RuntimeError:
            pass  # already closed by the client
