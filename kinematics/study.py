"""Monte-Carlo calibration studies: what a pose design buys, and where in the volume it is worst.

For every design (method × pose count) and run: draw a hidden "real" robot with the simulator's realistic
magnitudes of the ``truth`` effects, draw the run's own pose set in the volume (random, or D-optimal for the
``model``), simulate its collection (tracker noise, targets facing away not measured, dropouts), calibrate
``model``, and score the calibrated model against the true robot on a fixed grid of test poses over the volume:
every target at every test pose, predicted vs true, noise-free (the calibration never saw these poses).

Seeding: run ``k`` has its own seed from ``np.random.SeedSequence(seed, spawn_key=(k,))``; it draws the true
robot (the same true robot for run ``k`` of every design, so designs are compared on the same robots), and the
run's pose set and collection come from ``SeedSequence(run_seed, spawn_key=(method, count))``. A run depends
on nothing but its seed and design, so the results are identical on any number of workers.

Pose sets are drawn per run (not shared across runs): the spread of a design's accuracy then includes the luck
of the pose draw, which is what an engineer who draws one pose set faces; runs stay independent jobs.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from .calibrate import calibrate
from .compensate import nominal_ik
from .engine import Engine, EngineError, NoWorkers, SerialEngine
from .errors import CockpitError
from .model import FlexibleModel
from .poses import optimal_pose_set, random_pose_set
from .robot import Robot, load_robot
from .simulate import SimOptions, draw_truth, effects_for, simulate
from .spec import parse_spec
from .threads import limit_blas_threads
from .transforms import Array, make_T

METHODS = ("random", "optimal")
FORMAT = "accurate-robot-cockpit/study/1"
STUDY_KEYS = {
    "format": "the file's format and version: `accurate-robot-cockpit/study/1`",
    "config": "the study's settings: `robot`, `volume_mm`, `counts`, `methods`, `model`, `truth`, `runs`, `seed`, "
              "`orientation_deg`, `grid`, `noise`, `dropout`, …",
    "pose_sets": "how the pose sets are drawn (each run its own)",
    "scoring": "what the figures score (every target at every test pose, calibrated vs true, mm)",
    "runs": "one row per run: `design`, `method`, `count`, `run`, `seed`, `status` (`done`, `not_converged`, "
            "`failed` with `error`), `holdout_rms_mm`, `holdout_three_sigma_mm`, `max_mm`, `iterations`, "
            "`poses_measured`, `readings`, `training_rms_mm`",
    "summary": "one row per design: `design`, `method`, `count`, `runs`, `failed`, `mean_rms_mm`, "
               "`p50_three_sigma_mm`, `p95_three_sigma_mm`, `p95_interval_mm` ([low, high], null where the runs "
               "cannot bound it), `mean_max_mm`, `not_converged`",
    "map": "the accuracy map: `points_mm` (the test poses' TCP), `p95_mm` per design, `unreachable_grid_points`, "
           "`what`",
    "engine": "where it ran (`kind`, `workers`, …)",
    "done": "runs done",
    "total": "runs in all",
    "cancelled": "whether it was cancelled",
    "stopped": "why it ended before every run was done, else null",
    "wall_time_s": "its wall time, s",
}
"""STUDY.json's top-level keys and what each holds (the reference's schema; a test compares a written file)."""
MIN_POSES = 8


class StudyError(CockpitError):
    """A study that cannot run as asked (bad design, unreachable volume)."""


@dataclass(frozen=True)
class StudyConfig:
    """What a study varies and what it holds fixed (plain data: it travels to the workers)."""

    robot: str
    """Built-in robot name or cell file."""
    volume: tuple[float, ...]
    """(6,) x0 y0 z0 x1 y1 z1 [m], world frame."""
    counts: tuple[int, ...]
    methods: tuple[str, ...]
    model: str = "seed"
    """The spec that is calibrated."""
    truth: str = "seed"
    """The effects of the hidden robots (tracker frame and target offsets always added)."""
    runs: int = 20
    """Runs per design."""
    seed: int = 0
    orientation_deg: float = 30.0
    grid: tuple[int, int, int] = (5, 4, 3)
    """Test poses per axis of the volume."""
    noise: float | str = "tracker"
    """Tracker σ [m] or ``"tracker"`` (15 µm + 6 µm/m)."""
    dropout: float = 0.02
    magnitude: float = 1.0

    def designs(self) -> list[tuple[str, int]]:
        return [(m, n) for m in self.methods for n in self.counts]


def design_label(method: str, count: int) -> str:
    return f"{method}-{count}"


def run_seed(study_seed: int, run: int) -> int:
    """The seed of run ``run`` [0, 2⁶³): from ``SeedSequence(study_seed, spawn_key=(run,))``."""
    state = np.random.SeedSequence(study_seed, spawn_key=(run,)).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(1))


@functools.lru_cache(maxsize=8)
def _robot(name: str) -> Robot:
    return load_robot(name)


def validate(cfg: StudyConfig) -> Robot:
    """Check a config before any work is sent out; the messages name what is allowed."""
    robot = _robot(cfg.robot)
    if len(cfg.volume) != 6:
        raise StudyError(f"volume needs 6 numbers X0,Y0,Z0,X1,Y1,Z1, got {len(cfg.volume)}")
    v = np.asarray(cfg.volume, dtype=float)
    if not np.all(np.isfinite(v)) or np.any(np.abs(v[3:] - v[:3]) < 1e-3):
        raise StudyError("volume must be finite and at least 1 mm along x, y and z")
    if not cfg.counts or not cfg.methods:
        raise StudyError("a study needs at least one count and one method")
    for n in cfg.counts:
        if n < MIN_POSES:
            raise StudyError(f"count {n}: a calibration needs at least {MIN_POSES} poses")
    for m in cfg.methods:
        if m not in METHODS:
            raise StudyError(f"method {m!r}: valid methods are {', '.join(METHODS)}")
    if len(set(cfg.designs())) != len(cfg.designs()):
        raise StudyError("a design (method × count) is listed twice")
    if cfg.runs < 1:
        raise StudyError(f"runs must be at least 1, got {cfg.runs}")
    if any(g < 1 for g in cfg.grid) or len(cfg.grid) != 3:
        raise StudyError(f"grid needs three counts ≥ 1, got {cfg.grid}")
    parse_spec(robot, cfg.model)
    effects_for(robot, cfg.truth)
    return robot


@dataclass
class GridPoses:
    """The fixed test poses: TCP on a regular grid over the volume, the tool facing the tracker."""

    q: Array
    """(N, dof) [rad, m] reachable test poses."""
    p_world: Array
    """(N, 3) [m] their TCP positions."""
    unreachable: int


def grid_poses(robot: Robot, cfg: StudyConfig) -> GridPoses:
    """Test poses (deterministic: nominal IK seeded with 0); grid points the robot cannot reach are dropped."""
    v = np.asarray(cfg.volume, dtype=float)
    lo, hi = np.minimum(v[:3], v[3:]), np.maximum(v[:3], v[3:])
    axes = [np.linspace(lo[k], hi[k], cfg.grid[k]) if cfg.grid[k] > 1 else np.array([(lo[k] + hi[k]) / 2])
            for k in range(3)]
    p = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    x = robot.T_world_tracker[:3, 3][None, :] - p
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    z = np.array([0.0, 0.0, 1.0]) - x[:, 2:3] * x
    z /= np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-9)
    R = np.stack([x, np.cross(z, x), z], axis=-1)  # tool x axis towards the tracker, z up
    q_seed = np.zeros((len(p), robot.dof))
    hold = []
    for k, j in enumerate(robot.joints):
        if j.kind == "prismatic":
            hold.append(j.name)
            along_x = k == 0 and j.axis[0] == 1.0
            q_seed[:, k] = np.clip(p[:, 0] - robot.T_world_base[0, 3] if along_x else 0.5 * (j.lower + j.upper),
                                   j.lower, j.upper)
    ik = nominal_ik(robot, make_T(R, p), q_seed, hold, rng=np.random.default_rng(0))
    ok = ik.converged & ik.within_limits
    if ok.sum() < max(1, len(p) // 4):
        raise StudyError(f"only {int(ok.sum())} of {len(p)} test-grid points of the volume are reachable by "
                         f"{robot.name} with the tool facing the tracker: move or shrink the volume")
    return GridPoses(ik.q[ok], p[ok], int((~ok).sum()))


@dataclass
class RunResult:
    """One run: its record (the ``runs`` row of STUDY.json) and the error at each test pose."""

    record: dict
    point_rms_mm: Array | None = None
    """(N,) RMS over the targets of the 3D error at each test pose [mm]; None when the run failed."""


def run_one(cfg: StudyConfig, method: str, count: int, run: int, seed: int, grid_q: Array) -> RunResult:
    """One simulated calibration (module level: it is what the workers run)."""
    limit_blas_threads()  # in a worker process too: 2 BLAS threads per worker on 2 cores only spin
    robot = _robot(cfg.robot)
    rec: dict = {"design": design_label(method, count), "method": method, "count": count, "run": run, "seed": seed}
    ss = np.random.SeedSequence(seed)
    rng_truth = np.random.default_rng(ss)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(METHODS.index(method), count)))
    try:
        truth = draw_truth(robot, effects_for(robot, cfg.truth), rng_truth, cfg.magnitude)
        vol = np.asarray(cfg.volume, dtype=float)
        orient = np.radians(cfg.orientation_deg)
        if method == "optimal":
            ps = optimal_pose_set(robot, vol, count, orient, rng, spec=cfg.model)
        else:
            ps = random_pose_set(robot, vol, count, orient, rng)
        data = simulate(robot, ps.q, truth, rng, SimOptions(noise=cfg.noise, dropout=cfg.dropout)).data
        cal = calibrate(FlexibleModel(robot, cfg.model), data, None)
    except (CockpitError, ValueError, np.linalg.LinAlgError) as exc:
        rec.update(status="failed", error=str(exc))
        return RunResult(rec)
    except Exception as exc:  # a library fault in one run must not sink a thousand: recorded, named
        rec.update(status="failed", error=f"internal error: {type(exc).__name__}: {exc}")
        return RunResult(rec)
    pred = cal.model.predict(grid_q, frame="tracker").points[:, :-1]
    true = truth.predict(grid_q, frame="tracker").points[:, :-1]
    e2 = np.sum((pred - true) ** 2, axis=-1)  # (N, M) [m²]
    rms = float(np.sqrt(np.mean(e2)))
    rec.update(status="done" if cal.result.converged else "not_converged",
               holdout_rms_mm=rms * 1e3, holdout_three_sigma_mm=float(3 * rms / np.sqrt(3)) * 1e3,
               max_mm=float(np.sqrt(e2.max())) * 1e3, iterations=int(cal.result.iterations),
               poses_measured=data.n_poses, readings=data.n_obs,
               training_rms_mm=float(cal.result.rms) * 1e3)
    return RunResult(rec, np.sqrt(np.mean(e2, axis=1)) * 1e3)


@dataclass
class Study:
    """A finished (or cancelled) study: ``document`` is STUDY.json."""

    document: dict
    done: int
    total: int
    cancelled: bool = False
    designs: list[str] = field(default_factory=list)
    stopped: str | None = None
    """Why the study ended before every run was done (the engine's message, or an interrupt); None otherwise."""
    interrupted: bool = False
    """Ended by Ctrl-C (KeyboardInterrupt): the document holds the runs done."""


def p95_interval(values: Array, level: float = 0.95) -> tuple[float | None, float | None]:
    """A distribution-free interval of the 95th percentile from ``values`` (the runs' 3σ): order statistics whose
    one-sided coverage is ``level`` each (together 2·level − 1, 90 %). None where the runs cannot bound it: below
    with fewer than 59 runs the largest run may still lie under the true p95 (0.95⁵⁹ < 0.05), so there is no
    upper bound; a lower bound needs about 3 runs."""
    from scipy.stats import binom

    x = np.sort(np.asarray(values, dtype=float))
    n = len(x)
    k = np.arange(1, n + 1)
    lo_ok = binom.sf(k - 1, n, 0.95) >= level  # P(x_(k) <= q95) = P(Bin(n, .95) >= k)
    hi_ok = binom.cdf(k - 1, n, 0.95) >= level  # P(x_(m) > q95) = P(Bin(n, .95) <= m - 1)
    lo = float(x[np.flatnonzero(lo_ok)[-1]]) if lo_ok.any() else None
    hi = float(x[np.flatnonzero(hi_ok)[0]]) if hi_ok.any() else None
    return lo, hi


def _summary(cfg: StudyConfig, results: dict[tuple[int, int], RunResult], n_points: int) -> tuple[list, dict]:
    summary: list[dict] = []
    p95_map: dict[str, list[float | None]] = {}
    for d, (method, count) in enumerate(cfg.designs()):
        ok = [results[d, r] for r in range(cfg.runs) if (d, r) in results and results[d, r].point_rms_mm is not None]
        row: dict = {"design": design_label(method, count), "method": method, "count": count,
                     "runs": len(ok), "failed": sum(1 for r in range(cfg.runs) if (d, r) in results) - len(ok)}
        if ok:
            rms = np.array([r.record["holdout_rms_mm"] for r in ok])
            ts = np.array([r.record["holdout_three_sigma_mm"] for r in ok])
            lo, hi = p95_interval(ts)
            row.update(mean_rms_mm=float(rms.mean()), p50_three_sigma_mm=float(np.percentile(ts, 50)),
                       p95_three_sigma_mm=float(np.percentile(ts, 95)), p95_interval_mm=[lo, hi],
                       mean_max_mm=float(np.mean([r.record["max_mm"] for r in ok])),
                       not_converged=sum(1 for r in ok if r.record["status"] == "not_converged"))
            pts = np.stack([r.point_rms_mm for r in ok if r.point_rms_mm is not None])
            p95_map[row["design"]] = [float(v) for v in np.percentile(pts, 95, axis=0)]
        else:
            p95_map[row["design"]] = [None] * n_points
        summary.append(row)
    return summary, p95_map


def run_study(cfg: StudyConfig, engine: Engine | None = None,
              progress: Callable[[int, int], None] | None = None,
              should_stop: Callable[[], bool] | None = None, grid: GridPoses | None = None) -> Study:
    """Every run of every design of ``cfg`` on ``engine`` (default: this process); ``progress(done, total)``
    after each run; ``should_stop()`` true cancels what has not run (the document then holds the runs done).
    ``grid``: the test poses when already computed (the server computes them on the engine).

    An engine that fails (a cluster left without workers, a job that does not come back) or Ctrl-C ends the study
    with the runs done: ``stopped`` says why (in the document too), nothing done is lost."""
    robot = validate(cfg)
    engine = engine or SerialEngine()
    t0 = time.perf_counter()
    grid = grid if grid is not None else grid_poses(robot, cfg)
    designs = cfg.designs()
    seeds = [run_seed(cfg.seed, r) for r in range(cfg.runs)]
    keys = [(d, r) for d in range(len(designs)) for r in range(cfg.runs)]
    items = [(cfg, designs[d][0], designs[d][1], r, seeds[r], grid.q) for d, r in keys]
    results: dict[tuple[int, int], RunResult] = {}
    cancelled = interrupted = False
    stopped: str | None = None
    it = engine.map_unordered(run_one, items)
    try:
        for i, res in it:
            results[keys[i]] = res
            if progress:
                progress(len(results), len(items))
            if should_stop and should_stop() and len(results) < len(items):
                cancelled = True
                break
    except NoWorkers as exc:  # its message counts the runs (jobs) that came back
        stopped = str(exc)
    except EngineError as exc:
        stopped = f"{exc}; {len(results)} of {len(items)} runs done"
    except KeyboardInterrupt:
        stopped, interrupted = f"interrupted; {len(results)} of {len(items)} runs done", True
    finally:
        close = getattr(it, "close", None)
        if close:
            close()
    summary, p95 = _summary(cfg, results, len(grid.p_world))
    config = {k: v for k, v in asdict(cfg).items() if k != "volume"}
    config.update(volume_mm=[round(v * 1e3, 6) for v in cfg.volume],
                  noise=cfg.noise if isinstance(cfg.noise, str) else f"{cfg.noise * 1e3:g} mm")
    doc = {
        "format": FORMAT,
        "config": config,
        "pose_sets": "drawn per run (each run its own pose set; the spread includes the luck of the draw)",
        "scoring": "every target at every test pose: calibrated model vs the true robot, noise-free, mm",
        "runs": [results[k].record for k in keys if k in results],
        "summary": summary,
        "map": {"points_mm": [[float(c * 1e3) for c in p] for p in grid.p_world],
                "p95_mm": p95, "unreachable_grid_points": grid.unreachable,
                "what": "per test pose: RMS over the targets of the 3D error, 95th percentile over the runs"},
        "engine": dict(engine.description),
        "done": len(results), "total": len(items), "cancelled": cancelled, "stopped": stopped,
        "wall_time_s": time.perf_counter() - t0,
    }
    return Study(doc, len(results), len(items), cancelled, [design_label(m, n) for m, n in designs], stopped,
                 interrupted)
