"""Request checks every port of the server shares: the Host header against the names the server is bound to
(DNS rebinding), the Origin of every state-changing request (cross-site requests), and the response headers that
keep the page's script its own (Content-Security-Policy: no inline script, no plugins, framed only by itself).

A pure ASGI middleware (no per-request thread hop): it answers 400 for a foreign Host and 403 for a foreign
Origin before any route runs, for HTTP and for websockets (the 3D scene's proxy) alike.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from starlette.types import ASGIApp, Message, Receive, Scope, Send

LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
WILDCARDS = ("0.0.0.0", "::", "")
SAFE_METHODS = ("GET", "HEAD", "OPTIONS")
PAGE_CSP = ("default-src 'self'; script-src 'self'{extra}; style-src 'self' 'unsafe-inline'; img-src 'self' data: "
            "blob:; connect-src 'self'; frame-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
            "frame-ancestors 'self'")
"""The page's policy: script only from this server's files (``'unsafe-inline'`` never), styles may be inline
(chart libraries set them), frames only from this server (the 3D scene is proxied under /scene/)."""
SCENE_CSP = "frame-ancestors 'self'; object-src 'none'; base-uri 'none'"
"""viser's client is one HTML file with its script inline: its own document may run it, but only inside the page."""


HOST = re.compile(r"^(?:\[(?P<v6>[0-9a-f:.]+)\]|(?P<name>[a-z0-9_.-]+))(?::[0-9]{1,5})?$")
"""A Host header value: a name or an address, an IPv6 address in brackets, an optional port; nothing else (no
``user@``, no path, no spaces)."""


def host_name(host: str) -> str:
    """The name part of a Host header value: ``[::1]:8000`` → ``::1``, ``Localhost:80`` → ``localhost``; ``""``
    for a value that is not a host and port (``127.0.0.1:8000@evil``), which no server is bound to."""
    m = HOST.match(host.strip().lower())
    return "" if m is None else m.group("v6") or m.group("name")


def allowed_names(bound: str, extra: Iterable[str] = ()) -> frozenset[str] | None:
    """The Host names a server bound to ``bound`` answers to; None: any (a wildcard bind without ``extra``, where
    the token is the guard)."""
    names = {n.lower() for n in extra}
    if bound in WILDCARDS:
        return frozenset(names | set(LOOPBACK_NAMES)) if names else None
    return frozenset(names | set(LOOPBACK_NAMES) | {bound.lower()})


def inline_script_hashes(html: Path) -> tuple[str, ...]:
    """CSP hashes of the inline scripts of one of our own static pages (the docs page renders /openapi.json)."""
    try:
        text = html.read_text(encoding="utf-8")
    except OSError:
        return ()
    return tuple(base64.b64encode(hashlib.sha256(m.encode()).digest()).decode()
                 for m in re.findall(r"<script>(.*?)</script>", text, re.S))


def _headers(scope: Scope) -> dict[str, str]:
    return {k.decode("latin-1"): v.decode("latin-1") for k, v in scope.get("headers", ())}


def same_origin(origin: str, host: str) -> bool:
    """``Origin`` names the server the request came to (scheme://host[:port] against the Host header)."""
    if origin == "null":
        return False
    parts = urlsplit(origin)
    if parts.scheme not in ("http", "https", "ws", "wss") or not parts.netloc:
        return False
    return parts.netloc.lower() == host.strip().lower()


class Guard:
    """ASGI middleware: Host and Origin checks, security headers (see the module docstring)."""

    def __init__(self, app: ASGIApp, names: frozenset[str] | None, docs_script_hashes: tuple[str, ...] = ()):
        self.app = app
        self.names = names
        extra = "".join(f" 'sha256-{h}'" for h in docs_script_hashes)
        self.page_csp = PAGE_CSP.format(extra="").encode()
        self._methods: list[tuple[re.Pattern[str], set[str]]] | None = None  # API path → methods, from OpenAPI
        self.docs_csp = PAGE_CSP.format(extra=extra).encode()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        h = _headers(scope)
        host = h.get("host", "")
        name = host_name(host)
        if (self.names is not None and name not in self.names) or (host and not name):
            await self._refuse(scope, send, 400, f"Host {host!r} is not a name this server is bound to")
            return
        changes = scope["type"] == "websocket" or scope.get("method", "GET") not in SAFE_METHODS
        origin = h.get("origin")
        if changes and origin is not None and not same_origin(origin, host):
            await self._refuse(scope, send, 403, f"Origin {origin!r} may not change this server's state")
            return
        if scope["type"] == "websocket":
            await self.app(scope, receive, send)
            return
        if scope.get("method") == "OPTIONS" and await self._options(scope, send):
            return
        path = scope.get("path", "")
        csp = SCENE_CSP.encode() if path.startswith("/scene") else self.docs_csp if path == "/docs" else self.page_csp

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), (b"x-content-type-options", b"nosniff"),
                                      (b"content-security-policy", csp), (b"referrer-policy", b"same-origin")]
            await send(message)
        await self.app(scope, receive, with_headers)

    async def _options(self, scope: Scope, send: Send) -> bool:
        """``OPTIONS`` of an API path: 204 with ``Allow`` naming every method its routes take (Starlette answers
        405 naming the first route's only). False: the path is not one of the API's (the app answers)."""
        if self._methods is None:
            app: Any = scope.get("app")
            paths = app.openapi().get("paths", {}) if hasattr(app, "openapi") else {}
            self._methods = [(re.compile("^" + re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(p)) + "$"),
                              {m.upper() for m in ops} | ({"HEAD"} if "get" in ops else set()))
                             for p, ops in paths.items()]
        methods = set().union(*(m for rx, m in self._methods if rx.match(scope.get("path", ""))))
        if not methods:
            return False
        allow = ", ".join(sorted(methods | {"OPTIONS"})).encode()
        await send({"type": "http.response.start", "status": 204, "headers": [(b"allow", allow)]})
        await send({"type": "http.response.body", "body": b""})
        return True

    @staticmethod
    async def _refuse(scope: Scope, send: Send, status: int, detail: str) -> None:
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
            return
        body = json.dumps({"detail": detail}).encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})
