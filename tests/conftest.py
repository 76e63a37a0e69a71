"""Shared fixtures: robots are loaded once; shared simulated cells are built once per session (a test that edits
one copies it first: the arrays are not frozen, since read-only arrays make numba compile its kernels again);
real data is read from ../shared/data when it is there."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from kinematics.robot import load_robot
from kinematics.threads import limit_blas_threads

if sys.platform != "win32":
    import fcntl  # the background compile's locks (POSIX)

limit_blas_threads()  # one BLAS thread, as in the product (kinematics/threads.py)

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def pytest_xdist_auto_num_workers(config) -> int:
    """Workers for ``-n auto`` (pyproject's addopts): the whole suite (or a folder of it) runs on one pytest-xdist
    worker per CPU, at most 4; a run of named files or tests stays in this process (no workers to start, ``-x`` and
    ``--pdb`` as usual). ``-n N`` or $PYTEST_XDIST_AUTO_NUM_WORKERS choose for themselves."""
    if "PYTEST_XDIST_AUTO_NUM_WORKERS" in os.environ:
        return int(os.environ["PYTEST_XDIST_AUTO_NUM_WORKERS"])
    named = [a for a in config.args if "::" in a or not Path(a.split("::")[0]).is_dir()]
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return 0 if named or cpus < 2 else min(cpus, 4)


# ------------------------------------------------------------------------------------------------ numba kernels
KERNEL_LOCKS = "COCKPIT_TEST_KERNEL_LOCKS"
"""Environment variable (set by the xdist controller for its workers): two lock files, ``serial:parallel``, each
held exclusively by the background compile until those kernels are in numba's disk cache."""

_COMPILE = """import os, sys
from kinematics.warmup import compile_kernels
compile_kernels(parallel=False)
os.close(int(sys.argv[1]))  # the serial kernels are in the cache: the tests that need them go on
compile_kernels(parallel=True)
"""


def pytest_configure(config) -> None:
    """In the xdist controller, before the workers start: compile every numba kernel into the on-disk cache
    (:func:`kinematics.warmup.compile_kernels`) in a background process, while the workers run the tests that
    need no kernel. A worker waits for it the first time it needs a kernel (:func:`wait_for_kernels`), so that the
    workers and the servers they start load the kernels instead of each compiling the same ones at once."""
    if hasattr(config, "workerinput"):
        _gate_kernels()
        return
    if not getattr(config.option, "numprocesses", None) or sys.platform == "win32":
        return
    from kinematics.tape import numba_enabled

    if not numba_enabled():
        return
    locks = [tempfile.mkstemp(prefix=f"cockpit-kernels-{kind}-", suffix=".lock") for kind in ("serial", "parallel")]
    for fd, _ in locks:
        fcntl.flock(fd, fcntl.LOCK_EX)  # held by the child (the same open file) until it closes or exits
    proc = subprocess.Popen([sys.executable, "-c", _COMPILE, str(locks[0][0])], cwd=REPO,
                            pass_fds=[fd for fd, _ in locks], stdout=subprocess.DEVNULL)
    for fd, _ in locks:
        os.close(fd)
    os.environ[KERNEL_LOCKS] = ":".join(path for _, path in locks)
    config.stash[_COMPILING] = (proc, [path for _, path in locks])


_COMPILING = pytest.StashKey[tuple]()


def pytest_unconfigure(config) -> None:
    """(controller) the background compile ended (killed if the session ended first), its lock files removed."""
    proc, paths = config.stash.get(_COMPILING, (None, []))
    if proc is not None and proc.poll() is None:
        proc.kill()
    if proc is not None:
        proc.wait()
    for path in paths:
        Path(path).unlink(missing_ok=True)


_WAITED: set[int] = set()


def wait_for_kernels(parallel: bool = False) -> None:
    """Block until the session's background compile has put the serial (``parallel``: also the pose-parallel)
    kernels in numba's cache; at once outside an xdist session, once done, or if that compile died."""
    locks = os.environ.get(KERNEL_LOCKS, "").split(":")
    for i, path in enumerate(locks[:2] if parallel else locks[:1]):
        if i in _WAITED or not path or not Path(path).exists():
            continue
        with open(path) as f:
            fcntl.flock(f, fcntl.LOCK_SH)  # granted once the compile releases its exclusive lock
        _WAITED.add(i)


def _gate_kernels() -> None:
    """(worker) Until the background compile is done, the first call of a numba function in this process waits for
    it (numba then loads the kernel from the cache instead of compiling it here; a pose-parallel one waits for
    those), and so does the start of a Python process (a server, a CLI run, a job or dask worker process: for the
    serial kernels, the product's default)."""
    if not os.environ.get(KERNEL_LOCKS):
        return
    try:
        from numba.core.dispatcher import Dispatcher
    except ImportError:
        return
    import multiprocessing.process

    compile_for_args = Dispatcher._compile_for_args
    popen_init = subprocess.Popen.__init__
    process_start = multiprocessing.process.BaseProcess.start

    def compiling(self, *args, **kws):
        wait_for_kernels(parallel=bool(self.targetoptions.get("parallel")))
        return compile_for_args(self, *args, **kws)

    def popen(self, args, *a, **k):
        exe = args[0] if isinstance(args, (list, tuple)) else str(args).split(" ")[0]
        if os.path.basename(str(exe)).startswith("python"):
            wait_for_kernels()
        popen_init(self, args, *a, **k)

    def start(self):
        wait_for_kernels()
        process_start(self)

    Dispatcher._compile_for_args = compiling  # type: ignore[method-assign]
    subprocess.Popen.__init__ = popen  # type: ignore[method-assign]
    multiprocessing.process.BaseProcess.start = start  # type: ignore[method-assign]


KERNEL_FREE = ("test_layout.py", "test_spec.py", "test_measurements.py", "test_fuzz_measurements.py",
               "test_security.py", "test_store.py", "test_store_integrity.py", "test_jobs.py", "test_transforms.py",
               "test_breakdown.py", "test_robots.py", "test_scene.py")
"""Test files whose tests (most of them, for the last two) run no numba kernel and start no Python process: the
workers run them first, while the kernels compile (a test here that needs a kernel only waits for it)."""


def pytest_collection_modifyitems(config, items) -> None:
    """(worker, while the kernels compile in the background) The tests of :data:`KERNEL_FREE` first, the rest in
    their order (xdist's loadgroup still hands out the browser group, its longest chain, first)."""
    if os.environ.get(KERNEL_LOCKS):
        order = {name: i for i, name in enumerate(KERNEL_FREE)}
        items.sort(key=lambda item: order.get(item.path.name, len(order)))


@pytest.fixture(scope="session")
def kr360():
    return load_robot("kr360-rail")


@pytest.fixture(scope="session")
def ur10():
    return load_robot("ur10-tmac")


@pytest.fixture(scope="session")
def tiago():
    return load_robot("tiago-hand")


VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])
"""The default robot's working volume in the tests [m] (world x0 y0 z0 x1 y1 z1)."""


@pytest.fixture(scope="session")
def kr360_rigid_cell(kr360):
    """(truth model, data): the default robot with rigid errors, 80 random poses, σ = 15 µm, no dropout."""
    from kinematics.poses import random_pose_set
    from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate
    rng = np.random.default_rng(21)
    ps = random_pose_set(kr360, VOLUME, 80, np.radians(30), rng)
    truth = draw_truth(kr360, effects_for(kr360, "rigid"), rng)
    return truth, simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data


def data_file(rel: str) -> Path:
    path = DATA / rel
    if not path.is_file():
        pytest.skip(f"real data {path} is not present")
    return path
