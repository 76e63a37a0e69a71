"""The 3D scene: what it shows (a robot, a pose, a pose set, a calibration's error vectors) and the live
readings of a running measurement. Only POST changes the scene. ``?client=TAB`` names the browser tab whose own
scene is meant (issue 22 #4); without it, the server-wide scene every client sees (as before)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from kinematics.errors import CockpitError
from kinematics.robot import Robot

from ..errors import CONFLICT, ERRORS, Conflict, NotFound
from ..scene.clients import TAB_PATTERN
from .deps import CockpitDep, JobsDep
from .jobs import need_job

router = APIRouter(tags=["scene"], responses=ERRORS)


class SceneFocus(BaseModel):
    kind: str = Field(pattern="^(poseset|calibration|dataset|pose|robot|clear)$")
    """``clear``: take the error vectors out (a failed fit shown, or no calibration open)."""
    id: str | None = None
    joints: dict[str, Annotated[float, Field(allow_inf_nan=False)]] | None = Field(default=None, max_length=64)
    """With ``pose``: joint values in file units (deg, mm) by name, within the robot's limits."""
    pose: str | None = None
    """With a calibration: show the error vectors of this pose only (and the robot in it)."""


class Ok(BaseModel):
    ok: bool


Client = Annotated[str | None, Query(pattern=TAB_PATTERN, description=(
    "The browser tab whose 3D scene is meant (the tab id its scene frame connected with): that tab's scene only. "
    "None: the server-wide scene, which every client sees (the behaviour before per-tab scenes)."))]


def scene_view(cockpit: CockpitDep, client: str | None):
    """The view a request means: its tab's (409 when that tab has no 3D scene connected) or the server-wide one."""
    try:
        return cockpit.need_scene().view(client)
    except LookupError as exc:
        raise Conflict(str(exc)) from None


class LivePoints(BaseModel):
    points: list[list[float]]
    """The latest SMR readings [mm] in the tracker frame of a running measurement (empty once it has ended)."""


def check_joints(robot: Robot, joints: dict[str, float]) -> None:
    """Every name a joint of ``robot`` and every value within its limits (file units); the 422 names the joint."""
    for name, v in joints.items():
        if name not in robot.joint_names:
            raise CockpitError(f"joints: {robot.name} has no joint {name!r}; its joints: {', '.join(robot.joint_names)}")
        j = robot.joints[robot.joint_names.index(name)]
        lo, hi = j.lower * j.file_scale, j.upper * j.file_scale
        if not lo - 1e-9 <= v <= hi + 1e-9:
            raise CockpitError(f"joints: {name} = {v:g} {j.unit} is outside its limits [{lo:g}, {hi:g}] {j.unit}")


@router.post("/scene/focus", responses=CONFLICT)
def scene_focus(cockpit: CockpitDep, body: SceneFocus, client: Client = None) -> Ok:
    scene = scene_view(cockpit, client)
    if body.kind == "robot" and body.id:
        scene.set_robot(cockpit.registry.get(body.id))
    elif body.kind == "calibration" and body.id:
        j = need_job(cockpit.store, "calibration", body.id)
        if j["status"] != "done":
            raise Conflict(f"calibration {body.id} is {j['status']}")
        scene.set_robot(cockpit.registry.get(j["params"]["robot"]))
        res = j["result"]["residuals"]
        if body.pose is not None and body.pose not in res["pose"]:
            raise NotFound(f"pose {body.pose!r} is not among the held-out readings of {body.id}")
        scene.show_errors(res, body.pose)
        scene.show_envelope(j["result"]["report"].get("envelope"))
    elif body.kind == "poseset" and body.id:
        from kinematics.measurements import read_poses

        p = cockpit.store.need_poseset(body.id)
        r = cockpit.registry.get(p["robot"])
        ids, q, _ = read_poses("poses", r, text=p["csv"])
        scene.set_robot(r)
        scene.show_poseset(q, p["params"].get("volume"), ids)
    elif body.kind == "pose" and body.joints:
        check_joints(scene.robot, body.joints)
        scene.set_joints(body.joints)
    elif body.kind == "clear":
        scene.clear_errors()
    return Ok(ok=True)


@router.get("/scene/state", responses=CONFLICT)
def scene_state(cockpit: CockpitDep, client: Client = None) -> dict:
    """Read only (of the tab ``client``'s scene, or the server-wide one): the robot shown, the pose last clicked in
    the scene (``selected``: pose id, ``source`` ``reading``/``poseset``, ``index``, ``seq`` growing on every
    click), layers shown, error-vector scale and colour legend [mm], the compensated TCPs' σ colours (``sigma``),
    the envelope drawn, camera framing."""
    return scene_view(cockpit, client).state()


@router.get("/scene/live")
def scene_live(jobs: JobsDep, job: str) -> LivePoints:
    """Read only: the measurement job itself draws its readings into the scene as it runs."""
    return LivePoints(points=jobs.live(job).get("live_points", []))
