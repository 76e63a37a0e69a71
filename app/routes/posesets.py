"""Pose sets: generated in a working volume (random or D-optimal), listed, read, downloaded as a pose file."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, Field

from ..errors import ERRORS
from ..services import DEFAULT_VOLUME_MM, MAX_RANDOM_POSES, make_poseset, poses_view, poseset_limits, store_poseset
from .deps import CockpitDep, StoreDep
from .exports import CSV_OK, csv_response
from .jobs import JobAccepted

router = APIRouter(tags=["pose sets"], responses=ERRORS)


class PoseSetCreate(BaseModel):
    robot: str = "kr360-rail"
    volume: list[float] = Field(default=list(DEFAULT_VOLUME_MM), min_length=6, max_length=6,
                                description="X0,Y0,Z0,X1,Y1,Z1 [mm], world frame")
    count: int = Field(default=60, ge=1, le=5000, description=f"random: at most {MAX_RANDOM_POSES}; optimal: as many as "
                       "the model's parameters allow (the 422 says how many)")
    method: str = Field(default="random", pattern="^(random|optimal)$")
    orientation_deg: float = Field(default=30.0, ge=0, le=180)
    rail: list[float] | None = Field(default=None, min_length=2, max_length=2)
    model: str = "seed"
    seed: int = Field(default=0, ge=0, le=2**63 - 1)
    repeats: int = Field(default=0, ge=0, le=100, description="configurations visited 3 times in all, spread over "
                         "the collection (ISO 9283 repeatability; `cockpit poses --repeats`): the revisits come in "
                         "addition to `count`, named after their pose (4r1, 4r2)")


class Pose(BaseModel):
    pose: str
    joints: dict[str, float]
    """Joint values in file units: deg (revolute), mm (prismatic)."""


class PoseSetSummary(BaseModel):
    count: int
    revisits: int = Field(default=0, description="of the count, revisits of a repeated configuration")
    collection_time_s: float
    condition_number: float | None
    visible: int
    method: str


class PoseSetPublic(PoseSetSummary):
    """A new pose set: its id, summary and poses."""

    id: str
    robot: str
    poses: list[Pose]


class PoseSetRow(BaseModel):
    id: str
    robot: str
    created: float
    params: dict
    summary: PoseSetSummary


class PoseSetStored(PoseSetRow):
    csv: str


@router.post("/posesets", status_code=201)
async def create_poseset(cockpit: CockpitDep, body: PoseSetCreate) -> PoseSetPublic:
    """A pose set computed in the request (within limits: a larger one → 422 saying how many fit; ask for it as a
    job at /api/poseset-jobs)."""
    r = await run_in_threadpool(cockpit.registry.get, body.robot)
    await run_in_threadpool(poseset_limits, r, body.count, body.method, body.model, "request")
    summary, csv, q, ids = await run_in_threadpool(make_poseset, r, body.volume, body.count, body.method,
                                              body.orientation_deg, body.rail, body.model, body.seed, None,
                                              body.repeats)
    pid = cockpit.store.add_poseset(r.name, body.model_dump(), summary, csv)
    if cockpit.scene is not None:
        cockpit.scene.set_robot(r)
        cockpit.scene.show_poseset(q, body.volume)
    return PoseSetPublic(id=pid, robot=r.name, **summary, poses=[Pose(**p) for p in poses_view(r, q, ids)])


@router.get("/posesets")
def list_posesets(store: StoreDep) -> list[PoseSetRow]:
    return [PoseSetRow.model_validate(p) for p in store.posesets()]


@router.get("/posesets/{pid}")
def get_poseset(store: StoreDep, pid: str) -> PoseSetStored:
    return PoseSetStored.model_validate(store.need_poseset(pid))


@router.get("/posesets/{pid}/csv", response_model=None, responses=CSV_OK)
def poseset_csv(store: StoreDep, pid: str) -> Response:
    return csv_response(store.need_poseset(pid)["csv"], f"poses_{pid}.csv")


@router.post("/poseset-jobs", status_code=202)
def create_poseset_job(cockpit: CockpitDep, body: PoseSetCreate) -> JobAccepted:
    """The same pose set as a background job (progress, cancel; larger limits); its result names the pose set.
    Poll it at GET /api/poseset-jobs/{id}, cancel with DELETE."""
    r = cockpit.registry.get(body.robot)
    poseset_limits(r, body.count, body.method, body.model, "job")
    params = {**body.model_dump(), "robot": r.name}
    jid = cockpit.jobs.submit_process("poseset", params, "poseset_job", after=store_poseset(cockpit.store, params))
    return JobAccepted(id=jid, status="queued")
