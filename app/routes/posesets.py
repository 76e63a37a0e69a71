"""Pose sets: generated in a working volume (random or D-optimal), listed, read, downloaded as a pose file."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, Field

from kinematics.errors import CockpitError
from kinematics.robot import Robot

from ..errors import ERRORS
from ..services import DEFAULT_VOLUME_MM, MAX_RANDOM_POSES, make_poseset, poses_view, poseset_limits, store_poseset
from .deps import CockpitDep, StoreDep
from .exports import CSV_OK, csv_response
from .jobs import JobAccepted

router = APIRouter(tags=["pose sets"], responses=ERRORS)


class PoseSetCreate(BaseModel):
    robot: str = "kr360-rail"
    volume: list[Annotated[float, Field(allow_inf_nan=False)]] = Field(
        default=list(DEFAULT_VOLUME_MM), min_length=6, max_length=6, description="X0,Y0,Z0,X1,Y1,Z1 [mm], world frame")
    count: int = Field(default=60, ge=1, le=5000, strict=True, description=f"random: at most {MAX_RANDOM_POSES}; "
                       "optimal: as many as the model's parameters allow (the 422 says how many)")
    method: str = Field(default="random", pattern="^(random|optimal)$")
    orientation_deg: float = Field(default=30.0, ge=0, le=180)
    rail: list[float] | None = Field(default=None, min_length=2, max_length=2)
    model: str = "seed"
    seed: int = Field(default=0, ge=0, le=2**63 - 1, strict=True)
    repeats: int = Field(default=0, ge=0, le=100, strict=True, description="configurations visited 3 times in all, "
                         "spread over the collection (ISO 9283 repeatability; `cockpit poses --repeats`): the "
                         "revisits come in addition to `count`, named after their pose (4r1, 4r2)")


def check_reachable(r: Robot, body: PoseSetCreate) -> None:
    """The request's volume spans a box the robot reaches with its targets facing the tracker, by a probe of a few
    random poses (three rounds at most: a fraction of a second), so that a volume the pose set would refuse is
    refused at once, by the request and the job alike."""
    from kinematics.poses import random_pose_set

    v = np.asarray(body.volume, dtype=float) / 1000.0
    if np.any(np.abs(v[3:] - v[:3]) < 1e-6):
        raise CockpitError("volume must span a box: X0,Y0,Z0,X1,Y1,Z1 with every side longer than zero")
    rail = None if body.rail is None else (min(body.rail) / 1000.0, max(body.rail) / 1000.0)
    try:
        random_pose_set(r, v, 1, float(np.radians(body.orientation_deg)), np.random.default_rng(body.seed), rail,
                        max_rounds=3)
    except ValueError:
        raise CockpitError(f"only 0 of {body.count} poses of {r.name} are reachable in the volume {body.volume} "
                           "with their targets facing the tracker (a probe): widen the volume, the orientation range "
                           "or the rail range") from None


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
    await run_in_threadpool(check_reachable, r, body)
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
    check_reachable(r, body)  # what the request form refuses, the job form refuses too (not a failed job later)
    params = {**body.model_dump(), "robot": r.name}
    jid = cockpit.jobs.submit_process("poseset", params, "poseset_job", after=store_poseset(cockpit.store, params))
    return JobAccepted(id=jid, status="queued")
