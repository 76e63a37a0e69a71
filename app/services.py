"""Services between the routes and the library: the cell adapter, background jobs, and the job bodies.

Long work runs in a small thread pool, never on the event loop; each job has a cancel flag that the library's
``should_stop`` reads, and writes its progress to the store (throttled) so any number of clients can poll it.
"""

from __future__ import annotations

import json
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from kinematics.calibrate import calibrate, split_holdout
from kinematics.compensate import export_urdf
from kinematics.diagnosis import DiagnoseOptions, diagnose
from kinematics.errors import CockpitError
from kinematics.measurements import Dataset, format_measurements, read_measurements
from kinematics.model import FlexibleModel
from kinematics.params_io import params_document
from kinematics.robot import Robot, load_robot
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate
from kinematics.threads import limit_blas_threads
from kinematics.validation import evaluate

from .store import Store


class Cancelled(Exception):
    pass


class CellAdapter(Protocol):
    """A robot cell the cockpit can measure poses on: a simulator here, a controller + tracker later."""

    robot: Robot

    def measure(self, q: np.ndarray) -> list[tuple[str, np.ndarray, float, float]]:
        """Drive to ``q`` (dof,) [rad, m] and read every visible target: (name, xyz [m] tracker, time_s, temp_c)."""
        ...


class SimulatedCell:
    """The demo cell: a hidden "real" robot with seed-like effects and tracker noise, one collection clock."""

    def __init__(self, robot: Robot, seed: int = 7, effects: str = "seed"):
        self.robot = robot
        self.rng = np.random.default_rng(seed)
        self.truth = draw_truth(robot, effects_for(robot, effects), self.rng)
        self.opts = SimOptions(noise="tracker")
        self.clock = 0.0
        self.q_last: np.ndarray | None = None
        self.lock = threading.Lock()

    def measure(self, q: np.ndarray) -> list[tuple[str, np.ndarray, float, float]]:
        with self.lock:
            sim = simulate(self.robot, q[None], self.truth, self.rng, self.opts, t0=self.clock, q_before=self.q_last)
            self.q_last = q.copy()
            d = sim.data
            if d.n_obs:
                self.clock = float(np.max(sim.time_obs)) + self.opts.read_s
            temp = float(d.temp_c[0]) if d.temp_c is not None and d.n_poses else 20.0
            return [(d.target_names[d.obs_target[k]], d.xyz[k], float(sim.time_obs[k]), temp) for k in range(d.n_obs)]


@dataclass
class JobContext:
    store: Store
    job_id: str
    cancel: threading.Event
    last_write: float = 0.0
    extra: dict = field(default_factory=dict)

    def progress(self, frac: float, message: str = "", force: bool = False, **live: object) -> None:
        if self.cancel.is_set():
            raise Cancelled()
        now = time.time()
        if live:
            self.extra.update(live)
        if force or now - self.last_write > 0.2:
            self.last_write = now
            self.store.update_job(self.job_id, progress=float(min(max(frac, 0.0), 1.0)), message=message)

    def should_stop(self) -> bool:
        return self.cancel.is_set()


class Jobs:
    """Runs job bodies in background threads and keeps their cancel flags."""

    def __init__(self, store: Store, workers: int = 2):
        self.store = store
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="cockpit-job",
                                       initializer=limit_blas_threads)
        self.cancels: dict[str, threading.Event] = {}
        self.live: dict[str, dict] = {}

    def submit(self, kind: str, params: dict, body: Callable[[JobContext, dict], tuple[dict, dict]]) -> str:
        job_id = self.store.add_job(kind, params)
        ev = threading.Event()
        self.cancels[job_id] = ev
        ctx = JobContext(self.store, job_id, ev)
        self.live[job_id] = ctx.extra
        self.pool.submit(self._run, ctx, params, body)
        return job_id

    def _run(self, ctx: JobContext, params: dict, body) -> None:
        if ctx.cancel.is_set():
            self.store.update_job(ctx.job_id, status="cancelled", message="cancelled before it started")
            return
        self.store.update_job(ctx.job_id, status="running")
        try:
            result, artifacts = body(ctx, params)
            if ctx.cancel.is_set():
                raise Cancelled()
            self.store.finish_job(ctx.job_id, result, artifacts)
        except Cancelled:
            self.store.update_job(ctx.job_id, status="cancelled", message="cancelled")
        except Exception as exc:  # the job's failure is stored, the server goes on
            if ctx.cancel.is_set():
                self.store.update_job(ctx.job_id, status="cancelled", message="cancelled")
            else:
                msg = str(exc) if isinstance(exc, (CockpitError, ValueError)) else f"{type(exc).__name__}: {exc}"
                self.store.update_job(ctx.job_id, status="failed", error=msg,
                                      message=traceback.format_exc(limit=3)[-400:])

    def cancel(self, job_id: str) -> bool:
        ev = self.cancels.get(job_id)
        if ev is None:
            return False
        ev.set()
        return True

    def shutdown(self) -> None:
        for ev in self.cancels.values():
            ev.set()
        self.pool.shutdown(wait=False, cancel_futures=True)


# ------------------------------------------------------------------------------------------------ job bodies
def load_dataset(store: Store, dataset_id: str, robot: Robot) -> Dataset:
    row = store.dataset(dataset_id, with_csv=True)
    if row is None:
        raise CockpitError(f"no dataset {dataset_id!r}")
    return read_measurements(f"dataset {dataset_id} ({row['name']})", robot, text=row["csv"])


def measure_job(cell_for: Callable[[str], CellAdapter], store: Store) -> Callable[[JobContext, dict], tuple[dict, dict]]:
    """Measure a pose set on the cell pose by pose; the result is a new dataset."""
    def body(ctx: JobContext, params: dict) -> tuple[dict, dict]:
        ps = store.poseset(params["poseset"])
        if ps is None:
            raise CockpitError(f"no pose set {params['poseset']!r}")
        cell = cell_for(ps["robot"])
        robot = cell.robot
        from kinematics.measurements import read_poses
        ids, q, _ = read_poses(f"pose set {ps['id']}", robot, text=ps["csv"])
        rows: list[tuple[int, str, np.ndarray, float, float]] = []
        live: list[list[float]] = []
        for k in range(len(ids)):
            for name, xyz, t, temp in cell.measure(q[k]):
                rows.append((k, name, xyz, t, temp))
                live.append([round(float(v) * 1000, 3) for v in xyz])
            ctx.progress((k + 1) / len(ids), f"pose {k + 1} of {len(ids)}", live_points=live[-300:],
                         measured=k + 1)
        if not rows:
            raise CockpitError("no target was visible in any pose of the set")
        obs_pose = np.array([r[0] for r in rows])
        temp_pose = np.zeros(len(ids))
        for r in rows:
            temp_pose[r[0]] = r[4]
        text = format_measurements(robot, ids, q, obs_pose, [r[1] for r in rows], np.array([r[2] for r in rows]),
                                   time_s=np.array([r[3] for r in rows]), temp_c=temp_pose,
                                   comments=[f"measured on the simulated cell from pose set {ps['id']}"])
        data = read_measurements("measured", robot, text=text)
        ds = store.add_dataset(robot.name, f"measured pose set {ps['id']}", data.n_poses, data.n_obs, "cell", text)
        return {"dataset": ds, "poses": data.n_poses, "readings": data.n_obs}, {}
    return body


def _residual_table(model: FlexibleModel, nominal: FlexibleModel, data: Dataset) -> dict:
    """Per reading: pose, target, joints, measured, calibrated and nominal residuals [mm] (for the plots and 3D)."""
    pc = model.predict(data.q, data.context(), frame="tracker").points[data.obs_pose, data.obs_target]
    pn = nominal.predict(data.q, data.context(), frame="tracker").points[data.obs_pose, data.obs_target]
    world = model.predict(data.q, data.context(), frame="world").points[data.obs_pose, data.obs_target]
    return {
        "pose": [data.pose_ids[i] for i in data.obs_pose],
        "target": [data.target_names[i] for i in data.obs_target],
        "joints": data.joint_names,
        "q": np.round(model.robot.to_file(data.q[data.obs_pose]), 4).tolist(),
        "calibrated_mm": np.round((pc - data.xyz) * 1e3, 5).tolist(),
        "nominal_mm": np.round((pn - data.xyz) * 1e3, 5).tolist(),
        "world_mm": np.round(world * 1e3, 3).tolist(),
    }


def calibration_job(store: Store, get_robot: Callable[[str], Robot] = load_robot
                    ) -> Callable[[JobContext, dict], tuple[dict, dict]]:
    def body(ctx: JobContext, params: dict) -> tuple[dict, dict]:
        robot = get_robot(params["robot"])
        data = load_dataset(store, params["dataset"], robot)
        hold_ids = None
        if params.get("holdout"):
            train, hold = data, load_dataset(store, params["holdout"], robot)
        else:
            train, hold, hold_ids = split_holdout(data, 0.2, int(params.get("seed", 0)))
        model = FlexibleModel(robot, params.get("model", "seed"))
        ctx.progress(0.05, "registration and identifiability", force=True)

        def prog(it: int, cost: float, step: float) -> None:
            ctx.progress(min(0.1 + 0.8 * it / 30, 0.9), f"iteration {it}, cost {cost:.4e} m², step {step:.2e}",
                         iteration=it, cost=cost)

        cal = calibrate(model, train, hold, select=params.get("select", "none"), progress=prog,
                        should_stop=ctx.should_stop, holdout_ids=hold_ids,
                        holdout_tracker=params.get("holdout_tracker", "same"))
        ctx.progress(0.95, "validation", force=True)
        rep = cal.report
        result = {"report": rep, "holdout": rep.get("holdout"), "training": rep["training"],
                  "residuals": _residual_table(cal.model, cal.nominal, hold if hold is not None else train)}
        params_json = json.dumps(params_document(cal.model, calibration={"dataset": params["dataset"]}), indent=1)
        import tempfile
        with tempfile.TemporaryDirectory() as tmp:
            urdf = f"{tmp}/calibrated.urdf"
            export_urdf(cal.model, urdf)
            urdf_text = open(urdf, encoding="utf-8").read()
        return result, {"params.json": ("application/json", params_json),
                        "calibrated.urdf": ("application/xml", urdf_text),
                        "report.json": ("application/json", json.dumps(rep, indent=1, default=float))}
    return body


def diagnosis_job(store: Store, get_robot: Callable[[str], Robot] = load_robot
                  ) -> Callable[[JobContext, dict], tuple[dict, dict]]:
    def body(ctx: JobContext, params: dict) -> tuple[dict, dict]:
        from .report_html import render

        robot = get_robot(params["robot"])
        data = load_dataset(store, params["dataset"], robot)
        if params.get("holdout"):
            train, hold = data, load_dataset(store, params["holdout"], robot)
        else:
            train, hold, _ = split_holdout(data, 0.5, int(params.get("seed", 0)))
        diag = diagnose(robot, train, hold, params.get("model", "rigid"),
                        DiagnoseOptions(noise_mm=params.get("noise_mm")),
                        progress=lambda f, m: ctx.progress(f, m), should_stop=ctx.should_stop)
        if ctx.should_stop():
            raise Cancelled()
        rep = diag.report
        return {"report": rep}, {
            "report.json": ("application/json", json.dumps(rep, indent=1, default=float)),
            "report.html": ("text/html", render(diag, hold, f"Diagnosis of dataset {params['dataset']}")),
            "params.json": ("application/json", json.dumps(params_document(diag.model), indent=1)),
        }
    return body


def suggested_volume(robot: Robot, n: int = 2000) -> list[float]:
    """A working volume [mm] where the robot reaches well: the middle of its random TCP positions, on the side
    facing the tracker for the default cell."""
    from kinematics.simulate import random_poses

    q = random_poses(robot, n, np.random.default_rng(0), max_batches=20)
    p = FlexibleModel(robot, []).predict(q, frame="world").points[:, -1] * 1000
    lo, hi = np.percentile(p, 20, axis=0), np.percentile(p, 80, axis=0)
    return [round(float(v)) for v in (*lo, *hi)]


def evaluate_nominal(robot: Robot, data: Dataset) -> dict:
    """Accuracy of the nominal robot with its tracker registered (for a dataset's summary)."""
    from kinematics.registration import register

    m = FlexibleModel(robot, "tracker_frame+smr_offset")
    register(m, data)
    return evaluate(m, data)
