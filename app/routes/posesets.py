"""Pose sets: generated in a working volume (random or D-optimal), listed, read, downloaded as a pose file.

- ``POST /api/posesets/cover`` — ``{calibration, joints: [{joint: value}, …] (file units: deg, mm), seed?}``: the
  pose set whose envelope covers the configurations of those that lie outside the calibration's envelope (the
  REST form of ``cockpit poses --cover``; the page sends a compensation's joint commands), I-optimal for the
  calibration's model at them, its size from :func:`kinematics.cover.cover_count`; stored, shown as ghosts, and
  answered as a new pose set with ``calibration``, ``targets``, ``outside``, ``outside_share``, ``left_outside``.
  None outside → 422 saying so; an unknown calibration → 404."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, Field

from kinematics.errors import CockpitError
from kinematics.robot import Robot

from ..errors import ERRORS
from ..services import (
    DEFAULT_VOLUME_MM,
    MAX_RANDOM_POSES,
    make_poseset,
    poses_view,
    poseset_limits,
    poseset_record,
    store_poseset,
)
from ..store import Store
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
        cockpit.scene.poseset_made(r, q, body.volume)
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


class CoverCreate(BaseModel):
    calibration: str
    joints: list[dict[str, Annotated[float, Field(allow_inf_nan=False)]]] = Field(
        min_length=1, max_length=2000, description="the program's configurations: every joint by name, in file "
                                                   "units (deg, mm): a compensation's joint commands")
    seed: int = Field(default=0, ge=0, le=2**63 - 1, strict=True)


class CoverPublic(PoseSetPublic):
    """A pose set covering where a program leaves a calibration's envelope."""

    calibration: str
    targets: int = Field(description="the program's configurations sent")
    outside: int = Field(description="of them, outside the calibration's envelope (joints, TCP volume, tool axis)")
    outside_share: float = Field(description="outside / targets")
    left_outside: float = Field(description="share of the outside ones still outside the new pose set's envelope")


def _cover(store: Store, r: Robot, cid: str, model_spec: str, body: CoverCreate) -> tuple[dict, str, list[str], np.ndarray]:
    from kinematics.cover import cover_count, cover_pose_set, outside_share, program_configurations
    from kinematics.envelope import Envelope, envelope_of, tcp_pose_world
    from kinematics.measurements import dataset_from_arrays

    from .page import _model_of
    from .scene import check_joints

    for k, row in enumerate(body.joints):
        missing = [n for n in r.joint_names if n not in row]
        if missing:
            raise CockpitError(f"joints[{k}]: no value for {', '.join(missing)} (every joint of {r.name}, deg / mm)")
        check_joints(r, row)
    model = _model_of(store, r, cid)
    if model.envelope is None:
        raise CockpitError(f"calibration {cid} records no envelope (made before the envelope was kept): "
                           "calibrate again to compare a program with it")
    env = Envelope.from_json(model.envelope)
    q = r.to_si(np.array([[row[n] for n in r.joint_names] for row in body.joints], dtype=float))
    found = env.outside(r, q, None, *tcp_pose_world(r, q), context=())
    out = np.array([bool(f) for f in found])
    if not out.any():
        raise CockpitError(f"none of the {len(q)} targets lies outside calibration {cid}'s envelope (joints, TCP "
                           "volume, tool axis): no poses to add there")
    program = program_configurations(r, None, q[out])
    try:
        ps = cover_pose_set(r, program, cover_count(model), np.random.default_rng(body.seed), model_spec)
    except ValueError as exc:
        raise CockpitError(f"no pose set covers those targets: {exc}") from None
    summary, csv, ids = poseset_record(r, ps)
    n = len(ps.q)
    new = envelope_of(r, dataset_from_arrays(r, ids, ps.q, np.arange(n), np.zeros(n, dtype=int), np.zeros((n, 3))))
    facts = {"calibration": cid, "targets": len(q), "outside": int(out.sum()), "outside_share": float(out.mean()),
             "left_outside": outside_share(new, r, program.q)}
    return {**summary, **facts}, csv, ids, ps.q


@router.post("/posesets/cover", status_code=201)
async def create_cover_poseset(cockpit: CockpitDep, body: CoverCreate) -> CoverPublic:
    """The pose set to measure where a program leaves a calibration's envelope (``cockpit poses --cover``)."""
    from .page import _done_calibration

    j = _done_calibration(cockpit.store, body.calibration)
    r = await run_in_threadpool(cockpit.registry.get, j["params"]["robot"])
    summary, csv, ids, q = await run_in_threadpool(_cover, cockpit.store, r, body.calibration,
                                                   j["params"]["model"], body)
    params = {"method": "cover", "calibration": body.calibration, "targets": summary["targets"],
              "outside": summary["outside"], "seed": body.seed}
    pid = cockpit.store.add_poseset(r.name, params, {k: summary[k] for k in PoseSetSummary.model_fields}, csv)
    if cockpit.scene is not None:
        cockpit.scene.poseset_made(r, q, None, ids)
    return CoverPublic(id=pid, robot=r.name, **summary, poses=[Pose(**p) for p in poses_view(r, q, ids)])
