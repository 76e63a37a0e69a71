"""Jobs: measurements, calibrations and diagnoses run in the background; list, read (progress, live, result),
cancel. The exports of a finished job are in ``exports.py``."""

from __future__ import annotations

import logging
import time

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from kinematics.diagnosis import NOISE_MM_MAX
from kinematics.spec import parse_spec

from ..errors import CONFLICT, ERRORS, Conflict, NotFound
from ..services import Jobs, check_dataset_robot, check_diagnosis_data, measure_job
from ..store import Store
from .deps import CockpitDep, JobsDep, StoreDep

router = APIRouter(tags=["jobs"], responses=ERRORS)
log = logging.getLogger("cockpit.jobs")
KINDS = {"measurement": "measurements", "calibration": "calibrations", "diagnosis": "diagnoses",
         "study": "studies", "poseset": "poseset-jobs"}  # study: POST in studies.py; poseset: in posesets.py
"""Job kind → its path under /api."""


class MeasurementCreate(BaseModel):
    poseset: str


class CalibrationCreate(BaseModel):
    dataset: str
    robot: str = "kr360-rail"
    model: str = "seed"
    holdout: str | None = None
    select: str = Field(default="none", pattern="^(none|bic)$")
    holdout_tracker: str = Field(default="same", pattern="^(same|refit)$")
    seed: int = Field(default=0, ge=0, le=2**63 - 1)
    keep_all: bool = Field(default=False, description="fit every effect of the model even when it extrapolates "
                           "worse than rigid on its own training data (by default the effects that make it so are "
                           "held at their nominal values: the report's held_extrapolating)")


class DiagnosisCreate(BaseModel):
    dataset: str
    robot: str = "kr360-rail"
    model: str = "rigid"
    holdout: str | None = None
    holdout_tracker: str = Field(default="same", pattern="^(same|refit)$",
                                 description="refit: the held-out dataset was measured from another tracker station")
    noise_mm: float | None = Field(default=None, gt=0, le=NOISE_MM_MAX, allow_inf_nan=False,
                                   description="σ per axis of a reading [mm] when the data cannot give the floor")
    seed: int = Field(default=0, ge=0, le=2**63 - 1)


class JobAccepted(BaseModel):
    id: str
    status: str


class JobRow(BaseModel):
    id: str
    kind: str
    status: str = Field(description="queued | running | done | failed | cancelled")
    progress: float
    message: str
    params: dict
    error: str | None
    created: float
    updated: float


class JobPublic(JobRow):
    """One job; ``live`` while it runs (iteration, cost, live SMR points), ``result`` once it is done."""

    live: dict | None = None
    result: dict | None = None


def need_job(store: Store, kind: str, jid: str) -> dict:
    j = store.job(jid)
    if j is None or j["kind"] != kind:
        raise NotFound(f"no {kind} {jid!r}")
    return j


def _check_datasets(store: Store, robot: str, dataset: str, holdout: str | None) -> None:
    """Both datasets exist and belong to the robot: a 404 or 422 now, never a failed job later."""
    for did, what in ((dataset, "training"), (holdout, "held-out")):
        if did is None:
            continue
        row = store.dataset(did)
        if row is None:
            raise NotFound(f"no {what} dataset {did!r}")
        check_dataset_robot(row, robot)


@router.post("/measurements", status_code=202)
def create_measurement(cockpit: CockpitDep, body: MeasurementCreate) -> JobAccepted:
    cockpit.store.need_poseset(body.poseset)
    show = cockpit.scene.show_live if cockpit.scene is not None else None
    jid = cockpit.jobs.submit("measurement", body.model_dump(), measure_job(cockpit.cell_for, cockpit.store, show))
    return JobAccepted(id=jid, status="queued")


@router.post("/calibrations", status_code=202)
def create_calibration(cockpit: CockpitDep, body: CalibrationCreate) -> JobAccepted:
    robot = cockpit.registry.get(body.robot)
    _check_datasets(cockpit.store, robot.name, body.dataset, body.holdout)
    parse_spec(robot, body.model)  # a bad spec is refused now, not a failed job later
    jid = cockpit.jobs.submit_process("calibration", body.model_dump(), "calibration_job")
    return JobAccepted(id=jid, status="queued")


@router.post("/diagnoses", status_code=202)
def create_diagnosis(cockpit: CockpitDep, body: DiagnosisCreate) -> JobAccepted:
    robot = cockpit.registry.get(body.robot)
    _check_datasets(cockpit.store, robot.name, body.dataset, body.holdout)
    parse_spec(robot, body.model)
    check_diagnosis_data(cockpit.store, robot, body.model_dump())
    jid = cockpit.jobs.submit_process("diagnosis", body.model_dump(), "diagnosis_job")
    return JobAccepted(id=jid, status="queued")


STUCK_S = 5.0
"""A job the store says is queued or running, that no job thread of this server runs, and that has not changed
for this long [s], is stuck (its thread died without storing an outcome): it is failed when read."""
STUCK = "interrupted: the job stopped without storing its outcome (see the server's log)"


def unstuck(store: Store, jobs: Jobs, j: dict) -> dict:
    """``j`` as it is, or failed with :data:`STUCK` when it is stuck (the store is told, if it can be)."""
    if j["status"] in ("queued", "running") and time.time() - j["updated"] > STUCK_S and j["id"] not in jobs.active():
        log.warning("job %s was %s with no thread running it: failed", j["id"], j["status"])
        store.update_job(j["id"], status="failed", error=STUCK, message=STUCK)
        j = {**j, "status": "failed", "error": STUCK, "message": STUCK}
    return j


def job_view(jobs: JobsDep, j: dict) -> dict:
    out = {k: j[k] for k in JobRow.model_fields}
    if j["status"] == "done":
        out["result"] = j["result"]
    live = jobs.live(j["id"])
    if live and j["status"] in ("running", "queued"):
        out["live"] = live
    return out


def _add_kind(kind: str, path: str) -> None:
    def list_jobs(store: StoreDep, jobs: JobsDep) -> list[JobRow]:
        return [JobRow.model_validate(unstuck(store, jobs, j)) for j in store.jobs(kind)]

    def read_job(store: StoreDep, jobs: JobsDep, jid: str) -> Response:
        # validated and rendered here, in the worker thread: a finished job's result (residuals, report) is
        # large, and FastAPI would encode it on the event loop
        view = JobPublic.model_validate(job_view(jobs, unstuck(store, jobs, need_job(store, kind, jid))))
        return JSONResponse(view.model_dump(mode="json", exclude_unset=True))

    def cancel_job(store: StoreDep, jobs: JobsDep, jid: str) -> JobAccepted:
        j = unstuck(store, jobs, need_job(store, kind, jid))
        if j["status"] in ("done", "failed", "cancelled"):
            raise Conflict(f"{kind} {jid} is {j['status']}: nothing to cancel")
        jobs.cancel(jid)
        return JobAccepted(id=jid, status="cancelling")

    router.add_api_route(f"/{path}", list_jobs, methods=["GET"], name=f"list_{path}", summary=f"All {path}")
    router.add_api_route(f"/{path}/{{jid}}", read_job, methods=["GET"], name=f"get_{kind}",
                         response_model=JobPublic, summary=f"One {kind}")
    router.add_api_route(f"/{path}/{{jid}}", cancel_job, methods=["DELETE"], name=f"cancel_{kind}",
                         responses=CONFLICT, summary=f"Cancel a {kind}")


for _kind, _path in KINDS.items():
    _add_kind(_kind, _path)
