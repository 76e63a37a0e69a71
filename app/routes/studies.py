"""Studies: a Monte-Carlo study as a background job (progress = runs done / total, cancel), and its accuracy map
drawn in the 3D scene. Listing, reading and cancelling a study are the jobs routes (``/api/studies[/{id}]``,
``kind = study``); its STUDY.json is the export ``/api/studies/{id}/report``.

The runs go to a LocalCluster of ``workers`` dask processes (default 1) for the job's duration, so the computing
never holds the server's GIL (``workers = 0``: in the job's own thread, for tests). A scheduler address is never
taken from a request (a request names no machine for the server to reach); the CLI's ``--scheduler`` is the way
onto a cluster.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import Annotated

import numpy as np
from fastapi import APIRouter
from pydantic import BaseModel, Field

from kinematics.errors import CockpitError
from kinematics.study import METHODS, StudyConfig, validate

from ..errors import CONFLICT, ERRORS, Conflict
from ..services import JobContext
from ..workers import run_study_here, run_study_in
from .deps import CockpitDep
from .jobs import JobAccepted, need_job

router = APIRouter(tags=["studies"], responses=ERRORS)
MAX_GRID_POINTS = 4096
"""Test poses of a study's grid (the product of its three counts, e.g. 16 × 16 × 16): their IK takes ~0.1 ms each
(7,064 in 0.8 s) and every run predicts every one; [130, 130, 130] took 6 GB and 4 minutes."""


class StudyCreate(BaseModel):
    robot: str = "kr360-rail"
    volume: list[float] = Field(min_length=6, max_length=6, description="X0,Y0,Z0,X1,Y1,Z1 [mm], world frame")
    counts: list[int] = Field(min_length=1, max_length=12)
    methods: list[str] = Field(default=["random"], min_length=1, max_length=len(METHODS))
    model: str = "seed"
    truth: str = "seed"
    runs: int = Field(default=20, ge=1, le=5000)
    seed: int = 0
    orientation_deg: float = Field(default=30.0, ge=0, le=180)
    grid: list[Annotated[int, Field(ge=1, le=MAX_GRID_POINTS)]] = Field(
        default=[5, 4, 3], min_length=3, max_length=3,
        description=f"test poses per axis of the volume; at most {MAX_GRID_POINTS} in all (the product)")
    workers: int = Field(default=1, ge=0, description="local dask worker processes for the job (0: in the job's "
                         "thread, which holds the server's GIL: for tests)")


class StudyMap(BaseModel):
    design: str | None = Field(default=None, description="default: the design with the lowest p95 3σ")


class MapShown(BaseModel):
    design: str
    points: int
    min_mm: float
    max_mm: float


def config_of(body: StudyCreate, cell_file: Callable[[str], str]) -> StudyConfig:
    """The study of a request; ``cell_file``: a robot's name as the workers load it (an added robot's cell file)."""
    g = body.grid
    if g[0] * g[1] * g[2] > MAX_GRID_POINTS:
        side = int(MAX_GRID_POINTS ** (1 / 3) + 1e-9)
        raise CockpitError(f"grid {g}: {g[0] * g[1] * g[2]} test poses, more than the limit of {MAX_GRID_POINTS} "
                           f"(the product of the three counts; e.g. [{side}, {side}, {side}] fits)")
    cfg = StudyConfig(robot=cell_file(body.robot), volume=tuple(v / 1e3 for v in body.volume), counts=tuple(body.counts),
                      methods=tuple(body.methods), model=body.model, truth=body.truth, runs=body.runs,
                      seed=body.seed, orientation_deg=body.orientation_deg, grid=(g[0], g[1], g[2]))
    validate(cfg)
    if body.workers > (os.cpu_count() or 1):
        raise CockpitError(f"workers {body.workers}: this machine has {os.cpu_count()} CPUs")
    return cfg


def study_job(cfg: StudyConfig, workers: int, robot_name: str):
    """The job: with workers, in a process of its own (the dask scheduler and client too: nothing of the study
    computes or schedules in the server's process); ``workers = 0`` in the job's thread (tests)."""
    def body(ctx: JobContext, params: dict) -> tuple[dict, dict]:
        doc = run_study_in(ctx, cfg, workers) if workers else run_study_here(ctx, cfg, workers)
        doc["config"]["robot"] = robot_name  # the robot's name, not the server's path to an added robot's cell
        return doc, {"report.json": ("application/json", json.dumps(doc, indent=1))}
    return body


@router.post("/studies", status_code=202)
def create_study(cockpit: CockpitDep, body: StudyCreate) -> JobAccepted:
    """A study job: every (method × count) design, ``runs`` simulated calibrations each (see ``cockpit study``)."""
    cfg = config_of(body, cockpit.registry.cell_file)  # a bad study is refused now (422), not a failed job later
    jid = cockpit.jobs.submit("study", body.model_dump(), study_job(cfg, body.workers, body.robot))
    return JobAccepted(id=jid, status="queued")


def turbo(t: np.ndarray) -> np.ndarray:
    """Colours (N, 3) uint8 from blue (0) through green and yellow to red (1)."""
    stops = np.array([[48, 18, 59], [40, 150, 240], [60, 220, 120], [240, 220, 40], [200, 30, 20]], dtype=float)
    x = np.clip(t, 0.0, 1.0) * (len(stops) - 1)
    k = np.minimum(x.astype(int), len(stops) - 2)
    f = (x - k)[:, None]
    return np.asarray((stops[k] * (1 - f) + stops[k + 1] * f).round(), dtype=np.uint8)


def show_map(scene, points_mm: np.ndarray, values_mm: np.ndarray, design: str) -> tuple[float, float]:
    """Draw the accuracy map through the scene's viser server: coloured points over the volume, labels at the best
    and worst test poses (the page shows the colour legend in mm)."""
    lo, hi = float(np.min(values_mm)), float(np.max(values_mm))
    colors = turbo((values_mm - lo) / max(hi - lo, 1e-12))
    p = np.asarray(points_mm, dtype=float) / 1e3
    with scene.lock:
        s = scene.server.scene
        s.add_point_cloud("/study/map", p, colors=colors, point_size=0.06, point_shape="circle")
        s.add_label("/study/worst", f"{design}: worst {hi:.3f} mm", position=tuple(p[int(np.argmax(values_mm))]))
        s.add_label("/study/best", f"best {lo:.3f} mm", position=tuple(p[int(np.argmin(values_mm))]))
    return lo, hi


@router.post("/studies/{jid}/scene", responses=CONFLICT)
def study_scene(cockpit: CockpitDep, jid: str, body: StudyMap) -> MapShown:
    """Show a finished study's accuracy map (p95 over the runs at each test pose) in the 3D scene."""
    scene = cockpit.need_scene()
    j = need_job(cockpit.store, "study", jid)
    if j["status"] != "done":
        raise Conflict(f"study {jid} is {j['status']}")
    doc = j["result"]
    maps = doc["map"]["p95_mm"]
    done = [s for s in doc["summary"] if s.get("runs")]
    if not done:
        raise Conflict(f"study {jid} has no finished run")
    design = body.design or str(min(done, key=lambda s: s["p95_three_sigma_mm"])["design"])
    if design not in maps:
        raise CockpitError(f"design {design!r}: the study's designs are {', '.join(maps)}")
    vals = np.array([np.nan if v is None else v for v in maps[design]], dtype=float)
    ok = np.isfinite(vals)
    if not ok.any():
        raise Conflict(f"design {design} has no finished run")
    lo, hi = show_map(scene, np.asarray(doc["map"]["points_mm"], dtype=float)[ok], vals[ok], design)
    return MapShown(design=design, points=int(ok.sum()), min_mm=lo, max_mm=hi)
