"""Robots: the built-in ones and those added from a cell file (+ URDF); the demo cell; a working volume."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, File, UploadFile
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict

from kinematics.errors import CockpitError
from kinematics.robot import BUILTIN, Robot

from ..errors import CONFLICT, ERRORS, TOO_LARGE
from .deps import CockpitDep, RegistryDep, SettingsDep, upload_text

router = APIRouter(tags=["robots"], responses=ERRORS)


class JointPublic(BaseModel):
    name: str
    type: str
    unit: str
    lower: float
    upper: float


class TargetPublic(BaseModel):
    name: str
    position_mm: list[float]
    known: bool


class RobotPublic(BaseModel):
    """A robot as the API shows it (file names only, never a path on the server)."""

    model_config = ConfigDict(extra="allow")
    name: str
    description: str
    joints: list[JointPublic]
    targets: list[TargetPublic]
    tcp_mm: list[float]
    payload: dict[str, float | list[float]]
    base_link: str
    tool_link: str
    urdf: str
    cell: str | None
    custom: bool


class Volume(BaseModel):
    robot: str
    volume: list[float]
    """X0,Y0,Z0,X1,Y1,Z1 [mm], world frame."""


class CellInfo(BaseModel):
    robot: str
    simulated: bool
    cell: str
    """The cell driver (``cockpit serve --cell``): ``simulated``, ``file-exchange`` or a plugin's name."""
    description: str
    """What the default robot's cell is (its driver's words)."""
    tracker_mm: list[float]
    viser_port: int | None
    """viser's own port: it listens on 127.0.0.1 only; browsers reach the scene at ``scene_url``."""
    scene_url: str | None
    """The 3D scene's page on this server (behind the token), for the page's frame: ``/scene/``."""
    headless: bool


def robot_public(r: Robot) -> dict:
    return {**r.summary(), "custom": r.name not in BUILTIN}  # the summary names files, never a server path


@router.get("/robots")
def list_robots(registry: RegistryDep) -> list[RobotPublic]:
    """Every robot that loads (an added robot that no longer does is left out and named in the log)."""
    return [RobotPublic.model_validate(robot_public(r)) for r in registry.loadable()]


class Removed(BaseModel):
    removed: str


@router.delete("/robots/{name}", responses=CONFLICT)
def remove_robot(cockpit: CockpitDep, name: str) -> Removed:
    """Remove an added robot (404 unknown, 409 built-in); its data sets and results stay in the history."""
    cockpit.forget_robot(name)
    return Removed(removed=name)


@router.post("/robots", status_code=201, responses=TOO_LARGE)
async def add_robot(registry: RegistryDep, settings: SettingsDep, cell: Annotated[UploadFile, File()],
                    urdf: Annotated[UploadFile | None, File()] = None) -> RobotPublic:
    """Add a robot from its cell file (TOML) and URDF; a cell that does not load → 422 naming the problem."""
    cell_text = await upload_text(cell, settings)
    urdf_text = None if urdf is None else await upload_text(urdf, settings)
    r = await run_in_threadpool(registry.add, cell_text, urdf_text, Path(cell.filename or "cell.toml").name)
    return RobotPublic.model_validate(robot_public(r))


@router.get("/robots/{name}/volume")
def robot_volume(registry: RegistryDep, name: str) -> Volume:
    from ..services import suggested_volume

    r = registry.get(name)
    try:
        volume = suggested_volume(r)
    except ValueError as exc:  # the library's sentence: no random pose shows a target to the tracker
        raise CockpitError(f"{name}: no working volume to suggest: {exc} (move the tracker or turn the targets' "
                           "axes in the cell file)") from None
    return Volume(robot=r.name, volume=volume)


@router.get("/cell")
def cell_info(cockpit: CockpitDep) -> CellInfo:
    T = cockpit.default_robot.T_world_tracker
    headless = cockpit.settings.headless
    cell = cockpit.cell_for(cockpit.default_robot.name)
    return CellInfo(robot=cockpit.default_robot.name, simulated=cockpit.cell_kind == "simulated", cell=cockpit.cell_kind,
                    description=cell.description, tracker_mm=(T[:3, 3] * 1000).round(3).tolist(),
                    viser_port=None if headless else cockpit.settings.viser_port,
                    scene_url=None if headless else "/scene/", headless=headless)
