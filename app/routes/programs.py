"""Robot programs: the measurement program of a stored pose set, and an uploaded program filtered through a stored
calibration (kept in the history).

- ``POST /api/programs/measurement`` — ``{poseset, format, settle_s?, name?}`` → the program as a download (KRL's
  ``.src`` + ``.dat``: a zip of both).
- ``POST /api/programs/filter`` — multipart ``file`` (the program; KRL: its ``.src``), ``dat`` (KRL's ``.dat``,
  optional), ``calibration``, ``format`` (default: from the file's extension), ``tcp`` (the named TCP where the
  program declares no tool), ``temp_c``/``payload_kg``/``time_s`` (where the model reads them) → 201 ``{id,
  files: {name: text}, rows, warnings, targets, corrected, not_corrected, outside}``: stored as a done job of kind
  ``program_filter`` with the filtered files as its artifacts.
- ``GET /api/programs/filtered``, ``GET /api/programs/filtered/{id}`` — the stored ones (oldest first), one;
  ``GET /api/programs/filtered/{id}/files/{name}`` one filtered file as a download, in its upload's encoding.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, File, Form, Response, UploadFile
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, Field

from kinematics.robot import Robot

from ..errors import ERRORS, NotFound, Responses, TooLarge
from ..store import Store
from .deps import RegistryDep, SettingsDep, StoreDep
from .jobs import need_job

router = APIRouter(prefix="/programs", tags=["programs"], responses=ERRORS)
KIND = "program_filter"
PROGRAM: Responses = {200: {"description": "the program (KRL's .src and .dat: a zip of both)", "content": {
    "text/plain": {"schema": {"type": "string"}}, "application/zip": {"schema": {"type": "string", "format": "binary"}}}}}
FILTERED: Responses = {200: {"description": "the filtered file, in its upload's encoding", "content": {
    "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}}


class MeasurementProgram(BaseModel):
    poseset: str
    format: str = Field(pattern="^(krl|rapid|urscript|gcode)$")
    settle_s: float = Field(1.0, ge=0.0, le=3600.0)
    name: str = Field("cockpit_meas", pattern="^[A-Za-z][A-Za-z0-9_]{0,23}$")


@router.post("/measurement", response_class=Response, responses=PROGRAM)
def measurement_program(store: StoreDep, registry: RegistryDep, body: MeasurementProgram) -> Response:
    """The measurement program of a stored pose set, as a download."""
    from kinematics.measurements import read_poses
    from kinematics.programs import language

    ps = store.need_poseset(body.poseset)
    robot = registry.get(ps["robot"])
    ids, q, _ = read_poses(f"poseset {body.poseset}", robot, text=ps["csv"])
    files = language(body.format).measurement(robot, ids, q, body.settle_s, body.name, f"poseset {body.poseset}")
    if len(files) == 1:
        name, text = next(iter(files.items()))
        return Response(text, media_type="text/plain; charset=utf-8",
                        headers={"Content-Disposition": f'attachment; filename="{name}"'})
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, text in files.items():
            z.writestr(name, text)
    return Response(buf.getvalue(), media_type="application/zip",
                    headers={"Content-Disposition": f'attachment; filename="{body.name}.zip"'})


async def _upload(f: UploadFile, limit: int) -> tuple[str, str, str]:
    """(a file name only, text, encoding) of an uploaded program; 413 past the size limit."""
    from kinematics.programs.common import MAX_PROGRAM_BYTES, decode

    limit = min(limit, MAX_PROGRAM_BYTES)
    raw = await f.read(limit + 1)
    name = Path(f.filename or "program").name  # a name only: nothing of it reaches the file system
    if len(raw) > limit:
        raise TooLarge(f"{name}: upload larger than {limit // (1024 * 1024)} MiB")
    text, enc = await run_in_threadpool(decode, raw, name)
    return name, text, enc


@router.post("/filter", status_code=201)
async def filter_upload(store: StoreDep, registry: RegistryDep, settings: SettingsDep,
                        file: Annotated[UploadFile, File()], calibration: Annotated[str, Form()],
                        dat: Annotated[UploadFile | None, File()] = None,
                        format: Annotated[str | None, Form(pattern="^(krl|rapid|urscript|gcode)$")] = None,
                        tcp: Annotated[str | None, Form()] = None,
                        temp_c: Annotated[float | None, Form(ge=-100, le=200)] = None,
                        payload_kg: Annotated[float | None, Form(ge=0, le=1e5)] = None,
                        time_s: Annotated[float | None, Form(ge=-1e9, le=1e9)] = None) -> dict:
    """An uploaded program's Cartesian targets corrected through a done calibration; kept in the history.
    ``temp_c``, ``payload_kg``, ``time_s``: the context of every target where the model reads it."""
    from .page import _done_calibration

    j = _done_calibration(store, calibration)
    robot = registry.get(j["params"]["robot"])
    files = [await _upload(file, settings.max_upload)]
    if dat is not None:
        files.append(await _upload(dat, settings.max_upload))
    given = {"temp_c": temp_c, "payload_kg": payload_kg, "time_s": time_s}
    return await run_in_threadpool(_filter, store, robot, calibration, files, format, tcp or None, given)


def _filter(store: Store, robot: Robot, cid: str, uploads: list[tuple[str, str, str]], fmt: str | None,
            tcp: str | None, given: dict[str, float | None]) -> dict:
    from kinematics.programs import filter_program, format_of, language

    from .page import _model_of

    fmt = format_of(uploads[0][0], fmt)
    if len({u[0] for u in uploads}) < len(uploads):
        from kinematics.errors import CockpitError

        raise CockpitError(f"{uploads[0][0]}: the program and its .dat have the same name")
    res = filter_program(language(fmt), {n: t for n, t, _ in uploads}, _model_of(store, robot, cid), tcp, given,
                         source=uploads[0][0])
    summary = {"targets": len(res.rows), "corrected": sum(r["status"] == "corrected" for r in res.rows),
               "not_corrected": len(res.not_corrected), "outside": len(res.outside)}
    params = {"robot": robot.name, "calibration": cid, "format": fmt, "program": uploads[0][0], "tcp": tcp,
              "encodings": {n: e for n, _, e in uploads},
              **summary}  # the summary with the parameters: the history lists it without reading the result
    result = {"rows": res.rows, "warnings": res.warnings, "files": res.files}
    jid = store.add_job(KIND, params)
    store.finish_job(jid, result, {n: ("text/plain", res.files[n]) for n, _, _ in uploads})
    return {"id": jid, **params, **result}


@router.get("/filtered")
def filtered_list(store: StoreDep) -> list[dict]:
    """Every filtered program, oldest first (without the texts)."""
    return [{k: j[k] for k in ("id", "status", "created", "params")} for j in store.jobs(KIND)]


@router.get("/filtered/{fid}")
def filtered_one(store: StoreDep, fid: str) -> dict:
    """One filtered program: its parameters, rows, warnings and the filtered files' texts."""
    j = need_job(store, KIND, fid)
    return {"id": fid, "created": j["created"], **(j["params"] or {}), **(j["result"] or {})}


@router.get("/filtered/{fid}/files/{name}", response_class=Response, responses=FILTERED)
def filtered_file(store: StoreDep, fid: str, name: str) -> Response:
    """One filtered file as a download, in the encoding it was uploaded in (byte for byte but the corrections)."""
    from kinematics.programs.common import label

    j = need_job(store, KIND, fid)
    found = store.artifact(fid, name)
    if found is None:
        raise NotFound(f"filtered program {fid} has no file {name!r}")
    enc = ((j["params"] or {}).get("encodings") or {}).get(name, "utf-8")
    return Response(found[1].encode(enc), media_type="application/octet-stream",
                    headers={"Content-Disposition": f'attachment; filename="{label(name, 100)}"'})
