"""A fleet: many (robot, data file, model) entries, each calibrated and diagnosed, one summary table.

The manifest (TOML; paths relative to the manifest's folder)::

    [defaults]                 # optional: any entry key, for every entry
    model = "rigid"

    [[entry]]
    name = "cell-3 UR10"       # default: the data file's name
    robot = "ur10-tmac"        # built-in name or cell file
    data = "series_C.csv"      # measurement file
    model = "rigid"            # the current model (preset or spec)
    holdout = "series_D.csv"   # optional: else a seeded `holdout_fraction` (0.5) of the poses is held out
    noise_mm = 0.01            # optional: σ per axis when the data cannot give the noise floor
    max_steps = 6              # optional: most effects the diagnosis adds
    seed = 0                   # optional: seed of the held-out split

Everything a worker needs is checked and read here first (robot, spec, data files), so a manifest error names
the file and the entry before any work is sent out; each entry then runs as one job on the engine (the data
travels with the job, so workers on other machines need no shared file system). An entry that fails (a
diagnosis that cannot estimate its floor, say) is reported as failed with its message; the rest go on.
"""

from __future__ import annotations

import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .calibrate import calibrate, split_holdout
from .diagnosis import DiagnoseOptions, diagnose
from .engine import Engine, EngineError, SerialEngine
from .errors import CockpitError
from .measurements import Dataset, read_measurements
from .model import FlexibleModel
from .robot import BUILTIN, load_robot
from .spec import parse_spec
from .threads import limit_blas_threads

FORMAT = "accurate-robot-cockpit/fleet/1"
KEYS = {"name": str, "robot": str, "data": str, "model": str, "holdout": str, "holdout_fraction": float,
        "noise_mm": float, "max_steps": int, "seed": int}
DEFAULTS = {"model": "rigid", "holdout_fraction": 0.5, "max_steps": 6, "seed": 0}


class ManifestError(CockpitError):
    """A fleet manifest that cannot be run; the message names the file and the entry."""


@dataclass
class Entry:
    """One checked manifest entry, ready to travel to a worker."""

    index: int
    name: str
    robot: str
    model: str
    data_path: str
    train: Dataset
    holdout: Dataset | None
    holdout_fraction: float
    noise_mm: float | None
    max_steps: int
    seed: int


def _entry(path: Path, k: int, raw: dict, defaults: dict) -> Entry:
    where = f"{path}: entry {k + 1}" + (f" ({raw['name']!r})" if isinstance(raw.get("name"), str) else "")
    e = {**DEFAULTS, **defaults, **raw}
    unknown = sorted(set(e) - set(KEYS))
    if unknown:
        raise ManifestError(f"{where}: unknown key {unknown[0]!r}: valid keys are {', '.join(KEYS)}")
    for key in ("robot", "data"):
        if key not in e:
            raise ManifestError(f"{where}: missing {key!r} (every entry needs robot and data)")
    for key, typ in KEYS.items():
        if key in e and not (isinstance(e[key], typ) or (typ is float and isinstance(e[key], int))):
            raise ManifestError(f"{where}: {key} must be a {typ.__name__}, got {e[key]!r}")
        if key in e and isinstance(e[key], bool):
            raise ManifestError(f"{where}: {key} must be a {typ.__name__}, got {e[key]!r}")
    if not 0 < e["holdout_fraction"] < 1:
        raise ManifestError(f"{where}: holdout_fraction must lie between 0 and 1, got {e['holdout_fraction']}")

    def local(p: str) -> Path:
        q = Path(p).expanduser()
        return q if q.is_absolute() else path.parent / q

    robot_name = e["robot"] if e["robot"] in BUILTIN else str(local(e["robot"]))
    try:
        robot = load_robot(robot_name)
        parse_spec(robot, e["model"])
        files = {}
        for key in ("data", "holdout"):
            if key in e:
                f = local(e[key])
                if not f.is_file():
                    raise ManifestError(f"{key} file {f} not found")
                files[key] = read_measurements(f, robot)
    except CockpitError as exc:
        raise ManifestError(f"{where}: {exc}") from None
    return Entry(k, e.get("name") or Path(e["data"]).name, robot_name, e["model"], str(local(e["data"])),
                 files["data"], files.get("holdout"), float(e["holdout_fraction"]),
                 None if e.get("noise_mm") is None else float(e["noise_mm"]), int(e["max_steps"]), int(e["seed"]))


def read_manifest(path: str | Path) -> list[Entry]:
    """Every entry of a manifest, checked and with its data read."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ManifestError(f"{p}: cannot read the manifest: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ManifestError(f"{p}: not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - {"defaults", "entry"})
    if unknown:
        raise ManifestError(f"{p}: unknown table {unknown[0]!r}: a manifest has [defaults] and [[entry]] tables")
    entries = doc.get("entry")
    if not isinstance(entries, list) or not entries:
        raise ManifestError(f"{p}: no [[entry]] tables: each entry names a robot, a data file and a model")
    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise ManifestError(f"{p}: defaults must be a table")
    out = [_entry(p, k, raw, defaults) for k, raw in enumerate(entries)]
    names = [e.name for e in out]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise ManifestError(f"{p}: two entries are named {dup!r}: give each a distinct name")
    return out


def run_entry(entry: Entry) -> dict:
    """Calibrate and diagnose one entry (module level: what the workers run); never raises on bad data."""
    limit_blas_threads()  # in a worker process too
    t0 = time.perf_counter()
    row: dict = {"name": entry.name, "robot": entry.robot, "data": entry.data_path, "model": entry.model}
    try:
        robot = load_robot(entry.robot)
        if entry.holdout is not None:
            train, hold = entry.train, entry.holdout
        else:
            train, hold, _ = split_holdout(entry.train, entry.holdout_fraction, entry.seed)
        cal = calibrate(FlexibleModel(robot, entry.model), train, hold)
        diag = diagnose(robot, train, hold, entry.model,
                        DiagnoseOptions(noise_mm=entry.noise_mm, max_steps=entry.max_steps))
    except (CockpitError, ValueError, ArithmeticError) as exc:
        row.update(status="failed", error=str(exc), wall_time_s=time.perf_counter() - t0)
        return row
    except Exception as exc:  # a library fault on one entry must not sink the fleet: named, never a traceback
        row.update(status="failed", error=f"internal error: {type(exc).__name__}: {exc}",
                   wall_time_s=time.perf_counter() - t0)
        return row
    rep, h = diag.report, cal.report["holdout"]
    steps = rep["steps"]
    top = None
    if steps:
        s = steps[0]
        opts = ";".join(f"{k}={v}" for k, v in (s["options"] or {}).items())
        top = f"{s['effect']}@{s['location']}" + (f"({opts})" if opts else "")
    row.update(status="done", training_poses=train.n_poses, holdout_poses=hold.n_poses,
               holdout_nominal_mm=h["nominal"]["targets"]["rms_mm"],
               holdout_before_mm=rep["baseline"]["holdout_rms_mm"],
               holdout_after_mm=rep["verdict"]["remaining_rms_mm"],
               calibrated_three_sigma_mm=h["calibrated"]["targets"]["three_sigma_mm"],
               noise_floor_mm=rep["noise_floor_mm"], verdict=rep["verdict"]["status"], top_effect=top,
               warning=rep["verdict"].get("warning"),
               added=[f"{s['effect']}@{s['location']}" for s in steps],
               converged=bool(cal.result.converged), diagnosis=rep, wall_time_s=time.perf_counter() - t0)
    return row


def run_fleet(manifest: str | Path, engine: Engine | None = None, progress=None, should_stop=None) -> dict:
    """FLEET.json: every entry of ``manifest`` calibrated and diagnosed on ``engine`` (default: this process).
    An engine that fails (no worker left) or Ctrl-C ends it with the entries done; ``stopped`` says why."""
    entries = read_manifest(manifest)
    engine = engine or SerialEngine()
    t0 = time.perf_counter()
    rows: dict[int, dict] = {}
    stopped: str | None = None
    it = engine.map_unordered(run_entry, [(e,) for e in entries])
    try:
        for i, row in it:
            rows[i] = row
            if progress:
                progress(len(rows), len(entries), row)
            if should_stop and should_stop():
                break
    except EngineError as exc:
        stopped = f"{exc}; {len(rows)} of {len(entries)} entries done"
    except KeyboardInterrupt:
        stopped = f"interrupted; {len(rows)} of {len(entries)} entries done"
    finally:
        close = getattr(it, "close", None)
        if close:
            close()
    return {"format": FORMAT, "manifest": str(manifest), "engine": dict(engine.description),
            "entries": [rows[k] for k in sorted(rows)], "done": len(rows), "total": len(entries),
            "failed": sum(1 for r in rows.values() if r["status"] == "failed"), "stopped": stopped,
            "wall_time_s": time.perf_counter() - t0}
