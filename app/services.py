"""Services between the routes and the library: background jobs and the job bodies (the cells: ``app/cells/``).

Long work runs in a small thread pool, never on the event loop; each job has a cancel flag that the library's
``should_stop`` reads, and writes its progress to the store (throttled) so any number of clients can poll it.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinematics.calibrate import split_holdout
from kinematics.compensate import IKResult
from kinematics.diagnosis import DiagnoseOptions, diagnose
from kinematics.errors import CockpitError
from kinematics.guard import calibrate_for_use
from kinematics.measurements import Dataset, Targets, format_measurements, read_measurements
from kinematics.model import Context, FlexibleModel
from kinematics.model_error import attach
from kinematics.params_io import params_document, params_text
from kinematics.poses import PoseSet
from kinematics.robot import Robot, load_robot
from kinematics.solver import Cancelled
from kinematics.threads import limit_blas_threads
from kinematics.urdf_export import export_urdf
from kinematics.validation import evaluate

from .cells import CellAdapter
from .cells.simulated import SimulatedCell
from .errors import NotFound, job_message
from .store import Store

__all__ = ["CellAdapter", "SimulatedCell"]  # the cell's interface and the demo cell live in app/cells/

log = logging.getLogger("cockpit.jobs")
DEFAULT_VOLUME_MM = (0.0, 1500.0, 300.0, 4000.0, 3200.0, 2300.0)
"""The default robot's working volume X0,Y0,Z0,X1,Y1,Z1 [mm] (world frame): the one literal of it."""
JobBody = Callable[["JobContext", dict], tuple[dict, dict]]


@dataclass
class JobContext:
    store: Store
    job_id: str
    cancel: threading.Event
    last_write: float = 0.0
    extra: dict = field(default_factory=dict)

    def progress(self, frac: float, message: str = "", force: bool = False, **live: object) -> None:
        if self.cancel.is_set():
            raise Cancelled("cancelled")
        now = time.time()
        if live:
            self.extra.update(live)
        if force or now - self.last_write > 0.2:
            self.last_write = now
            self.store.update_job(self.job_id, progress=float(min(max(frac, 0.0), 1.0)), message=message)

    def should_stop(self) -> bool:
        return self.cancel.is_set()


class Jobs:
    """Runs job bodies in background threads and keeps the cancel flag and live values of each unfinished job.

    A job's entry lives from ``submit`` until its body ends (done, failed or cancelled), then goes: the maps hold
    only what is queued or running. A failure stores the library's message (``error`` and ``message``), never a
    traceback; an unexpected exception is logged with its traceback and stored as a fixed sentence.
    """

    def __init__(self, store: Store, workers: int = 2):
        self.store = store
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="cockpit-job",
                                       initializer=limit_blas_threads)
        self._lock = threading.Lock()
        self._ctx: dict[str, JobContext] = {}
        self._procs: dict[str, Any] = {}  # job id → its process (app/workers.py), while it runs
        self._closing = False

    def submit(self, kind: str, params: dict, body: JobBody) -> str:
        job_id = self.store.add_job(kind, params)
        ctx = JobContext(self.store, job_id, threading.Event())
        with self._lock:
            self._ctx[job_id] = ctx
        self.pool.submit(self._run, ctx, params, body)
        return job_id

    def live(self, job_id: str) -> dict:
        """The live values (iteration, cost, SMR points …) of a queued or running job; {} once it has ended."""
        with self._lock:
            ctx = self._ctx.get(job_id)
        return dict(ctx.extra) if ctx is not None else {}

    def active(self) -> list[str]:
        with self._lock:
            return list(self._ctx)

    def _run(self, ctx: JobContext, params: dict, body: JobBody) -> None:
        try:
            if ctx.cancel.is_set():
                self.store.update_job(ctx.job_id, status="cancelled", message="cancelled before it started")
                return
            self.store.update_job(ctx.job_id, status="running")
            result, artifacts = body(ctx, params)
            if ctx.cancel.is_set():
                raise Cancelled("cancelled")
            self.store.finish_job(ctx.job_id, result, artifacts)
        except Exception as exc:  # the job's failure is stored, the server goes on
            if self._closing:
                self._interrupted(ctx.job_id)
            else:
                self._fail(ctx, exc)
        finally:
            with self._lock:
                self._ctx.pop(ctx.job_id, None)

    def _fail(self, ctx: JobContext, exc: Exception) -> None:
        if ctx.cancel.is_set() or isinstance(exc, Cancelled):
            self.store.update_job(ctx.job_id, status="cancelled", message="cancelled")
            return
        if not isinstance(exc, (CockpitError, ValueError)):
            log.exception("job %s failed unexpectedly", ctx.job_id)
        msg = job_message(exc)
        self.store.update_job(ctx.job_id, status="failed", error=msg, message=msg)

    def submit_process(self, kind: str, params: dict, factory: str,
                       after: Callable[[dict], dict] | None = None) -> str:
        """A job whose body (``factory(store, get_robot)`` in this module) runs in a process of its own
        (app/workers.py); ``after(result)`` runs here, in the server, before the result is stored."""
        from .workers import ProcessJob

        job = ProcessJob(factory, str(self.store.dir))

        def body(ctx: JobContext, p: dict) -> tuple[dict, dict]:
            result, artifacts = self._in_process(ctx, job, p)
            return (after(result) if after is not None else result), artifacts
        return self.submit(kind, params, body)

    def _in_process(self, ctx: JobContext, job: object, params: dict) -> tuple[dict, dict]:
        from .workers import GRACE_S, child_main, context

        mp = context()
        recv, send = mp.Pipe(duplex=False)
        stop = mp.Event()
        proc = mp.Process(target=child_main, args=(send, stop, job, params), daemon=True,
                          name=f"cockpit-job-{ctx.job_id}")
        proc.start()
        send.close()
        with self._lock:
            self._procs[ctx.job_id] = proc
        outcome: tuple = ()
        t_cancel: float | None = None
        try:
            while not outcome:
                if ctx.cancel.is_set() and t_cancel is None:
                    stop.set()
                    t_cancel = time.time()
                if t_cancel is not None and time.time() - t_cancel > GRACE_S:
                    break
                if recv.poll(0.1):
                    try:
                        msg = recv.recv()
                    except EOFError:
                        break
                    if msg[0] == "progress":
                        ctx.extra.update(msg[3])
                        self.store.update_job(ctx.job_id, progress=msg[1], message=msg[2])
                    else:
                        outcome = msg
                elif not proc.is_alive() and not recv.poll():
                    break
        finally:
            proc.join(1.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
            recv.close()
            with self._lock:
                self._procs.pop(ctx.job_id, None)
        if outcome and outcome[0] == "done":
            return outcome[1], outcome[2]
        if ctx.cancel.is_set() or (outcome and outcome[0] == "cancelled"):
            raise Cancelled("cancelled")
        if outcome:
            raise CockpitError(outcome[1])
        raise CockpitError(f"the job's process ended unexpectedly (exit code {proc.exitcode}); nothing was stored")

    def cancel(self, job_id: str) -> bool:
        with self._lock:
            ctx = self._ctx.get(job_id)
        if ctx is None:
            return False
        ctx.cancel.set()
        return True

    def shutdown(self, wait_s: float = 3.0) -> None:
        """Cancel every job, give them ``wait_s`` [s] to stop, mark what still runs failed (the server stops)."""
        with self._lock:
            running = list(self._ctx.values())
            self._closing = True
        for ctx in running:
            ctx.cancel.set()
        self.pool.shutdown(wait=False, cancel_futures=True)
        t_end = time.time() + wait_s
        while time.time() < t_end and self.active():
            time.sleep(0.05)
        with self._lock:
            procs = list(self._procs.values())
        for proc in procs:  # job processes do not outlive the server
            proc.kill()
        for job_id in self.active():
            self._interrupted(job_id)

    def _interrupted(self, job_id: str) -> None:
        try:
            self.store.update_job(job_id, status="failed", error="interrupted: the server stopped before the job "
                                  "finished", message="interrupted: the server stopped")
        except sqlite3.ProgrammingError:  # the store is already closed: the next start marks it
            pass


# ------------------------------------------------------------------------------------------------ job bodies
def load_dataset(store: Store, dataset_id: str, robot: Robot) -> Dataset:
    """A stored dataset read for ``robot``; a dataset of another robot is refused by name (never parsed)."""
    row = store.dataset(dataset_id, with_csv=True)
    if row is None:
        raise NotFound(f"no dataset {dataset_id!r}")
    check_dataset_robot(row, robot.name)
    return read_measurements(f"dataset {dataset_id} ({row['name']})", robot, text=row["csv"])


def check_dataset_robot(row: dict, robot: str) -> None:
    if row["robot"] != robot:
        raise CockpitError(f"dataset {row['id']} was measured on {row['robot']!r}, not on {robot!r}: choose its robot "
                           "or another dataset")


def train_holdout(data: Dataset, holdout: Dataset | None, fraction: float, seed: int
                  ) -> tuple[Dataset, Dataset | None, list[str] | None]:
    """Training and held-out data: the given held-out set, else a seeded ``fraction`` of the poses (their ids
    recorded), else none (``fraction`` 0). The one place the CLI and the server split."""
    if holdout is not None:
        return data, holdout, None
    if fraction <= 0:
        return data, None, None
    return split_holdout(data, fraction, seed)


def seen_holdout(train: Dataset, hold: Dataset, name: str) -> tuple[int, str | None]:
    """How many held-out poses repeat a training configuration, and the warning to give when any do (``name``: the
    held-out file)."""
    from kinematics.calibrate import poses_in_training

    n = poses_in_training(train, hold)
    if not n:
        return 0, None
    return n, (f"{name}: {n} of its {hold.n_poses} held-out poses repeat a training configuration (joint values "
               "within 0.05°, 0.87 mm on a prismatic joint): they test a new measurement of a configuration the model "
               "was fitted on, not a new configuration")


def note_seen_holdout(rep: dict, train: Dataset, hold: Dataset, name: str) -> str | None:
    """:func:`seen_holdout` recorded in a diagnosis report (``data.holdout_poses_in_training``); the warning."""
    n, msg = seen_holdout(train, hold, name)
    rep["data"]["holdout_poses_in_training"] = n
    return msg


def measure_job(cell_for: Callable[[str], CellAdapter], store: Store,
                show_live: Callable[[list[list[float]]], None] | None = None) -> JobBody:
    """Measure a pose set on the cell pose by pose; the result is a new dataset. ``show_live`` (the 3D scene)
    gets the latest readings [mm] while it runs."""
    def body(ctx: JobContext, params: dict) -> tuple[dict, dict]:
        ps = store.poseset(params["poseset"])
        if ps is None:
            raise NotFound(f"no pose set {params['poseset']!r}")
        cell = cell_for(ps["robot"])
        robot = cell.robot
        from kinematics.measurements import read_poses
        ids, q, _ = read_poses(f"pose set {ps['id']}", robot, text=ps["csv"])
        rows: list[tuple[int, str, np.ndarray, float, float | None]] = []
        live: list[list[float]] = []
        shown = took = 0.0
        for k in range(len(ids)):
            # a cell that takes its time (a real one: seconds a pose) shows each pose it waits for
            ctx.progress(k / len(ids), f"pose {k + 1} of {len(ids)}: measuring", force=k == 0 or took > 0.05)
            t_pose = time.time()
            for name, xyz, t, temp in cell.measure(q[k], ids[k], ctx.should_stop):
                rows.append((k, name, xyz, t, temp))
                live.append([round(float(v) * 1000, 3) for v in xyz])
            took = time.time() - t_pose
            ctx.progress((k + 1) / len(ids), f"pose {k + 1} of {len(ids)}", live_points=live[-300:],
                         measured=k + 1)
            if show_live is not None and live and (time.time() - shown > 0.3 or k == len(ids) - 1):
                shown = time.time()
                show_live(live[-300:])
        if not rows:
            raise CockpitError("no target was visible in any pose of the set")
        return _store_measured(store, robot, ps["id"], ids, q, rows, cell.description), {}
    return body


def _store_measured(store: Store, robot: Robot, poseset: str, ids: list[str], q: np.ndarray,
                    rows: list[tuple[int, str, np.ndarray, float, float | None]], cell: str) -> dict:
    obs_pose = np.array([r[0] for r in rows])
    temp_pose = None
    if all(r[4] is not None for r in rows):  # a cell without a thermometer reads None
        temp_pose = np.zeros(len(ids))
        for r in rows:
            temp_pose[r[0]] = r[4]
    text = format_measurements(robot, ids, q, obs_pose, [r[1] for r in rows], np.array([r[2] for r in rows]),
                               time_s=np.array([r[3] for r in rows]), temp_c=temp_pose,
                               comments=[f"measured on the {cell} from pose set {poseset}"])
    data = read_measurements("measured", robot, text=text)
    ds = store.add_dataset(robot.name, f"measured pose set {poseset}", data.n_poses, data.n_obs, "cell", text)
    return {"dataset": ds, "poses": data.n_poses, "readings": data.n_obs}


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


def calibration_job(store: Store, get_robot: Callable[[str], Robot] = load_robot) -> JobBody:
    def body(ctx: JobContext, params: dict) -> tuple[dict, dict]:
        robot = get_robot(params["robot"])
        data = load_dataset(store, params["dataset"], robot)
        given = load_dataset(store, params["holdout"], robot) if params.get("holdout") else None
        train, hold, hold_ids = train_holdout(data, given, 0.2, int(params.get("seed", 0)))
        model = FlexibleModel(robot, params.get("model", "seed"))
        ctx.progress(0.05, "registration and identifiability", force=True)

        def prog(it: int, cost: float, step: float) -> None:
            ctx.progress(min(0.1 + 0.8 * it / 30, 0.9), f"iteration {it}, cost {cost:.4e} m², step {step:.2e}",
                         iteration=it, cost=cost, rms_mm=1e3 * float(np.sqrt(2 * cost / max(train.n_obs, 1))))

        def note(line: str) -> None:  # the guard's fits (kinematics/guard.py)
            ctx.progress(0.92, line.strip(), force=True)

        # the model's own error (leave-block-out over the training poses), against rigid's: the page shows its
        # warning; the effects that extrapolate worse held unless the request keeps them all
        cal = calibrate_for_use(model, train, hold, keep_all=bool(params.get("keep_all", False)), note=note,
                                select=params.get("select", "none"), progress=prog, should_stop=ctx.should_stop,
                                holdout_ids=hold_ids, holdout_tracker=params.get("holdout_tracker", "same"))
        rep = cal.report
        ctx.progress(0.95, "validation", force=True)
        result = {"report": rep, "holdout": rep.get("holdout"), "training": rep["training"],
                  "residuals": _residual_table(cal.model, cal.nominal, hold if hold is not None else train)}
        params_json = params_text(params_document(cal.model, calibration={"dataset": params["dataset"]}))
        import tempfile
        with tempfile.TemporaryDirectory() as tmp:
            urdf = f"{tmp}/calibrated.urdf"
            export_urdf(cal.model, urdf)
            urdf_text = open(urdf, encoding="utf-8").read()
        return result, {"params.json": ("application/json", params_json),
                        "calibrated.urdf": ("application/xml", urdf_text),
                        "report.json": ("application/json", json.dumps(rep, indent=1, default=float))}
    return body


def diagnosis_job(store: Store, get_robot: Callable[[str], Robot] = load_robot) -> JobBody:
    def body(ctx: JobContext, params: dict) -> tuple[dict, dict]:
        from .report_html import render

        robot = get_robot(params["robot"])
        data = load_dataset(store, params["dataset"], robot)
        given = load_dataset(store, params["holdout"], robot) if params.get("holdout") else None
        train, hold, hold_ids = train_holdout(data, given, 0.5, int(params.get("seed", 0)))
        assert hold is not None  # a fraction > 0 always holds out
        diag = diagnose(robot, train, hold, params.get("model", "rigid"),
                        DiagnoseOptions(noise_mm=params.get("noise_mm"),
                                        holdout_tracker=params.get("holdout_tracker", "same")),
                        progress=lambda f, m: ctx.progress(f, m), should_stop=ctx.should_stop)
        if ctx.should_stop():
            raise Cancelled("cancelled")
        rep = diag.report
        rep["model_error"] = attach(diag.model, train, rep["noise_sigma_axis_mm"] / 1e3)
        note_seen_holdout(rep, train, hold, f"dataset {params.get('holdout') or params['dataset']}")
        if hold_ids is not None:  # as the CLI's report: which poses were held out
            rep["holdout_pose_ids"] = hold_ids
        rep["data"]["file"] = f"dataset {params['dataset']}"
        rep["holdout_file"] = f"dataset {params['holdout']}" if params.get("holdout") else None
        return {"report": rep}, {
            "report.json": ("application/json", json.dumps(rep, indent=1, default=float)),
            "report.html": ("text/html", render(diag, hold, f"Diagnosis of dataset {params['dataset']}")),
            "params.json": ("application/json", params_text(params_document(diag.model))),
        }
    return body


def check_diagnosis_data(store: Store, robot: Robot, params: dict) -> None:
    """What the diagnosis job would fail on at once, refused before it is queued (a 422 naming the problem): too
    few readings, one configuration or fewer residuals than the model's identifiable parameters in the training
    part (too few readings or one configuration in a held-out dataset whose tracker frame is refitted), no noise
    floor in the data and no ``noise_mm``."""
    from kinematics.diagnosis import noise_floor
    from kinematics.sanity import check_enough_data, check_readings

    data = load_dataset(store, params["dataset"], robot)
    given = load_dataset(store, params["holdout"], robot) if params.get("holdout") else None
    train, _, _ = train_holdout(data, given, 0.5, int(params.get("seed", 0)))
    check_enough_data(FlexibleModel(robot, params.get("model", "rigid")), train)  # readings, configurations, count
    if given is not None and params.get("holdout_tracker") == "refit":
        check_readings(given)  # the tracker frame fitted again on it needs more than one place
    if params.get("noise_mm") is None and noise_floor(train)[0] is None:
        raise CockpitError(f"dataset {params['dataset']}: the noise floor cannot be estimated from these data (fewer "
                           "than two independently measured targets per pose): give noise_mm (σ per axis of a "
                           "reading, mm)")


def suggested_volume(robot: Robot, n: int = 2000) -> list[float]:
    """A working volume [mm] where the robot reaches well: the default robot's own, else the middle of its random
    TCP positions."""
    from kinematics.simulate import random_poses

    if robot.name == "kr360-rail":
        return list(DEFAULT_VOLUME_MM)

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


MAX_RANDOM_POSES = 2000
"""Most poses of a random pose set (the travel ordering grows with the square of the count)."""
POSESET_WORK = {"request": 4e8, "job": 2e10}
"""Most work of an optimal pose set, count × pool × parameters² (the greedy D-optimal choice), answered in the
request (about 10 s on a loaded 2-core machine: e.g. 99 poses of ``seed``, 23 of ``full``) and as a job (e.g. 702
of ``seed``, 169 of ``full``)."""
POOL_FACTOR = 5


def poseset_limits(robot: Robot, count: int, method: str, model: str, form: str) -> None:
    """Refuse a pose set too large to compute in the request (``form`` "request") or at all ("job"), saying the
    largest count that fits; the job form is the way to a larger one."""
    if method != "optimal":
        if count > MAX_RANDOM_POSES:
            raise CockpitError(f"a random pose set has at most {MAX_RANDOM_POSES} poses, got {count}")
        return
    n = len(FlexibleModel(robot, model).registry.names)
    work = count * POOL_FACTOR * count * n * n
    if work > POSESET_WORK[form]:
        most = int((POSESET_WORK[form] / (POOL_FACTOR * n * n)) ** 0.5)
        hint = (": ask for it as a job (POST /api/poseset-jobs, with progress and cancel) or use fewer poses"
                if form == "request" and count <= int((POSESET_WORK["job"] / (POOL_FACTOR * n * n)) ** 0.5) else "")
        raise CockpitError(f"an optimal pose set of {count} poses for model {model!r} ({n} parameters) is too large "
                           f"{'to compute in one request' if form == 'request' else 'to compute'}: at most {most} "
                           f"poses{hint}")


def make_poseset(robot: Robot, volume_mm: Sequence[float], count: int, method: str, orientation_deg: float,
                 rail_mm: Sequence[float] | None, model: str, seed: int,
                 progress: Callable[[float], None] | None = None, repeats: int = 0
                 ) -> tuple[dict, str, np.ndarray, list[str]]:
    """A pose set in a working volume: (summary, pose-file text, joint values (N, dof) [rad, m], pose ids); ``repeats``
    configurations visited 3 times in all, spread over the collection (``cockpit poses --repeats``)."""
    from kinematics.poses import add_repeats, optimal_pose_set, random_pose_set

    vol = np.array(volume_mm, dtype=float) / 1000.0
    if np.any(np.abs(vol[3:] - vol[:3]) < 1e-6):
        raise CockpitError("volume must span a box: X0,Y0,Z0,X1,Y1,Z1 with every side longer than zero")
    rng = np.random.default_rng(seed)
    rail = None if rail_mm is None else (min(rail_mm) / 1000.0, max(rail_mm) / 1000.0)
    try:
        if method == "optimal":
            ps = optimal_pose_set(robot, vol, count, np.radians(orientation_deg), rng, spec=model, rail=rail,
                                  pool_factor=POOL_FACTOR, progress=progress)
        else:
            ps = random_pose_set(robot, vol, count, np.radians(orientation_deg), rng, rail)
        ps = add_repeats(robot, ps, repeats, 3)
    except ValueError as exc:  # the library's argument checks ("only 0 of 50 poses …")
        raise CockpitError(str(exc)) from None
    summary, text, ids = poseset_record(robot, ps)
    return summary, text, ps.q, ids


def poseset_record(robot: Robot, ps: PoseSet) -> tuple[dict, str, list[str]]:
    """A pose set as the store keeps it: (summary, pose-file text, pose ids)."""
    from kinematics.poses import pose_ids

    q_file = robot.to_file(ps.q)
    ids = pose_ids(ps)
    lines = [",".join(["pose", *robot.joint_names])] + [
        ",".join([ids[k], *(f"{v:.6f}" for v in q_file[k])]) for k in range(len(q_file))]
    revisits = 0 if ps.repeat_of is None else int(np.sum(ps.repeat_of >= 0))
    summary = {"count": len(q_file), "revisits": revisits, "collection_time_s": ps.collection_time_s,
               "condition_number": ps.condition_number, "visible": int(ps.visible.sum()), "method": ps.method}
    return summary, "\n".join(lines) + "\n", ids


def poses_view(robot: Robot, q: np.ndarray, ids: Sequence[str] | None = None) -> list[dict]:
    """Poses as the API shows them: id (1, 2, … unless given) and joint values in file units (deg, mm)."""
    q_file = robot.to_file(q)
    names = list(ids) if ids is not None else [str(k + 1) for k in range(len(q_file))]
    return [{"pose": names[k], "joints": dict(zip(robot.joint_names, np.round(q_file[k], 4).tolist(), strict=True))}
            for k in range(len(q_file))]


def poseset_job(store: Store, get_robot: Callable[[str], Robot]) -> JobBody:
    """A pose set as a job (progress, cancel); the result names the stored pose set."""
    def body(ctx: JobContext, params: dict) -> tuple[dict, dict]:
        robot = get_robot(params["robot"])
        ctx.progress(0.02, "random pool of poses", force=True)
        summary, csv, _, _ = make_poseset(robot, params["volume"], params["count"], params["method"],
                                       params["orientation_deg"], params.get("rail"), params["model"], params["seed"],
                                       progress=lambda f: ctx.progress(0.05 + 0.9 * f, f"choosing poses: {f:.0%}"),
                                       repeats=params.get("repeats", 0))
        return {"robot": robot.name, "summary": summary, "csv": csv}, {}
    return body


def store_poseset(store: Store, params: dict) -> Callable[[dict], dict]:
    """The server's side of a pose-set job: store the set the job made; the job's result names it."""
    def after(made: dict) -> dict:
        pid = store.add_poseset(made["robot"], params, made["summary"], made["csv"])
        return {"poseset": pid, "robot": made["robot"], **made["summary"]}
    return after


def _compensate(model: FlexibleModel, tg: Targets, frame: str, ctx: Context | None = None) -> IKResult:
    """compensated_ik of a target file in ``frame``, the rail held at the file's value or near the target;
    ``ctx`` the targets' context (default: the file's payload only)."""
    from kinematics.compensate import compensated_ik, tracker_placement

    robot = model.robot
    # Targets in the world frame (for seeding the rail and nominal IK).
    T_world = tg.T_tcp if frame == "world" else tracker_placement(model)[None] @ tg.T_tcp
    # Prismatic joints (a rail) make the robot redundant: they are held, at the file's value or near the target.
    hold = [j.name for j in robot.joints if j.kind == "prismatic"]
    seed = np.zeros((len(tg.pose_ids), robot.dof)) if tg.q_seed is None else tg.q_seed.copy()
    for k, j in enumerate(robot.joints):
        if j.kind == "prismatic" and j.name not in tg.given:
            along_x = k == 0 and j.axis[0] == 1.0
            seed[:, k] = np.clip(T_world[:, 0, 3] if along_x else 0.5 * (j.lower + j.upper), j.lower, j.upper)
    ctx = Context(payload_kg=tg.payload_kg) if ctx is None else ctx
    return compensated_ik(model, tg.T_tcp, seed, hold, ctx, frame=frame)


def frame_hint(model: FlexibleModel, tg: Targets, frame: str, res: IKResult) -> str | None:
    """When every target is out of reach in ``frame`` and none is in the other frame: the sentence that says so
    (world coordinates given as tracker ones, or the reverse), else None."""
    out = lambda r: r.startswith("out of reach")  # noqa: E731
    if not len(res.reason) or not all(out(r) for r in res.reason):
        return None
    other = "world" if frame == "tracker" else "tracker"
    alt = _compensate(model, tg, other)
    if any(out(r) for r in alt.reason):
        return None
    within = "every one reached" if alt.reached.all() else f"{int(alt.reached.sum())} of {len(alt.reason)} reached"
    return (f"every target is out of reach in the {frame} frame and within reach in the {other} frame "
            f"({within}): the targets look written in {other} coordinates; choose the {other} frame")


def compensate_targets(model: FlexibleModel, tg: Targets, frame: str, tcp: str | None, source: str,
                       columns: dict[str, np.ndarray] | None = None, given: dict[str, float | None] | None = None,
                       where: str = "the targets"
                       ) -> tuple[IKResult, list[str], list[list[tuple[str, float, str]]]]:
    """Compensated IK of a target file (``cockpit compensate``, the REST API and the page): the rail held at the
    file's value or near the target; → (IKResult, the lines of JOINTS.csv with the reached errors and why a target
    is missed, per target what lies outside the calibration's envelope).

    ``where`` names the target file in messages; ``columns``: the file's context columns (``temp_c``,
    ``time_s``, ``payload_kg``, per target), ``given``: values for every target (``--temp-c``…); a model that
    reads a column neither gives is refused, naming it
    (:func:`kinematics.prediction.context_for`). Each row carries ``sigma_mm`` (σ per axis of the compensated TCP
    from the calibration's covariance; empty for a target not reached), ``outside`` and ``outside_by`` (the
    solution's joints and the context against the envelope).

    A target not reached (not converged, or outside the joint limits) has its joint cells empty: its row never
    reads as a command (``converged``, ``within_limits`` and the reason say what happened). When every target is
    out of reach in ``frame`` and within reach in the other one, :func:`frame_hint`'s sentence is added to every
    reason and as a comment line."""
    from kinematics.compensate import model_for_tcp
    from kinematics.envelope import Envelope, outside_columns
    from kinematics.prediction import context_for, limits

    robot = model.robot
    model = model_for_tcp(model, tcp)
    cols = dict(columns or {})
    if tg.payload_kg is not None:
        cols.setdefault("payload_kg", tg.payload_kg)
    ctx = context_for(model, frame, cols, given or {}, len(tg.pose_ids), where)
    res = _compensate(model, tg, frame, ctx)
    hint = frame_hint(model, tg, frame, res)
    if hint:
        res.reason = [f"{r}; {hint}" for r in res.reason]
    env = Envelope.from_json(model.envelope) if model.envelope is not None else None
    lim = limits(model, res.q, ctx, env, frame)
    q_file = robot.to_file(res.q)
    header = ["pose", *robot.joint_names, "pos_err_um", "rot_err_urad", "converged", "within_limits", "reason",
              "sigma_mm", "outside", "outside_by"]
    name = tcp or (robot.tcps[0].name if robot.tcps else "TCP")
    lines = [f"# cockpit compensate: params {source}; TCP {name}; targets in the {frame} frame; joints in "
             "deg / mm; residual TCP error of the calibrated model; reason: why a target is not reached (its "
             "joint cells are empty)", *([f"# {hint}"] if hint else []), ",".join(header)]
    reached = res.reached
    for k, pid in enumerate(tg.pose_ids):
        joints = [f"{v:.6f}" for v in q_file[k]] if reached[k] else [""] * robot.dof
        sigma = f"{lim.sigma[k, -1] * 1e3:.4f}" if lim.sigma is not None and reached[k] else ""
        lines.append(",".join([pid, *joints, f"{res.pos_err[k] * 1e6:.4f}",
                               f"{res.rot_err[k] * 1e6:.4f}", str(bool(res.converged[k])).lower(),
                               str(bool(res.within_limits[k])).lower(), res.reason[k].replace(",", ";"), sigma,
                               *outside_columns(lim.outside[k])]))
    return res, lines, lim.outside
