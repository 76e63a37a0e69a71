"""Exports: the files a finished job made (PARAMS.json, calibrated URDF, reports) and CSV downloads."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import PlainTextResponse

from ..errors import ERRORS, NotFound, Responses
from .deps import StoreDep
from .jobs import KINDS, need_job

router = APIRouter(tags=["exports"], responses=ERRORS)

ARTIFACTS = {"params": "params.json", "urdf": "calibrated.urdf", "report": "report.json", "html": "report.html"}
FILE: Responses = {200: {"description": "the file", "content": {
    "application/json": {"schema": {"type": "object"}}, "application/xml": {"schema": {"type": "string"}},
    "text/html": {"schema": {"type": "string"}}}}}


class CSV(PlainTextResponse):
    media_type = "text/csv"


CSV_OK: Responses = {200: {"description": "the file", "content": {"text/csv": {"schema": {"type": "string"}}}}}
"""A CSV download's success (its errors stay JSON: the route keeps the default response class)."""


def csv_response(text: str, filename: str) -> Response:
    return CSV(text, headers={"Content-Disposition": f'attachment; filename="{filename}"'})


def export(store: StoreDep, kind: str, jid: str, artifact: str) -> Response:
    need_job(store, kind, jid)
    if artifact not in ARTIFACTS:
        raise NotFound(f"no export {artifact!r}: exports are {', '.join(ARTIFACTS)}")
    found = store.artifact(jid, ARTIFACTS[artifact])
    if found is None:
        raise NotFound(f"{kind} {jid} has no {artifact} (not done, or not made by a {kind})")
    media, body = found
    return Response(body, media_type=media,
                    headers={"Content-Disposition": f'inline; filename="{kind}_{jid}_{ARTIFACTS[artifact]}"'})


for _kind, _path in KINDS.items():
    if _kind == "poseset":
        continue  # its result is a pose set (GET /api/posesets/{id}/csv), no export
    def _make(kind: str = _kind, path: str = _path) -> None:
        def export_kind(store: StoreDep, jid: str, artifact: str) -> Response:
            return export(store, kind, jid, artifact)
        router.add_api_route(f"/{path}/{{jid}}/{{artifact}}", export_kind, methods=["GET"], name=f"export_{kind}",
                             response_class=Response, responses=FILE,
                             summary=f"An export of a finished {kind}")
    _make()
