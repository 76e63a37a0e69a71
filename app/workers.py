"""Heavy jobs (calibration, diagnosis, optimal pose sets) in processes of their own, so their computing never
holds the server's GIL: the event loop answers /api/health in milliseconds whatever the jobs do.

A job thread of :class:`app.services.Jobs` starts one child process per job (``forkserver``: forked from a
process that has imported the library once, so a start costs milliseconds), reads the child's progress through a
pipe into the store and the job's live values, passes a cancel request on as an event (the library's
``should_stop``), kills a child that does not stop within :data:`GRACE_S`, and stores the outcome itself: the
child only reads the store (read-only SQLite connection) and sends its result back. A child that dies (a
segfault in a native library, SIGKILL) leaves a failed job with its exit code, never a half result.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kinematics.errors import CockpitError
from kinematics.solver import Cancelled

ROBOT_MEMORY = 1 << 30
"""Address space [bytes] building an added robot may take beyond the process it runs in (RLIMIT_AS of that
process): kinematics/robot.py's budget (128 degrees of freedom, ~140 MB of model data) fits many times."""
ROBOT_TIME_S = 60.0
"""How long [s] building an added robot may take (a robot within the budget takes well under a second)."""
NICE = 10
"""Scheduling priority a job process gives up (os.nice): on a busy machine the server's requests run first."""
GRACE_S = 5.0
"""How long [s] a cancelled child may take to stop before it is killed."""
log = logging.getLogger("cockpit.jobs")
_CONTEXT: Any = None


def context() -> Any:
    """The multiprocessing context of job processes (made once; the fork server preloads the job bodies)."""
    global _CONTEXT
    if _CONTEXT is None:
        _CONTEXT = multiprocessing.get_context("forkserver")
        _CONTEXT.set_forkserver_preload(["app.services"])
    return _CONTEXT


@dataclass(frozen=True)
class ProcessJob:
    """What a child needs to run a job body: the name of its factory in ``app.services`` and the data dir."""

    factory: str
    data_dir: str


class ReadOnlyStore:
    """The part of the store a job body reads (datasets, pose sets, robots), on a read-only connection."""

    def __init__(self, data_dir: str | Path):
        self.dir = Path(data_dir)
        self._db = sqlite3.connect(f"file:{self.dir / 'cockpit.sqlite'}?mode=ro", uri=True, timeout=30)
        self._db.row_factory = sqlite3.Row

    def _one(self, sql: str, args: tuple) -> dict | None:
        row = self._db.execute(sql, args).fetchone()
        return None if row is None else dict(row)

    def dataset(self, i: str, with_csv: bool = False) -> dict | None:
        return self._one("SELECT * FROM datasets WHERE id=?", (i,))

    def poseset(self, i: str) -> dict | None:
        import json

        row = self._one("SELECT * FROM posesets WHERE id=?", (i,))
        if row is not None:
            row["params"], row["summary"] = json.loads(row["params"]), json.loads(row["summary"])
        return row

    def robot(self, name: str) -> dict | None:
        return self._one("SELECT * FROM robots WHERE name=?", (name,))

    def robots(self) -> list[dict]:
        return [dict(r) for r in self._db.execute("SELECT name, created FROM robots ORDER BY created")]


class ChildContext:
    """The job context inside the child: progress goes to the parent through the pipe (throttled)."""

    def __init__(self, conn: multiprocessing.connection.Connection, stop: Any):
        self.conn = conn
        self.stop = stop
        self.last = 0.0

    def progress(self, frac: float, message: str = "", force: bool = False, **live: object) -> None:
        if self.stop.is_set():
            raise Cancelled("cancelled")
        now = time.time()
        if force or now - self.last > 0.2:
            self.last = now
            self.conn.send(("progress", float(min(max(frac, 0.0), 1.0)), message, live))

    def should_stop(self) -> bool:
        return bool(self.stop.is_set())


def child_main(conn: multiprocessing.connection.Connection, stop: Any, job: ProcessJob, params: dict) -> None:
    """Entry point of a job process: run the body, send ("done", result, artifacts), ("cancelled",) or
    ("failed", message)."""
    from kinematics.threads import keep_freed_memory, limit_blas_threads

    from . import services
    from .errors import job_message
    from .robots import RobotRegistry

    limit_blas_threads()
    keep_freed_memory()  # a job computes and ends (kinematics/threads.py)
    os.nice(NICE)  # background work: the server's own requests come first
    try:
        store = ReadOnlyStore(job.data_dir)
        body = getattr(services, job.factory)(store, RobotRegistry(store).get)  # type: ignore[arg-type]
        result, artifacts = body(ChildContext(conn, stop), params)
        conn.send(("done", result, artifacts))
    except Cancelled:
        conn.send(("cancelled",))
    except Exception as exc:
        if isinstance(exc, CockpitError | ValueError):  # expected (too few poses, an unreachable volume): one line
            log.warning("job %s failed: %s", job.factory, job_message(exc))
        else:  # a bug: its traceback
            log.exception("job body %s failed", job.factory)
        conn.send(("failed", job_message(exc)))
    finally:
        conn.close()


def _vm_bytes() -> int:
    """This process's address space now (VmSize), 0 where /proc is not there."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _robot_child(conn: multiprocessing.connection.Connection, texts: tuple, memory: int) -> None:
    """Entry point of a robot's build: RLIMIT_AS at what the process has now plus ``memory``, then send
    ("robot", Robot), ("error", message), ("memory",) or ("bug",)."""
    import resource

    import pinocchio  # noqa: F401 - its libraries mapped before the limit (the limit is for the robot's data)

    from kinematics.errors import RobotError
    from kinematics.robot import load_robot_text

    try:
        _, hard = resource.getrlimit(resource.RLIMIT_AS)
        want = _vm_bytes() + memory
        resource.setrlimit(resource.RLIMIT_AS, (want if hard == resource.RLIM_INFINITY else min(want, hard), hard))
        cell, urdf, cell_name, base_dir = texts
        conn.send(("robot", load_robot_text(cell, urdf, cell_name=cell_name, base_dir=base_dir)))
    except MemoryError:
        conn.send(("memory",))
    except RobotError as exc:
        conn.send(("error", str(exc)))
    except Exception:
        log.exception("building the robot of %s failed", texts[2])
        conn.send(("bug",))
    finally:
        conn.close()


def build_robot(cell: str, urdf: str | None, cell_name: str, base_dir: str | Path | None = None,
                memory: int = ROBOT_MEMORY, timeout_s: float = ROBOT_TIME_S) -> Any:
    """:func:`kinematics.robot.load_robot_text` in a process of its own with at most ``memory`` bytes more
    address space and ``timeout_s``: a robot that needs more is a :class:`RobotError` naming the limit, and the
    server's memory and GIL never see its build."""
    from kinematics.errors import RobotError

    mp = context()
    recv, send = mp.Pipe(duplex=False)
    proc = mp.Process(target=_robot_child, args=(send, (cell, urdf, cell_name, base_dir), memory), daemon=True,
                      name="cockpit-robot")
    proc.start()
    send.close()
    msg: tuple = ("time",)
    try:
        if recv.poll(timeout_s):
            msg = recv.recv()
    except EOFError:
        msg = ("died",)
    finally:
        recv.close()
        proc.join(1.0)
        if proc.exitcode is None:  # still building past its time: killed
            proc.kill()
        proc.join()
    if msg[0] == "robot":
        return msg[1]
    if msg[0] == "error":
        raise RobotError(msg[1])
    if msg[0] == "time":
        raise RobotError(f"{cell_name}: building the robot takes longer than the limit of {timeout_s:g} s")
    if msg[0] == "memory" or (msg[0] == "died" and proc.exitcode is not None and proc.exitcode < 0):
        raise RobotError(f"{cell_name}: building the robot needs more than the limit of {memory >> 20} MiB of "
                         "memory")
    raise RobotError(f"{cell_name}: the robot could not be built (an internal error, see the server's log)")


def study_grid(cfg: Any) -> Any:
    """A study's test poses (:func:`kinematics.study.grid_poses`), run on the study's engine: in a worker
    process, never in the server's."""
    from kinematics.study import grid_poses, validate

    return grid_poses(validate(cfg), cfg)


class PromptCancel:
    """An engine (kinematics/engine.py) whose results stop the moment ``should_stop()`` turns true: the engine's
    own iteration runs in a thread of its own and ``should_stop()`` is asked every 0.1 s while it waits (not only
    when a job comes back); the engine's iterator is closed (what is queued is cancelled) as soon as it yields
    again, at the latest when the engine closes."""

    def __init__(self, engine: Any, should_stop: Any):
        self.engine = engine
        self.should_stop = should_stop
        self.description = engine.description

    def share(self, *objs: Any) -> tuple:
        return tuple(self.engine.share(*objs))

    def map_unordered(self, fn: Any, items: Any) -> Any:
        import queue
        import threading

        results: queue.Queue = queue.Queue()
        stopped = threading.Event()

        def pump() -> None:
            it = self.engine.map_unordered(fn, items)
            try:
                for out in it:
                    results.put(("item", out))
                    if stopped.is_set():
                        break
                results.put(("end", None))
            except BaseException as exc:  # handed to the reader, raised there
                results.put(("error", exc))
            finally:
                close = getattr(it, "close", None)
                if close is not None:
                    close()

        threading.Thread(target=pump, daemon=True, name="cockpit-engine-results").start()
        try:
            while not self.should_stop():
                try:
                    kind, out = results.get(timeout=0.1)
                except queue.Empty:
                    continue
                if kind == "end":
                    return
                if kind == "error":
                    raise out
                yield out
        finally:
            stopped.set()


_STUDIES: set[Any] = set()
"""Study processes running (killed when the server closes: :func:`kill_studies`)."""


def run_study_here(ctx: Any, cfg: Any, workers: int) -> dict:
    """A study's document computed with ``ctx`` (a job context: ``progress``, ``should_stop``) on an engine of
    ``workers`` dask processes opened here (0: this thread); the grid on the engine, a cancel within 0.1 s."""
    from kinematics.engine import open_engine
    from kinematics.study import run_study

    def progress(done: int, total: int) -> None:
        ctx.progress(done / total, f"{done} / {total} runs", force=done == total, runs_done=done, runs_total=total)

    with open_engine(workers=workers) as cluster:
        engine = PromptCancel(cluster, ctx.should_stop)
        grid = [g for _, g in engine.map_unordered(study_grid, [(cfg,)])]
        if not grid:
            raise Cancelled("cancelled")
        return run_study(cfg, engine, progress, ctx.should_stop, grid=grid[0]).document


def _study_child(conn: multiprocessing.connection.Connection, stop: Any, cfg: Any, workers: int) -> None:
    """Entry point of a study's process: :func:`run_study_here`, then ("done", document), ("cancelled",) or
    ("failed", message)."""
    from kinematics.threads import keep_freed_memory, limit_blas_threads

    from .errors import job_message

    limit_blas_threads()
    keep_freed_memory()
    os.nice(NICE)
    try:
        doc = run_study_here(ChildContext(conn, stop), cfg, workers)
        conn.send(("cancelled",) if stop.is_set() else ("done", doc))
    except Cancelled:
        conn.send(("cancelled",))
    except Exception as exc:
        if isinstance(exc, CockpitError | ValueError):
            log.warning("study failed: %s", job_message(exc))
        else:
            log.exception("study failed")
        conn.send(("failed", job_message(exc)))
    finally:
        conn.close()


def _reap(proc: Any) -> None:
    proc.join(GRACE_S)
    if proc.exitcode is None:
        proc.kill()
    proc.join()
    _STUDIES.discard(proc)


def run_study_in(ctx: Any, cfg: Any, workers: int) -> dict:
    """:func:`run_study_here` in a process of its own (not a daemon: it starts the dask cluster's processes);
    its progress comes back through a pipe into ``ctx``. A cancel returns at once; the process gets
    :data:`GRACE_S` to stop its cluster, then is killed."""
    import threading

    mp = context()
    recv, send = mp.Pipe(duplex=False)
    stop = mp.Event()
    proc = mp.Process(target=_study_child, args=(send, stop, cfg, workers), daemon=False, name="cockpit-study")
    proc.start()
    send.close()
    _STUDIES.add(proc)
    outcome: tuple = ()
    try:
        while not outcome and not ctx.should_stop():
            if not recv.poll(0.1):
                if not proc.is_alive() and not recv.poll():
                    break
                continue
            try:
                msg = recv.recv()
            except EOFError:
                break
            if msg[0] == "progress":
                ctx.progress(msg[1], msg[2], force=msg[1] >= 1.0, **msg[3])
            else:
                outcome = msg
    finally:
        stop.set()
        recv.close()
        threading.Thread(target=_reap, args=(proc,), daemon=True, name="cockpit-study-reaper").start()
    if outcome and outcome[0] == "done":
        return outcome[1]
    if ctx.should_stop() or (outcome and outcome[0] == "cancelled"):
        raise Cancelled("cancelled")
    if outcome:
        raise CockpitError(outcome[1])
    raise CockpitError(f"the study's process ended unexpectedly (exit code {proc.exitcode}); nothing was stored")


def kill_studies() -> None:
    """Stop every study process now (the server closes)."""
    for proc in list(_STUDIES):
        proc.kill()
