"""Routes the browser page needs beyond the core API: the history, one calibration's view, compensation, plotly.

- ``GET /api/history?robot=`` — every pose set, data set (identical uploads folded into one entry), calibration,
  diagnosis and filtered robot program of a robot, newest first, each with the summary the page lists.
- ``GET /api/views/calibrations/{id}`` — one calibration as the page shows it: the residual table with each
  reading's time and temperature, the parameter table (value, σ, unit, active, strongest correlations) and the
  identifiability result.
- ``POST /api/compensations`` — multipart ``file`` (target poses) + ``calibration`` (+ ``frame``, ``tcp`` by name;
  ``?client=TAB`` the browser tab whose 3D scene shows the compensated TCPs, else the server-wide scene):
  the joint commands of the calibrated model with their reached errors and why a target is missed, as rows and as
  the CSV of ``cockpit compensate`` (the same code: ``services.compensate_targets``); per row ``sigma_mm`` (σ per
  axis of the compensated TCP; null where not reached), ``outside``, ``outside_by``; ``outside_share`` (of the
  targets), ``cover_poses`` (the N of "measure N more poses there": ``POST /api/posesets/cover``; 0 when none is
  outside), ``sigma_bands_mm`` (the σ colours' bounds: green ≤ the first, amber ≤ the second, red beyond; 1.5× and
  3× the median σ of the calibration's own poses, :func:`sigma_bands`). The 3D
  scene shows the reached targets' TCPs in those colours.
- ``GET /api/warmup`` — whether the server is still preparing (``cockpit serve`` compiles and loads the solver's
  kernels in the background at start: the first pose set of a fresh install waited 14–63 s for them).
- ``GET /vendor/plotly.min.js`` — plotly.js from the installed ``plotly`` Python package (no CDN, no copy in
  the repository); a library file, the same for everyone, so it is served like the page itself.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, File, Form, Response, UploadFile
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse

from kinematics.errors import CockpitError
from kinematics.robot import Robot

from ..errors import ERRORS, Conflict, NotFound
from ..store import Store
from .deps import CockpitDep, RegistryDep, SettingsDep, StoreDep, upload_text
from .jobs import need_job
from .scene import Client

router = APIRouter(tags=["page"], responses=ERRORS)
log = logging.getLogger("cockpit.page")
vendor = APIRouter(include_in_schema=False)
MAX_TARGETS = 2000


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _job_robot(store: Store, job: dict) -> str | None:
    params = job.get("params") or {}
    if "robot" in params:
        return params["robot"]
    ps = store.poseset(params.get("poseset", "")) if params.get("poseset") else None
    return None if ps is None else ps["robot"]


def _calibration_entry(j: dict) -> dict:
    p = j["params"] or {}
    out = {"id": j["id"], "status": j["status"], "created": j["created"], "dataset": p.get("dataset"),
           "model": p.get("model"), "error": j["error"], "message": j["message"]}
    res = j.get("result") or {}
    hold = res.get("holdout") or {}
    if hold.get("calibrated"):
        out["holdout_rms_mm"] = hold["calibrated"]["targets"]["rms_mm"]
        out["holdout_nominal_rms_mm"] = hold["nominal"]["targets"]["rms_mm"]
    if res.get("training"):
        out["training_rms_mm"] = res["training"]["rms_mm"]
        out["converged"] = res["training"].get("converged")
        out["n_parameters"] = res["report"].get("n_parameters_fitted")
    return out


def _diagnosis_entry(j: dict) -> dict:
    p = j["params"] or {}
    out = {"id": j["id"], "status": j["status"], "created": j["created"], "dataset": p.get("dataset"),
           "model": p.get("model"), "error": j["error"], "message": j["message"]}
    rep = (j.get("result") or {}).get("report")
    if rep:
        v = rep.get("verdict", {})
        out.update(verdict=v.get("status"), baseline_rms_mm=rep.get("baseline", {}).get("holdout_rms_mm"),
                   remaining_rms_mm=v.get("remaining_rms_mm"), added=[f"{s['effect']}@{s['location']}"
                                                                       for s in rep.get("steps", [])])
    return out


@router.get("/history")
def history(store: StoreDep, robot: str) -> dict:
    """Everything stored for ``robot``, newest first; data sets with the same content are one entry."""
    posesets = [{"id": p["id"], "created": p["created"], "count": p["summary"].get("count"),
                 "method": p["summary"].get("method"), "volume": p["params"].get("volume")}
                for p in store.posesets() if p["robot"] == robot]
    datasets: list[dict] = []
    by_sha: dict[str, dict] = {}
    for d in store.datasets():
        if d["robot"] != robot:
            continue
        full = store.dataset(d["id"], with_csv=True)
        sha = _sha(full["csv"]) if full else d["id"]
        if sha in by_sha:  # the same file again: one entry, the copies named
            by_sha[sha]["duplicates"].append(d["id"])
            continue
        entry = {**d, "sha": sha, "duplicates": []}
        by_sha[sha] = entry
        datasets.append(entry)
    def jobs_of(kind: str, entry: Callable[[dict], dict]) -> list[dict]:
        return [entry((store.job(row["id"]) or row) if row["status"] == "done" else row)
                for row in store.jobs(kind) if _job_robot(store, row) == robot]
    cals, diags = jobs_of("calibration", _calibration_entry), jobs_of("diagnosis", _diagnosis_entry)
    measurements = [{"id": j["id"], "status": j["status"], "created": j["created"],
                     "poseset": (j["params"] or {}).get("poseset"), "error": j["error"]}
                    for j in store.jobs("measurement") if _job_robot(store, j) == robot]

    programs = [{"id": j["id"], "created": j["created"], **(j["params"] or {})}  # filtered robot programs
                for j in store.jobs("program_filter") if _job_robot(store, j) == robot]

    def newest(xs: list[dict]) -> list[dict]:
        return sorted(xs, key=lambda x: -x["created"])
    return {"robot": robot, "posesets": newest(posesets), "datasets": newest(datasets),
            "measurements": newest(measurements), "calibrations": newest(cals), "diagnoses": newest(diags),
            "programs": newest(programs)}


def _done_calibration(store: Store, cid: str) -> dict:
    j = need_job(store, "calibration", cid)
    if j["status"] != "done":
        raise Conflict(f"calibration {cid} is {j['status']}" + (f": {j['error']}" if j["error"] else ""))
    return j


def _parameter_table(doc: dict, report: dict) -> list[dict]:
    """PARAMS.json records with their strongest correlations (from the report's list) and fixed reasons."""
    corr: dict[str, list[dict]] = {}
    for c in report.get("correlations") or []:
        corr.setdefault(c["a"], []).append({"with": c["b"], "correlation": c["correlation"]})
        corr.setdefault(c["b"], []).append({"with": c["a"], "correlation": c["correlation"]})
    ident = report.get("identifiability") or {}
    dependent = {d["parameter"]: d.get("depends_on", []) for d in ident.get("dependent") or []}
    fixed = set(report.get("fixed_parameters") or [])
    rows = []
    for rec in doc.get("parameters", []):
        name = rec["name"]
        rows.append({**rec, "correlations": sorted(corr.get(name, []), key=lambda c: -abs(c["correlation"]))[:3],
                     "dependent_on": dependent.get(name), "fixed_reason": "dependent" if name in dependent else
                     ("fixed" if name in fixed or not rec.get("active", True) else None)})
    return rows


@router.get("/views/calibrations/{cid}")
def calibration_view(store: StoreDep, registry: RegistryDep, cid: str) -> dict:
    """One done calibration as the page shows it (the residuals gain each reading's time and temperature)."""
    from kinematics.measurements import read_measurements

    j = _done_calibration(store, cid)
    res, params = j["result"], j["params"]
    table = dict(res["residuals"])
    # time and temperature per reading, from the data set the held-out readings came from
    src = params.get("holdout") or params.get("dataset")
    row = store.dataset(src, with_csv=True) if src else None
    time_s: list[float | None] = [None] * len(table["pose"])
    temp_c: list[float | None] = [None] * len(table["pose"])
    if row is not None:
        try:
            data = read_measurements(row["name"], registry.get(row["robot"]), text=row["csv"])
        except CockpitError:
            data = None
        if data is not None:
            at = {pid: k for k, pid in enumerate(data.pose_ids)}
            for i, pid in enumerate(table["pose"]):
                k = at.get(pid)
                if k is not None and data.time_s is not None:
                    time_s[i] = round(float(data.time_s[k]), 3)
                if k is not None and data.temp_c is not None:
                    temp_c[i] = round(float(data.temp_c[k]), 3)
    table["time_s"], table["temp_c"] = time_s, temp_c
    found = store.artifact(cid, "params.json")
    doc = json.loads(found[1]) if found else {}
    report = res["report"]
    return {"id": cid, "params": params, "created": j["created"], "training": res["training"],
            "holdout": res.get("holdout"), "residuals": table, "parameters": _parameter_table(doc, report),
            "identifiability": report.get("identifiability"), "correlations": report.get("correlations") or [],
            "outliers": report.get("outliers") or [], "model": report.get("model"),
            "n_parameters_fitted": report.get("n_parameters_fitted"), "warnings": report.get("warnings") or []}


def _model_of(store: Store, robot: Robot, cid: str) -> Any:
    """The calibrated model of a done calibration, from its stored PARAMS.json."""
    import tempfile

    from kinematics.params_io import load_params

    found = store.artifact(cid, "params.json")
    if found is None:
        raise Conflict(f"calibration {cid} has no parameters")
    with tempfile.TemporaryDirectory() as tmp:  # the stored document, never a path from the request
        p = Path(tmp) / "params.json"
        p.write_text(found[1])
        model, _ = load_params(p, robot)
    return model


@router.post("/compensations")
async def compensate(cockpit: CockpitDep, settings: SettingsDep,
                     file: Annotated[UploadFile, File()], calibration: Annotated[str, Form()],
                     frame: Annotated[str, Form(pattern="^(tracker|world)$")] = "tracker",
                     tcp: Annotated[str | None, Form()] = None, client: Client = None) -> dict:
    """Joint commands putting the calibrated TCP on the uploaded target poses, with the reached errors; the
    compensated TCPs drawn in the 3D scene (of the tab ``client``, or the server-wide one), coloured by their σ."""
    j = _done_calibration(cockpit.store, calibration)
    text = await upload_text(file, settings)
    robot = cockpit.registry.get(j["params"]["robot"])
    name = Path(file.filename or "targets.csv").name  # a name only: no path reaches the file system
    out, tcp_world = await run_in_threadpool(_compensate, cockpit.store, robot, calibration, name, text, frame,
                                             tcp or None)
    if cockpit.scene is not None:
        try:
            view = await run_in_threadpool(cockpit.scene.view, client)  # a connecting tab's waits for it
        except LookupError:  # the tab's 3D scene is not connected (a frame not loaded): the answer stands alone
            return out
        sig = [r["sigma_mm"] for r in out["rows"] if r["joints"] is not None]
        await run_in_threadpool(view.set_robot, robot)
        await run_in_threadpool(view.show_sigma, tcp_world, np.array(sig, dtype=float), out["sigma_bands_mm"])
    return out


BAND_POSES = 200
"""At most this many of a calibration's poses give the σ its compensations' colours are measured against."""


def sigma_bands(store: Store, job: dict, model: Any, tcp: str | None, frame: str) -> list[float]:
    """The σ colour bands [mm] of a calibration's compensations: green up to 1.5×, amber up to 3× the σ the model
    has where it was measured — the median σ per axis of the TCP (``tcp``, in ``frame``) over its data set's poses
    (at most :data:`BAND_POSES`, evenly spread), the same σ as the compensation's, inside the envelope; red beyond.
    A calibration without a covariance: its held-out RMS / √3 (its training RMS without a held-out part)."""
    from kinematics.compensate import model_for_tcp
    from kinematics.envelope import Envelope
    from kinematics.prediction import limits

    from ..services import load_dataset

    res = job["result"]
    held = (((res.get("holdout") or {}).get("calibrated") or {}).get("targets") or {}).get("rms_mm")
    own = float(held if held is not None else res["training"]["rms_mm"]) / np.sqrt(3.0)
    try:
        data = load_dataset(store, job["params"]["dataset"], model.robot)
    except (CockpitError, NotFound):  # its data set removed: the RMS figure
        return [round(1.5 * own, 6), round(3.0 * own, 6)]
    at = np.unique(np.linspace(0, data.n_poses - 1, min(data.n_poses, BAND_POSES)).round().astype(int))
    env = Envelope.from_json(model.envelope) if model.envelope is not None else None
    lim = limits(model_for_tcp(model, tcp), data.q[at], data.context(at), env, frame)
    if lim.sigma is not None:
        own = float(np.median(lim.sigma[:, -1])) * 1e3
    return [round(1.5 * own, 6), round(3.0 * own, 6)]


def _compensate(store: Store, robot: Robot, cid: str, name: str, text: str, frame: str, tcp: str | None
                ) -> tuple[dict, np.ndarray]:
    """The compensation's JSON and the world positions [m] of its reached targets' calibrated TCPs."""
    from kinematics.cover import cover_count
    from kinematics.envelope import outside_columns
    from kinematics.measurements import read_pose_context, read_targets

    from ..services import compensate_targets

    tg = read_targets(name, robot, text=text)
    if len(tg.pose_ids) > MAX_TARGETS:
        raise CockpitError(f"{name}: {len(tg.pose_ids)} targets; at most {MAX_TARGETS} per request")
    model = _model_of(store, robot, cid)
    res, lines, outside = compensate_targets(model, tg, frame, tcp, f"calibration {cid}",
                                             read_pose_context(name, robot, text=text), where=name)
    q_file = robot.to_file(res.q)
    table = [ln.split(",") for ln in lines if not ln.startswith("#")]  # the CSV's own σ: the JSON says the same
    at = table[0].index("sigma_mm")
    sigma = [float(row[at]) if row[at] else None for row in table[1:]]
    # a target not reached has no joint command (null), as its CSV row has empty joint cells
    rows = [{"pose": pid, "joints": dict(zip(robot.joint_names, np.round(q_file[k], 6).tolist(), strict=True))
             if res.reached[k] else None,
             "pos_err_um": float(res.pos_err[k] * 1e6), "rot_err_urad": float(res.rot_err[k] * 1e6),
             "converged": bool(res.converged[k]), "within_limits": bool(res.within_limits[k]),
             "reason": res.reason[k], "sigma_mm": sigma[k], "outside": outside_columns(outside[k])[0],
             "outside_by": outside_columns(outside[k])[1]} for k, pid in enumerate(tg.pose_ids)]
    ok = res.reached
    n_out = int(sum(bool(o) for o in outside))
    out = {"calibration": cid, "frame": frame, "tcp": tcp or (robot.tcps[0].name if robot.tcps else "TCP"),
           "targets": len(rows), "not_reached": int(np.sum(~ok)), "outside": n_out,
           "outside_share": n_out / len(rows) if rows else 0.0,
           "cover_poses": cover_count(model) if n_out else 0,
           "sigma_bands_mm": sigma_bands(store, need_job(store, "calibration", cid), model, tcp, frame),
           "max_pos_err_um": float(res.pos_err[ok].max(initial=0) * 1e6),
           "max_rot_err_urad": float(res.rot_err[ok].max(initial=0) * 1e6),
           "joints": robot.joint_names, "rows": rows, "csv": "\n".join(lines) + "\n"}
    from kinematics.compensate import model_for_tcp

    shown = model_for_tcp(model, tcp)
    tcp_world = shown.predict(res.q[ok], frame="world").points[:, -1] if ok.any() else np.zeros((0, 3))
    return out, tcp_world


@vendor.get("/vendor/plotly.min.js")
def plotly_js() -> FileResponse:
    """plotly.js as the installed plotly package ships it (its ``package_data/plotly.min.js``)."""
    import plotly

    path = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    if not path.is_file():
        raise NotFound("the installed plotly package has no plotly.min.js")
    return FileResponse(path, media_type="text/javascript", headers={"Cache-Control": "max-age=86400"})


FAVICON = (b'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 16 16"><rect width="16" height="16" rx="3" '
           b'fill="#1d2733"/><circle cx="8" cy="8" r="3.5" fill="none" stroke="#4caf50" stroke-width="1.6"/>'
           b'<circle cx="8" cy="8" r="1.2" fill="#fff"/></svg>')
"""The page's icon (a tracker's target on the header's colour): the browser asked for /favicon.ico and got 404."""


@vendor.get("/favicon.svg")
@vendor.get("/favicon.ico")
def favicon() -> Response:
    return Response(FAVICON, media_type="image/svg+xml", headers={"Cache-Control": "max-age=86400"})


WARMUP: dict[str, Any] = {"status": "idle", "seconds": None, "error": None}
"""The background warm-up's state: idle (none started: an app made without ``cockpit serve``), preparing, ready,
failed (said, never fatal: the kernels then compile on first use)."""


def start_warmup() -> threading.Thread:
    """Compile (or load from numba's cache) every kernel and make one small pose set, in a thread of its own."""
    WARMUP.update(status="preparing", seconds=None, error=None)

    def run() -> None:
        t0 = time.perf_counter()
        try:
            from kinematics.poses import random_pose_set
            from kinematics.robot import load_robot
            from kinematics.warmup import compile_kernels

            from ..services import DEFAULT_VOLUME_MM

            compile_kernels(parallel=False)
            random_pose_set(load_robot("kr360-rail"), np.asarray(DEFAULT_VOLUME_MM) / 1000.0, 3, np.radians(30.0),
                            np.random.default_rng(0), None)
            WARMUP.update(status="ready", seconds=round(time.perf_counter() - t0, 2))
        except Exception as exc:  # noqa: BLE001 - the warm-up only saves time: a failure is one line, not fatal
            log.warning("warm-up failed (the kernels compile on first use instead): %s", exc)
            WARMUP.update(status="failed", error=str(exc), seconds=round(time.perf_counter() - t0, 2))

    t = threading.Thread(target=run, name="cockpit-warmup", daemon=True)
    t.start()
    return t


@router.get("/warmup")
def warmup_state() -> dict:
    """``{"status": "idle" | "preparing" | "ready" | "failed", "seconds", "error"}``."""
    return dict(WARMUP)
