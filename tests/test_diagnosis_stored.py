"""The diagnosis gives the reports it gave before (issue 28: the split of kinematics/diagnosis into a package of its
stages changed no result). Stored REPORT.json files in tests/data/diagnosis/, written by the single-module code
before the split (bit for bit equal to the package's there); compared here key by key, strings and counts exactly,
numbers to 1e-9 relative (a numpy or BLAS build may move the last bits, never a choice).

Regenerate after a change that is *meant* to change the diagnosis (and say so in the commit):
``python tests/test_diagnosis_stored.py --write``."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
STORED = ROOT / "tests" / "data" / "diagnosis"
DATA = ROOT.parent / "shared" / "data"
# bench/diagnosis.py's cases, each with the seed the bench gives it (1 + 17 × its index when stored)
SIM = {"sim_link_compliance_q1": ("link_compliance@q1", 239),
       "sim_gear_errors_q3_q5": ("transmission_error at q3 and q5 (gear errors at two joints)", 375),
       "sim_seed_story": ("seed story: rigid in a small volume", 443)}
UR10 = {"ur10_series_C_half": "same", "ur10_series_C_to_D": "refit"}


def _clean(o):
    """The report as JSON keeps it (non-finite numbers as strings)."""
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def sim_report(name: str) -> dict:
    sys.path.insert(0, str(ROOT / "bench"))
    import diagnosis as bench  # bench/diagnosis.py

    from kinematics.robot import load_robot
    from kinematics.threads import limit_blas_threads

    limit_blas_threads()  # as bench/diagnosis.py runs (BLAS threads move the last bits of the score test)
    case_name, seed = SIM[name]
    case = next(c for c in bench.CASES if c.name == case_name)
    got: list[dict] = []
    real = bench.diagnose

    def keep(*a, **kw):
        d = real(*a, **kw)
        got.append(d.report)
        return d

    bench.diagnose = keep
    try:
        bench.run_case(load_robot("kr360-rail"), case, seed)
    finally:
        bench.diagnose = real
    return _clean(got[0])


def ur10_report(name: str) -> dict:
    from app.services import train_holdout
    from kinematics.diagnosis import DiagnoseOptions, diagnose
    from kinematics.measurements import read_measurements
    from kinematics.robot import load_robot
    from kinematics.threads import limit_blas_threads

    limit_blas_threads()
    robot = load_robot("ur10-tmac")
    c = read_measurements(DATA / "ur10-ipa" / "series_C.csv", robot)
    if UR10[name] == "same":
        train, hold, _ = train_holdout(c, None, 0.5, 0)
        assert hold is not None
    else:
        train, hold = c, read_measurements(DATA / "ur10-ipa" / "series_D.csv", robot)
    opts = DiagnoseOptions(noise_mm=0.01, holdout_tracker=UR10[name], threads=2)
    return _clean(diagnose(robot, train, hold, "rigid", opts).report)


def differences(a, b, path: str = "") -> list[str]:
    """Where two reports differ: keys, strings, lengths exactly; numbers beyond 1e-9 relative."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}.{k}: only in one" for k in sorted(set(a) ^ set(b))]
        return out + [d for k in sorted(set(a) & set(b)) for d in differences(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} vs {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in differences(x, y, f"{path}[{i}]")]
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        same = a == b or abs(a - b) <= 1e-9 * max(abs(a), abs(b)) + 1e-300
        return [] if same else [f"{path}: {a!r} vs {b!r}"]
    return [] if a == b else [f"{path}: {a!r} vs {b!r}"]


def test_the_comparison_sees_a_change():
    rep = json.loads((STORED / "sim_seed_story.json").read_text())
    moved = json.loads(json.dumps(rep))
    moved["verdict"]["remaining_rms_mm"] *= 1 + 1e-6
    moved["steps"][0]["label"] = "joint_compliance@q4"
    assert differences(rep, rep) == []
    assert differences(rep, moved) == [".steps[0].label: 'joint_compliance@q3' vs 'joint_compliance@q4'",
                                       f".verdict.remaining_rms_mm: {rep['verdict']['remaining_rms_mm']!r} vs "
                                       f"{moved['verdict']['remaining_rms_mm']!r}"]


@pytest.mark.slow  # 7-18 s each: the slow tier (`-m slow`; after a change to the diagnosis, run it first)
@pytest.mark.parametrize("name", sorted(SIM))
def test_simulated_cells_give_the_stored_reports(name):
    stored = json.loads((STORED / f"{name}.json").read_text())
    assert differences(stored, sim_report(name)) == []


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(UR10))
def test_the_ur10_series_give_the_stored_reports(name):
    from conftest import data_file

    data_file("ur10-ipa/series_C.csv")
    data_file("ur10-ipa/series_D.csv")
    stored = json.loads((STORED / f"{name}.json").read_text())
    got = ur10_report(name)
    assert np.isclose(got["verdict"]["remaining_rms_mm"], stored["verdict"]["remaining_rms_mm"], rtol=1e-9)
    assert differences(stored, got) == []


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("usage: python tests/test_diagnosis_stored.py --write   (rewrites tests/data/diagnosis/*.json)")
    sys.path.insert(0, str(ROOT))
    for n in SIM:
        (STORED / f"{n}.json").write_text(json.dumps(sim_report(n), indent=1, sort_keys=True, default=str))
    for n in UR10:
        (STORED / f"{n}.json").write_text(json.dumps(ur10_report(n), indent=1, sort_keys=True, default=str))
    print(f"wrote {len(SIM) + len(UR10)} reports to {STORED}")
