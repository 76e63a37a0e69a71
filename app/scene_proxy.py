"""The 3D scene through the API's port: viser listens on 127.0.0.1 only, and ``/scene/`` (its page) and the
``/scene`` websocket are relayed to it behind the same token and Origin checks as the API (issue 11 #4). viser's
own port answers only the relay: every request must carry the per-start secret the relay adds (issue 27 #4).

viser's client opens its websocket at its own page's URL (``/scene/`` → ``ws://HOST/scene``), so nothing in
viser needs to know it is proxied. The page names its tab in that URL (``/scene/?websocket=ws://HOST/scene?tab=ID``,
viser's own parameter): the relay passes the id on to viser's port in a header, where the scene's connect callback
reads it (``app/scene/clients.py``) and gives that client a scene of its own (issue 22 #4).
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

from fastapi import APIRouter, Depends, Response, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool

from .errors import Conflict
from .routes.deps import TOKEN_COOKIE, CockpitDep, check_token, token_ok
from .scene.clients import CONNECTING_TAB, TAB_HEADER, tab_id

router = APIRouter(include_in_schema=False)
MAX_MESSAGE = 50 * 1024 * 1024  # viser's own websocket limit
SECRET_HEADER = "X-Cockpit-Scene-Secret"
"""The header with the per-start secret that the relay adds to every request it makes to viser's port."""
_GUARDING = threading.Lock()


class _Override:
    """A module seen with some attributes replaced (everything else is the module's own)."""

    def __init__(self, real: Any, **over: Any):
        self._real, self._over = real, over

    def __getattr__(self, name: str) -> Any:
        return self._over[name] if name in self._over else getattr(self._real, name)


@contextlib.contextmanager
def viser_guarded(secret: str) -> Iterator[None]:
    """While viser's server starts inside: its every request (page, files, websocket) must carry
    :data:`SECRET_HEADER` with ``secret``, else 403. Only this relay knows it (issue 27 #4: a browser page on any
    site, or a local process, reached viser's port directly: no token, no Origin check). viser has no hook for
    its handshake: its server module sees ``websockets.asyncio.server.serve`` with the check added in front of its
    own ``process_request``; a viser that does not start its server that way fails to start here."""
    import websockets.asyncio.server
    from viser.infra import _infra

    real_serve = websockets.asyncio.server.serve
    guarded: list[bool] = []

    def serve(viser_handler: Any, *args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        def check(connection: Any, request: Any) -> Any:
            if not token_ok(request.headers.get(SECRET_HEADER), secret):
                return connection.respond(http.HTTPStatus.FORBIDDEN, "the 3D scene is reached through the "
                                          "cockpit's /scene/ (behind its token)\n")
            return None if process_request is None else process_request(connection, request)
        async def handler(connection: Any) -> None:  # the tab the relay named, for the scene's connect callback
            CONNECTING_TAB.set(tab_id(connection.request.headers.get(TAB_HEADER)))
            await viser_handler(connection)

        guarded.append(True)
        return real_serve(handler, *args, process_request=check, **kwargs)

    ws = websockets
    with _GUARDING:
        _infra.websockets = _Override(ws, asyncio=_Override(  # type: ignore[assignment]
            ws.asyncio, server=_Override(ws.asyncio.server, serve=serve)))
        try:
            yield
        finally:
            _infra.websockets = ws
    if not guarded:
        raise RuntimeError("viser's server did not start through websockets.asyncio.server.serve: its port cannot "
                           "be guarded (see app/scene_proxy.py viser_guarded)")


def _port(cockpit: CockpitDep) -> int:
    if cockpit.scene is None:
        raise Conflict("the server is headless: no 3D scene")
    return int(cockpit.scene.server.get_port())


def _fetch(url: str, secret: str) -> tuple[int, str, bytes]:
    try:
        req = urllib.request.Request(url, headers={SECRET_HEADER: secret})
        with urllib.request.urlopen(req, timeout=10) as r:  # loopback only: the URL is ours, not the request's
            return r.status, r.headers.get("Content-Type", "application/octet-stream"), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, "text/plain", b"not found"


@router.get("/scene/{path:path}", dependencies=[Depends(check_token)])
async def scene_file(cockpit: CockpitDep, path: str) -> Response:
    segments = [s for s in path.split("/") if s not in ("", ".")]
    if any(s == ".." or not s.replace(".", "").replace("-", "").replace("_", "").isalnum() for s in segments):
        return Response("not found", status_code=404, media_type="text/plain")
    status, media, body = await run_in_threadpool(_fetch, f"http://127.0.0.1:{_port(cockpit)}/{'/'.join(segments)}",
                                                  cockpit.scene_secret)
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
    tab = tab_id(ws.query_params.get("tab"))  # the page's tab (issue 22 #4): its scene is its own; else shared
    try:
        upstream = await connect(f"ws://127.0.0.1:{_port(cockpit)}/", subprotocols=protocols or None,
                                 max_size=MAX_MESSAGE, compression=None, open_timeout=5,
                                 additional_headers={SECRET_HEADER: cockpit.scene_secret,
                                                     **({TAB_HEADER: tab} if tab else {})})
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
            if t.done() and not t.cancelled():
                t.exception()  # a page reloaded or closed: the relay's send failed; nothing to log
        await upstream.close()
        try:
            await ws.close()
        except (RuntimeError, WebSocketDisconnect):
            pass  # already closed by the client (a reload, a closed tab): a normal end, no traceback
