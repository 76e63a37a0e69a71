"""Datasets: measurement files uploaded, imported from a tracker's export or measured on the cell; list, read,
download, nominal accuracy."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, File, Form, Response, UploadFile, status
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict

from kinematics.copies import copies_warnings
from kinematics.errors import DataFileError
from kinematics.measurements import file_robot, read_measurements

from ..errors import ERRORS, TOO_LARGE
from ..services import evaluate_nominal
from .deps import CockpitDep, StoreDep, upload_text
from .exports import CSV_OK, csv_response

router = APIRouter(tags=["datasets"], responses=ERRORS)


class DatasetCreated(BaseModel):
    id: str
    poses: int
    readings: int
    warnings: list[str]


class ImportRow(BaseModel):
    """One mapped row of the export: its line, the pose it matched, x, y, z [mm], time [s] and temperature [°C]."""

    line: int
    pose: str
    target: str
    x: float
    y: float
    z: float
    time_s: float | None
    temp_c: float | None


class ImportResult(BaseModel):
    """A tracker export mapped to a pose set: the first rows, every unmatched row (``file:line: why``, the first
    :data:`MAX_UNMATCHED`), and the stored dataset's ``id`` once accepted (``preview`` false)."""

    preview: bool
    id: str | None
    name: str
    poses: int
    readings: int
    rows: list[ImportRow]
    unmatched: list[str]
    n_unmatched: int
    warnings: list[str]


MAX_UNMATCHED = 200


class DatasetRow(BaseModel):
    id: str
    robot: str
    name: str
    created: float
    n_poses: int
    n_readings: int
    source: str


class Evaluation(BaseModel):
    """Accuracy statistics (README "REPORT.json"): targets, all_targets, tcp, two_tcp_150mm, orientation …"""

    model_config = ConfigDict(extra="allow")
    targets: dict


@router.post("/datasets", status_code=201, responses=TOO_LARGE)
async def upload_dataset(cockpit: CockpitDep, file: Annotated[UploadFile, File()],
                         robot_name: Annotated[str | None, Form(alias="robot")] = None) -> DatasetCreated:
    """A measurement CSV; a bad file → 422 with the parser's message (file, line, problem). Without ``robot``: the
    robot the file's header comment names, else kr360-rail; a file for another robot than ``robot`` → 422 naming
    it."""
    text = await upload_text(file, cockpit.settings)
    name = Path(file.filename or "upload.csv").name  # a name only: no path reaches the file system
    named = file_robot(name, text=text)
    robot_name = robot_name or (named[0] if named else "kr360-rail")
    r = await run_in_threadpool(cockpit.registry.get, robot_name)  # an added robot may load its URDF
    if named and named[0] != r.name:
        raise DataFileError(name, named[1], f"the file is for robot {named[0]} ({named[2]!r}), not {r.name}: choose "
                                            f"the robot {named[0]}, or give {r.name}'s file")
    data = await run_in_threadpool(read_measurements, name, r, text=text)
    warnings = data.warnings + await run_in_threadpool(copies_warnings, data, name)
    did = cockpit.store.add_dataset(r.name, name, data.n_poses, data.n_obs, "upload", text)
    return DatasetCreated(id=did, poses=data.n_poses, readings=data.n_obs, warnings=warnings)


@router.post("/datasets/import", responses=TOO_LARGE)
async def import_dataset(cockpit: CockpitDep, response: Response, file: Annotated[UploadFile, File()],
                         mapping: Annotated[UploadFile, File(description="the tracker's mapping (TOML)")],
                         poseset: Annotated[str, Form()], preview: Annotated[bool, Form()] = True) -> ImportResult:
    """A tracker's text export mapped (``mapping``, TOML) to the stored pose set it measured: ``preview`` (the
    default) returns the first mapped rows and every unmatched row, storing nothing; ``preview=false`` stores the
    dataset as an upload does (201, its ``id``). A bad mapping or export → 422 naming the file and the key or line."""
    from kinematics.tracker_import import import_for_poses
    from kinematics.tracker_mapping import parse_mapping

    ps = cockpit.store.need_poseset(poseset)
    text = await upload_text(file, cockpit.settings)
    name = Path(file.filename or "export.txt").name  # names only: nothing of the request reaches the file system
    m = parse_mapping(await upload_text(mapping, cockpit.settings), Path(mapping.filename or "mapping.toml").name)
    robot = await run_in_threadpool(cockpit.registry.get, ps["robot"])
    imp = await run_in_threadpool(import_for_poses, name, robot, f"pose set {ps['id']}", m, text, ps["csv"])
    data = imp.dataset
    did = None
    if not preview:
        imp.warnings += await run_in_threadpool(copies_warnings, data, name)
        did = cockpit.store.add_dataset(robot.name, name, data.n_poses, data.n_obs, "import", imp.text)
        response.status_code = status.HTTP_201_CREATED
    return ImportResult(preview=preview, id=did, name=name, poses=data.n_poses, readings=data.n_obs,
                        rows=[ImportRow.model_validate(r) for r in imp.preview()],
                        unmatched=imp.unmatched[:MAX_UNMATCHED], n_unmatched=len(imp.unmatched), warnings=imp.warnings)


@router.get("/datasets")
def list_datasets(store: StoreDep) -> list[DatasetRow]:
    return [DatasetRow.model_validate(d) for d in store.datasets()]


@router.get("/datasets/{did}")
def get_dataset(store: StoreDep, did: str) -> DatasetRow:
    return DatasetRow.model_validate(store.need_dataset(did))


@router.get("/datasets/{did}/csv", response_model=None, responses=CSV_OK)
def dataset_csv(store: StoreDep, did: str) -> Response:
    return csv_response(store.need_dataset(did, with_csv=True)["csv"], f"measurements_{did}.csv")


@router.get("/datasets/{did}/nominal")
def dataset_nominal(cockpit: CockpitDep, did: str) -> Evaluation:
    d = cockpit.store.need_dataset(did, with_csv=True)
    r = cockpit.registry.get(d["robot"])
    return Evaluation.model_validate(evaluate_nominal(r, read_measurements(d["name"], r, text=d["csv"])))
