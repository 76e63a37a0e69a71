"""The cockpit's web server: REST API (FastAPI) over the library, the browser page, and the 3D scene (viser).

``create_app(settings)`` builds the app; ``run(settings)`` serves it with uvicorn. The viser scene runs on its own
port (it cannot mount into FastAPI) unless the server is headless; the page at / embeds it.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Depends, FastAPI, File, Form, Header, HTTPException, Query, Request, UploadFile
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field

from kinematics.errors import CockpitError
from kinematics.measurements import read_measurements
from kinematics.robot import BUILTIN, load_robot

from .robots import RobotRegistry
from .services import (
    Jobs,
    SimulatedCell,
    calibration_job,
    diagnosis_job,
    evaluate_nominal,
    measure_job,
    suggested_volume,
)
from .store import Store

STATIC = Path(__file__).resolve().parents[1] / "static"
MAX_UPLOAD = 32 * 1024 * 1024


@dataclass
class Settings:
    data_dir: Path = field(default_factory=lambda: Path(os.environ.get("COCKPIT_DATA_DIR",
                                                                        Path.home() / ".local/share/cockpit")))
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = None
    headless: bool = False
    viser_port: int = 8080
    max_upload: int = MAX_UPLOAD
    workers: int = 2
    cell_seed: int = 7


def is_loopback(host: str) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class PoseSetCreate(BaseModel):
    robot: str = "kr360-rail"
    volume: list[float] = Field(default=[0, 1500, 300, 4000, 3200, 2300], min_length=6, max_length=6,
                                description="X0,Y0,Z0,X1,Y1,Z1 [mm], world frame")
    count: int = Field(default=60, ge=1, le=5000)
    method: str = Field(default="random", pattern="^(random|optimal)$")
    orientation_deg: float = Field(default=30.0, ge=0, le=180)
    rail: list[float] | None = Field(default=None, min_length=2, max_length=2)
    model: str = "seed"
    seed: int = 0


class MeasurementCreate(BaseModel):
    poseset: str


class CalibrationCreate(BaseModel):
    dataset: str
    robot: str = "kr360-rail"
    model: str = "seed"
    holdout: str | None = None
    select: str = Field(default="none", pattern="^(none|bic)$")
    holdout_tracker: str = Field(default="same", pattern="^(same|refit)$")
    seed: int = 0


class DiagnosisCreate(BaseModel):
    dataset: str
    robot: str = "kr360-rail"
    model: str = "rigid"
    holdout: str | None = None
    noise_mm: float | None = Field(default=None, gt=0)
    seed: int = 0


class SceneFocus(BaseModel):
    kind: str = Field(pattern="^(poseset|calibration|dataset|pose|robot)$")
    id: str | None = None
    joints: dict[str, float] | None = None
    pose: str | None = None
    """With a calibration: show the error vectors of this pose only (and the robot in it)."""


def _csv(text: str, filename: str) -> Response:
    return PlainTextResponse(text, media_type="text/csv",
                             headers={"Content-Disposition": f'attachment; filename="{filename}"'})


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    if not is_loopback(settings.host) and not settings.token:
        raise CockpitError(f"binding {settings.host} needs a token (--token or COCKPIT_TOKEN): every API call is "
                           "then checked against it")
    store = Store(settings.data_dir)
    jobs = Jobs(store, settings.workers)
    registry = RobotRegistry(store)
    robot = load_robot("kr360-rail")
    cells: dict[str, SimulatedCell] = {robot.name: SimulatedCell(robot, settings.cell_seed)}
    cell = cells[robot.name]

    def cell_for(name: str) -> SimulatedCell:
        """A simulated cell per robot (the demo cell for the default one)."""
        if name not in cells:
            cells[name] = SimulatedCell(registry.get(name), settings.cell_seed)
        return cells[name]
    scene = None
    if not settings.headless:
        from .scene import Scene

        scene = Scene(robot, cell, settings.viser_port, settings.host)

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI):  # noqa: ANN202
        yield
        jobs.shutdown()
        if scene is not None:
            scene.stop()

    app = FastAPI(title="Accurate-robot calibration cockpit", version="0.1.0", lifespan=lifespan,
                  docs_url=None, redoc_url=None,  # Swagger/ReDoc load from a CDN: /docs is our own page
                  description="Pose sets, measurements, calibrations and diagnoses of large serial robots.")
    app.state.store, app.state.jobs, app.state.cell, app.state.scene = store, jobs, cell, scene
    app.state.settings = settings

    def check_token(authorization: Annotated[str | None, Header()] = None,
                    x_cockpit_token: Annotated[str | None, Header()] = None,
                    token: Annotated[str | None, Query()] = None) -> None:
        if not settings.token:
            return
        given = x_cockpit_token or token or (authorization[7:] if authorization and
                                            authorization.startswith("Bearer ") else None)
        if not given or not secrets.compare_digest(given, settings.token):
            raise HTTPException(401, "missing or wrong token (header 'Authorization: Bearer …' or 'X-Cockpit-Token')")

    api = APIRouter(prefix="/api", dependencies=[Depends(check_token)])

    @app.exception_handler(CockpitError)
    async def cockpit_error(_: Request, exc: CockpitError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    async def upload_text(f: UploadFile) -> str:
        """An uploaded file as text, read in memory up to the size limit (413 past it, 422 if not UTF-8)."""
        raw = await f.read(settings.max_upload + 1)
        if len(raw) > settings.max_upload:
            raise HTTPException(413, f"{f.filename}: upload larger than {settings.max_upload // (1024 * 1024)} MiB")
        try:
            return raw.decode("utf-8-sig")
        except UnicodeDecodeError:
            raise HTTPException(422, f"{f.filename}: not a UTF-8 text file") from None

    def job_view(j: dict) -> dict:
        out = {k: j[k] for k in ("id", "kind", "status", "progress", "message", "params", "error", "created",
                                 "updated")}
        if j["status"] == "done":
            out["result"] = j["result"]
        live = jobs.live.get(j["id"])
        if live and j["status"] in ("running", "queued"):
            out["live"] = live
        return out

    def get_job(kind: str, job_id: str) -> dict:
        j = store.job(job_id)
        if j is None or j["kind"] != kind:
            raise HTTPException(404, f"no {kind} {job_id!r}")
        return j

    # ------------------------------------------------------------------ basics
    @api.get("/health")
    def health() -> dict:
        return {"status": "ok"}

    @api.get("/robots")
    def robots() -> list[dict]:
        return [{**registry.get(n).summary(), "custom": n not in BUILTIN} for n in registry.names()]

    @api.post("/robots", status_code=201)
    async def add_robot(cell: Annotated[UploadFile, File()], urdf: Annotated[UploadFile | None, File()] = None
                        ) -> dict:
        cell_text = await upload_text(cell)
        urdf_text = None if urdf is None else await upload_text(urdf)
        try:
            r = registry.add(cell_text, urdf_text, Path(cell.filename or "cell.toml").name)
        except CockpitError as exc:
            raise HTTPException(422, str(exc)) from None
        return {**r.summary(), "custom": True}

    @api.get("/robots/{name}/volume")
    def robot_volume(name: str) -> dict:
        r = registry.get(name)
        vol = [0, 1500, 300, 4000, 3200, 2300] if r.name == "kr360-rail" else suggested_volume(r)
        return {"robot": r.name, "volume": vol}

    @api.get("/cell")
    def cell_info() -> dict:
        T = robot.T_world_tracker
        return {"robot": robot.name, "simulated": True, "tracker_mm": (T[:3, 3] * 1000).round(3).tolist(),
                "viser_port": None if settings.headless else settings.viser_port, "headless": settings.headless}

    # ------------------------------------------------------------------ pose sets
    @api.post("/posesets", status_code=201)
    def create_poseset(body: PoseSetCreate) -> dict:
        from kinematics.poses import optimal_pose_set, random_pose_set

        r = registry.get(body.robot)
        vol = np.array(body.volume) / 1000.0
        if np.any(np.abs(vol[3:] - vol[:3]) < 1e-6):
            raise HTTPException(422, "volume must span a box: X0,Y0,Z0,X1,Y1,Z1 with every side longer than zero")
        rng = np.random.default_rng(body.seed)
        rail = None if body.rail is None else (min(body.rail) / 1000.0, max(body.rail) / 1000.0)
        try:
            if body.method == "optimal":
                ps = optimal_pose_set(r, vol, body.count, np.radians(body.orientation_deg), rng, spec=body.model,
                                      rail=rail)
            else:
                ps = random_pose_set(r, vol, body.count, np.radians(body.orientation_deg), rng, rail)
        except ValueError as exc:
            raise HTTPException(422, str(exc)) from None
        q_file = r.to_file(ps.q)
        lines = [",".join(["pose", *r.joint_names])] + [
            ",".join([str(k + 1), *(f"{v:.6f}" for v in q_file[k])]) for k in range(len(q_file))]
        summary = {"count": len(q_file), "collection_time_s": ps.collection_time_s,
                   "condition_number": ps.condition_number, "visible": int(ps.visible.sum()), "method": ps.method}
        pid = store.add_poseset(r.name, body.model_dump(), summary, "\n".join(lines) + "\n")
        if scene is not None:
            scene.set_robot(r)
            scene.show_poseset(ps.q, body.volume)
        return {"id": pid, "robot": r.name, **summary,
                "poses": [{"pose": str(k + 1), "joints": dict(zip(r.joint_names, np.round(q_file[k], 4).tolist(),
                                                                    strict=True))} for k in range(len(q_file))]}

    def need_poseset(pid: str) -> dict:
        p = store.poseset(pid)
        if p is None:
            raise HTTPException(404, f"no pose set {pid!r}")
        return p

    def need_dataset(did: str, with_csv: bool = False) -> dict:
        d = store.dataset(did, with_csv=with_csv)
        if d is None:
            raise HTTPException(404, f"no dataset {did!r}")
        return d

    @api.get("/posesets")
    def list_posesets() -> list[dict]:
        return store.posesets()

    @api.get("/posesets/{pid}")
    def get_poseset(pid: str) -> dict:
        return need_poseset(pid)

    @api.get("/posesets/{pid}/csv", response_class=PlainTextResponse)
    def poseset_csv(pid: str) -> Response:
        return _csv(need_poseset(pid)["csv"], f"poses_{pid}.csv")

    # ------------------------------------------------------------------ datasets
    @api.post("/datasets", status_code=201)
    async def upload_dataset(file: Annotated[UploadFile, File()], robot_name: Annotated[str, Form(alias="robot")]
                             = "kr360-rail") -> dict:
        text = await upload_text(file)
        r = registry.get(robot_name)
        name = Path(file.filename or "upload.csv").name  # a name only: no path reaches the file system
        try:
            data = read_measurements(name, r, text=text)
        except CockpitError as exc:
            raise HTTPException(422, str(exc)) from None
        did = store.add_dataset(r.name, name, data.n_poses, data.n_obs, "upload", text)
        return {"id": did, "poses": data.n_poses, "readings": data.n_obs, "warnings": data.warnings}

    @api.get("/datasets")
    def list_datasets() -> list[dict]:
        return store.datasets()

    @api.get("/datasets/{did}")
    def get_dataset(did: str) -> dict:
        return need_dataset(did)

    @api.get("/datasets/{did}/csv", response_class=PlainTextResponse)
    def dataset_csv(did: str) -> Response:
        return _csv(need_dataset(did, with_csv=True)["csv"], f"measurements_{did}.csv")

    @api.get("/datasets/{did}/nominal")
    def dataset_nominal(did: str) -> dict:
        d = need_dataset(did, with_csv=True)
        r = registry.get(d["robot"])
        return evaluate_nominal(r, read_measurements(d["name"], r, text=d["csv"]))

    # ------------------------------------------------------------------ jobs: measurements, calibrations, diagnoses
    @api.post("/measurements", status_code=202)
    def create_measurement(body: MeasurementCreate) -> dict:
        need_poseset(body.poseset)
        jid = jobs.submit("measurement", body.model_dump(), measure_job(cell_for, store))
        return {"id": jid, "status": "queued"}

    def _check_dataset(did: str | None, what: str) -> None:
        if did is not None and store.dataset(did) is None:
            raise HTTPException(404, f"no {what} dataset {did!r}")

    @api.post("/calibrations", status_code=202)
    def create_calibration(body: CalibrationCreate) -> dict:
        _check_dataset(body.dataset, "training")
        _check_dataset(body.holdout, "held-out")
        from kinematics.spec import parse_spec

        parse_spec(registry.get(body.robot), body.model)  # a bad spec is a 400 now, not a failed job later
        jid = jobs.submit("calibration", body.model_dump(), calibration_job(store, registry.get))
        return {"id": jid, "status": "queued"}

    @api.post("/diagnoses", status_code=202)
    def create_diagnosis(body: DiagnosisCreate) -> dict:
        _check_dataset(body.dataset, "training")
        _check_dataset(body.holdout, "held-out")
        from kinematics.spec import parse_spec

        parse_spec(registry.get(body.robot), body.model)
        jid = jobs.submit("diagnosis", body.model_dump(), diagnosis_job(store, registry.get))
        return {"id": jid, "status": "queued"}

    for kind, path in (("measurement", "measurements"), ("calibration", "calibrations"), ("diagnosis", "diagnoses")):
        def make(kind: str = kind, path: str = path) -> None:
            @api.get(f"/{path}", name=f"list_{path}")
            def list_jobs() -> list[dict]:
                return store.jobs(kind)

            @api.get(f"/{path}/{{jid}}", name=f"get_{kind}")
            def read_job(jid: str) -> dict:
                return job_view(get_job(kind, jid))

            @api.delete(f"/{path}/{{jid}}", name=f"cancel_{kind}")
            def cancel_job(jid: str) -> dict:
                j = get_job(kind, jid)
                if j["status"] in ("done", "failed", "cancelled"):
                    raise HTTPException(409, f"{kind} {jid} is {j['status']}: nothing to cancel")
                jobs.cancel(jid)
                return {"id": jid, "status": "cancelling"}

            @api.get(f"/{path}/{{jid}}/{{artifact}}", name=f"export_{kind}")
            def export(jid: str, artifact: str) -> Response:
                get_job(kind, jid)
                names = {"params": "params.json", "urdf": "calibrated.urdf", "report": "report.json",
                         "html": "report.html"}
                if artifact not in names:
                    raise HTTPException(404, f"no export {artifact!r}: exports are {', '.join(names)}")
                found = store.artifact(jid, names[artifact])
                if found is None:
                    raise HTTPException(404, f"{kind} {jid} has no {artifact} (not done, or not made by a {kind})")
                media, body = found
                return Response(body, media_type=media,
                                headers={"Content-Disposition": f'inline; filename="{kind}_{jid}_{names[artifact]}"'})
        make()

    # ------------------------------------------------------------------ scene
    @api.post("/scene/focus")
    def scene_focus(body: SceneFocus) -> dict:
        if scene is None:
            raise HTTPException(409, "the server is headless: no 3D scene")
        if body.kind == "robot" and body.id:
            scene.set_robot(registry.get(body.id))
        elif body.kind == "calibration" and body.id:
            j = get_job("calibration", body.id)
            if j["status"] != "done":
                raise HTTPException(409, f"calibration {body.id} is {j['status']}")
            scene.set_robot(registry.get(j["params"]["robot"]))
            res = j["result"]["residuals"]
            if body.pose is not None and body.pose not in res["pose"]:
                raise HTTPException(404, f"pose {body.pose!r} is not among the held-out readings of {body.id}")
            scene.show_errors(res, body.pose)
        elif body.kind == "poseset" and body.id:
            p = need_poseset(body.id)
            from kinematics.measurements import read_poses
            r = registry.get(p["robot"])
            _, q, _ = read_poses("poses", r, text=p["csv"])
            scene.set_robot(r)
            scene.show_poseset(q, p["params"].get("volume"))
        elif body.kind == "pose" and body.joints:
            scene.set_joints(body.joints)
        return {"ok": True}

    @api.get("/scene/live")
    def scene_live(job: str) -> dict:
        live = jobs.live.get(job, {})
        if scene is not None and live.get("live_points"):
            scene.show_live(live["live_points"])
        return {"points": live.get("live_points", [])}

    app.include_router(api)

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/docs", include_in_schema=False)
    def docs() -> FileResponse:
        return FileResponse(STATIC / "docs.html")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    return app


def run(settings: Settings) -> None:
    import uvicorn

    app = create_app(settings)
    url = f"http://{settings.host}:{settings.port}"
    print(f"cockpit: {url}" + ("" if settings.headless else f"  (3D scene on port {settings.viser_port})")
          + f"; data in {settings.data_dir}", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")


