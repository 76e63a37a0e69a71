"""The dependencies every route module uses: the shared ``Cockpit`` and its parts as ``Annotated`` types, the
token check, and reading an upload (size limit, UTF-8) off the event loop."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Cookie, Depends, Header, HTTPException, Request, UploadFile
from fastapi.concurrency import run_in_threadpool

from kinematics.errors import CockpitError

from ..context import Cockpit, Settings
from ..errors import TooLarge
from ..robots import RobotRegistry
from ..services import Jobs
from ..store import Store


async def get_cockpit(request: Request) -> Cockpit:
    return request.app.state.cockpit


CockpitDep = Annotated[Cockpit, Depends(get_cockpit)]


async def _store(c: CockpitDep) -> Store:
    return c.store


async def _jobs(c: CockpitDep) -> Jobs:
    return c.jobs


async def _registry(c: CockpitDep) -> RobotRegistry:
    return c.registry


async def _settings(c: CockpitDep) -> Settings:
    return c.settings


StoreDep = Annotated[Store, Depends(_store)]
JobsDep = Annotated[Jobs, Depends(_jobs)]
RegistryDep = Annotated[RobotRegistry, Depends(_registry)]
SettingsDep = Annotated[Settings, Depends(_settings)]


def token_ok(given: str | None, expected: str) -> bool:
    """Constant-time comparison that never raises (a non-ASCII token is simply wrong)."""
    if not given:
        return False
    return secrets.compare_digest(given.encode("utf-8", "surrogateescape"), expected.encode("utf-8"))


TOKEN_COOKIE = "cockpit_token"
"""Set by the page (``GET /?token=…``, HttpOnly, SameSite=Strict) so its links and the 3D scene's frame carry it."""


async def check_token(settings: SettingsDep, authorization: Annotated[str | None, Header()] = None,
                x_cockpit_token: Annotated[str | None, Header()] = None,
                cockpit_token: Annotated[str | None, Cookie(include_in_schema=False)] = None) -> None:
    """Every API call: the token from a header (scripts) or the page's cookie; ``?token=`` is for the page only."""
    if not settings.token:
        return
    bearer = authorization[7:] if authorization and authorization.startswith("Bearer ") else None
    if not token_ok(x_cockpit_token or bearer or cockpit_token, settings.token):
        raise HTTPException(401, "missing or wrong token (header 'Authorization: Bearer …' or 'X-Cockpit-Token')")


async def upload_text(f: UploadFile, settings: Settings) -> str:
    """An uploaded file as text, read up to the size limit (413 past it, 422 if not UTF-8), decoded in a worker
    thread so a large upload never stalls the event loop."""
    raw = await f.read(settings.max_upload + 1)
    if len(raw) > settings.max_upload:
        raise TooLarge(f"{f.filename}: upload larger than {settings.max_upload // (1024 * 1024)} MiB")

    def decode() -> str:
        try:
            return raw.decode("utf-8-sig")
        except UnicodeDecodeError:
            raise CockpitError(f"{f.filename}: not a UTF-8 text file") from None
    return await run_in_threadpool(decode)
