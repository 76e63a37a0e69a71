"""The cockpit's web server: REST API (FastAPI) over the library, the browser page, and the 3D scene (viser).

``create_app(settings)`` builds the app from the routers of ``app/routes/`` (one per area) around one shared
``Cockpit`` (store, jobs, robots, cells, scene); ``run(settings)`` serves it with uvicorn. The viser scene runs on
its own port (it cannot mount into FastAPI) unless the server is headless; the page at / embeds it.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated

from fastapi import Depends, FastAPI, Query
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from . import errors, scene_proxy
from .context import MAX_UPLOAD, Cockpit, Settings, check_binding, is_loopback
from .routes import ROUTERS
from .routes.deps import TOKEN_COOKIE, check_token, token_ok
from .security import Guard, allowed_names, inline_script_hashes

__all__ = ["MAX_UPLOAD", "Settings", "create_app", "is_loopback", "run"]
STATIC = Path(__file__).resolve().parents[1] / "static"


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    check_binding(settings)
    cockpit = Cockpit(settings)

    serving = [0]  # lifespans entered and not left: several test clients may share one app

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI):  # noqa: ANN202
        serving[0] += 1
        try:
            yield
        finally:
            serving[0] -= 1
            if serving[0] == 0:
                cockpit.close()

    app = FastAPI(title="Accurate-robot calibration cockpit", version="0.1.0", lifespan=lifespan,
                  docs_url=None, redoc_url=None,  # Swagger/ReDoc load from a CDN: /docs is our own page
                  description="Pose sets, measurements, calibrations and diagnoses of large serial robots.")
    app.state.cockpit = cockpit  # read by the dependencies of app/routes/deps.py
    app.add_middleware(Guard, names=allowed_names(settings.host, settings.allowed_hosts),
                       docs_script_hashes=inline_script_hashes(STATIC / "docs.html"))
    errors.install(app)
    for router in ROUTERS:
        app.include_router(router, prefix="/api", dependencies=[Depends(check_token)])
    app.include_router(scene_proxy.router)
    _page(app, settings)
    from .routes.page import vendor

    app.include_router(vendor)  # plotly.js for the page (a library file, no data, no token)
    return app


def _page(app: FastAPI, settings: Settings) -> None:
    """The browser page, its docs page and static files. ``/?token=…`` is the one place a token may come in the
    URL: it becomes an HttpOnly, SameSite=Strict cookie that the page's links and the scene's frame carry."""

    @app.get("/", include_in_schema=False)
    def index(token: Annotated[str | None, Query()] = None) -> FileResponse:
        page = FileResponse(STATIC / "index.html")
        if settings.token and token is not None and token_ok(token, settings.token):
            page.set_cookie(TOKEN_COOKIE, settings.token, httponly=True, samesite="strict")
        return page

    @app.get("/docs", include_in_schema=False)
    def docs() -> FileResponse:
        return FileResponse(STATIC / "docs.html")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")


def run(settings: Settings) -> None:
    """Serve until SIGTERM/SIGINT: then requests get 2 s to finish, running jobs 3 s to stop (those that do not are
    marked failed, "interrupted"), and the process ends — a computation still running in a thread cannot hold it."""
    import os
    import sys

    import uvicorn

    app = create_app(settings)
    sys.setswitchinterval(0.001)  # the event loop waits at most ~1 ms for the GIL while jobs compute (default 5)
    url = f"http://{settings.host}:{settings.port}"
    print(f"cockpit: {url}" + ("" if settings.headless else f"  (3D scene at {url}/scene/)")
          + f"; data in {settings.data_dir}", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning", timeout_graceful_shutdown=2)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)  # the store is closed; worker threads (job pool, request threads) are not waited for
