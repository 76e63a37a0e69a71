"""Studies and fleets: seeding independent of the engine, the scoring, cancel, manifests, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from kinematics.engine import EngineError, SerialEngine, open_engine
from kinematics.fleet import ManifestError, read_manifest, run_fleet
from kinematics.study import StudyConfig, StudyError, grid_poses, run_one, run_seed, run_study, validate

REPO = Path(__file__).resolve().parents[1]
VOLUME = (0.0, 1.5, 0.3, 4.0, 3.2, 2.3)
SMALL = StudyConfig("kr360-rail", VOLUME, (12,), ("random", "optimal"), model="rigid", truth="rigid", runs=2,
                    seed=5, grid=(3, 2, 2))


@pytest.fixture(scope="module")
def serial_study():
    return run_study(SMALL)


@pytest.mark.slow
def test_two_local_workers_and_serial_give_identical_runs(serial_study):
    with open_engine(workers=2) as eng:
        assert eng.description == {"kind": "local", "workers": 2}
        study = run_study(SMALL, eng)
    a, b = serial_study.document, study.document
    assert len(a["runs"]) == 4 and a["done"] == a["total"] == 4
    assert a["runs"] == b["runs"]  # every float to the last bit
    assert a["map"] == b["map"] and a["summary"] == b["summary"]
    assert b["engine"]["kind"] == "local" and a["engine"]["kind"] == "serial"


def test_runs_keys_summary_and_map(serial_study):
    doc = serial_study.document
    for r in doc["runs"]:
        assert {"design", "method", "count", "run", "seed", "holdout_rms_mm", "holdout_three_sigma_mm", "max_mm",
                "iterations"} <= set(r)
        assert r["status"] == "done" and r["seed"] == run_seed(5, r["run"])
        assert r["max_mm"] >= r["holdout_rms_mm"] > 0
        assert r["holdout_three_sigma_mm"] == pytest.approx(np.sqrt(3) * r["holdout_rms_mm"])
    assert [s["design"] for s in doc["summary"]] == ["random-12", "optimal-12"]
    for s in doc["summary"]:
        ts = [r["holdout_three_sigma_mm"] for r in doc["runs"] if r["design"] == s["design"]]
        assert s["p50_three_sigma_mm"] == pytest.approx(np.median(ts))
        assert min(ts) <= s["p95_three_sigma_mm"] <= max(ts)
        assert s["mean_rms_mm"] == pytest.approx(np.mean([r["holdout_rms_mm"] for r in doc["runs"]
                                                          if r["design"] == s["design"]]))
    m = doc["map"]
    assert len(m["points_mm"]) + m["unreachable_grid_points"] == 12
    assert set(m["p95_mm"]) == {s["design"] for s in doc["summary"]}
    # the per-point p95 lies within the runs' own range: max over the points ≥ the run's RMS over them
    assert all(len(v) == len(m["points_mm"]) for v in m["p95_mm"].values())
    for p in m["points_mm"]:
        assert all(lo - 1e-6 <= c <= hi + 1e-6 for c, lo, hi in zip(p, [v * 1e3 for v in VOLUME[:3]],
                                                                  [v * 1e3 for v in VOLUME[3:]], strict=True))


def test_run_is_reproduced_from_its_record_and_truth_is_common_across_designs(kr360, serial_study):
    grid = grid_poses(kr360, SMALL)
    rec = serial_study.document["runs"][3]
    other = serial_study.document["runs"][1]
    assert (rec["design"], rec["run"], other["design"], other["run"]) == ("optimal-12", 1, "random-12", 1)
    assert rec["seed"] == other["seed"]  # run 1 of every design: the same true robot
    again = run_one(SMALL, rec["method"], rec["count"], rec["run"], rec["seed"], grid.q)
    assert again.record == rec
    # more runs keep the first runs (run k's seed depends on the study seed and k only)
    assert [run_seed(5, k) for k in range(2)] == [run_seed(5, k) for k in range(5)][:2]
    assert run_seed(5, 0) != run_seed(6, 0) and run_seed(5, 0) != run_seed(5, 1)


def test_more_poses_calibrate_better():
    cfg = replace(SMALL, counts=(10, 60), methods=("random",), runs=2)
    doc = run_study(cfg).document
    by = {s["count"]: s for s in doc["summary"]}
    assert by[60]["mean_rms_mm"] < 0.7 * by[10]["mean_rms_mm"]


def test_cancel_keeps_the_runs_done():
    calls = []
    study = run_study(replace(SMALL, counts=(12, 20), methods=("random",)), SerialEngine(),
                      progress=lambda d, t: calls.append((d, t)), should_stop=lambda: len(calls) >= 1)
    assert study.cancelled and study.done == 1 and study.total == 4
    assert calls == [(1, 4)] and len(study.document["runs"]) == 1
    s = study.document["summary"]
    assert s[0]["runs"] == 1 and s[1]["runs"] == 0 and study.document["map"]["p95_mm"]["random-20"][0] is None


@pytest.mark.parametrize("change, message", [
    ({"counts": (4,)}, "count 4: a calibration needs at least 8 poses"),
    ({"methods": ("grid",)}, "method 'grid': valid methods are random, optimal"),
    ({"runs": 0}, "runs must be at least 1, got 0"),
    ({"counts": (12, 12)}, "a design (method × count) is listed twice"),
    ({"volume": (0, 0, 0, 1, 1, 0)}, "volume must be finite and at least 1 mm along x, y and z"),
])
def test_bad_config_is_named(change, message):
    with pytest.raises(StudyError) as exc:
        validate(replace(SMALL, **change))
    assert str(exc.value) == message


def test_unreachable_volume_is_a_clear_error(kr360):
    with pytest.raises(StudyError, match="test-grid points of the volume are reachable"):
        grid_poses(kr360, replace(SMALL, volume=(20.0, 20.0, 20.0, 21.0, 21.0, 21.0)))


def test_engine_arguments_are_checked():
    with pytest.raises(EngineError, match="either a worker count"):
        with open_engine(workers=2, scheduler="tcp://127.0.0.1:1"):
            pass
    with pytest.raises(EngineError, match="workers must be 0"):
        with open_engine(workers=-1):
            pass


def test_kinematics_does_not_import_dask():
    code = "import sys, kinematics.study, kinematics.fleet, kinematics.engine; print('distributed' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout.strip() == "False"


def test_cli_study_writes_the_document(tmp_path, capsys):
    out, html = tmp_path / "s.json", tmp_path / "s.html"
    rc = main(["study", "--volume", "0,1500,300,4000,3200,2300", "--count", "12", "--method", "random",
               "--model", "rigid", "--truth", "rigid", "--runs", "2", "--seed", "5", "--grid", "3,2,2",
               "--workers", "0", "--out", str(out), "--html", str(html)])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert {"runs", "summary", "map", "engine"} <= set(doc) and doc["engine"] == {"kind": "serial", "workers": 1}
    assert doc["config"]["volume_mm"] == [0, 1500, 300, 4000, 3200, 2300]
    assert "random-12" in capsys.readouterr().out
    text = html.read_text()
    assert "Plotly.newPlot" in text and "<script src=" not in text  # plotly.js inline: no network


def test_cli_study_bad_input_names_the_flag(tmp_path, capsys):
    rc = main(["study", "--volume", "0,1,2", "--count", "12", "--workers", "0", "--out", str(tmp_path / "s.json")])
    assert rc == 2
    assert "--volume '0,1,2': expected 6 comma-separated numbers" in capsys.readouterr().err
    rc = main(["study", "--volume", "0,1500,300,4000,3200,2300", "--count", "twelve", "--workers", "0",
               "--out", str(tmp_path / "s.json")])
    assert rc == 2 and "--count 'twelve'" in capsys.readouterr().err
    assert not (tmp_path / "s.json").exists()


# ---------------------------------------------------------------------------------------------- fleet
@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    for name, effects, seed in (("a.csv", "rigid+joint_compliance@q2", 1), ("b.csv", "rigid", 2)):
        assert main(["simulate", "--effects", effects, "--poses", "160", "--seed", str(seed), "--noise-mm", "0.015",
                     "--out", str(d / name)]) == 0
    return d


def _manifest(d: Path, text: str) -> Path:
    p = d / "fleet.toml"
    p.write_text(text)
    return p


def test_fleet_calibrates_and_diagnoses_every_entry(fleet_dir, capsys):
    m = _manifest(fleet_dir, '[defaults]\nmodel = "rigid"\n\n[[entry]]\nname = "cell A"\nrobot = "kr360-rail"\n'
                             'data = "a.csv"\n\n[[entry]]\nname = "cell B"\nrobot = "kr360-rail"\ndata = "b.csv"\n')
    rc = main(["fleet", str(m), "--workers", "0", "--out", str(fleet_dir / "f.json"), "--html",
               str(fleet_dir / "f.html")])
    assert rc == 0
    doc = json.loads((fleet_dir / "f.json").read_text())
    a, b = doc["entries"]
    assert (a["name"], b["name"]) == ("cell A", "cell B") and doc["failed"] == 0
    # cell A's robot bends at q2: the diagnosis finds it and the held-out error falls; cell B is rigid
    assert a["top_effect"] == "joint_compliance@q2" and a["holdout_after_mm"] < 0.5 * a["holdout_before_mm"]
    assert a["holdout_nominal_mm"] > a["holdout_before_mm"]
    assert b["verdict"] == "none" and b["top_effect"] is None
    out = capsys.readouterr().out
    assert "joint_compliance@q2" in out and "cell B" in out
    assert "<td>cell A</td>" in (fleet_dir / "f.html").read_text()


@pytest.mark.parametrize("body, message", [
    ('[[entry]]\nrobot = "kr360-rail"\n', "entry 1: missing 'data' (every entry needs robot and data)"),
    ('[[entry]]\nname = "x"\nrobot = "kr360-rail"\ndata = "nope.csv"\n', "entry 1 ('x'): data file "),
    ('[[entry]]\nrobot = "kr360-rail"\ndata = "a.csv"\ncolour = "red"\n', "entry 1: unknown key 'colour': valid keys"),
    ('[[entry]]\nrobot = "kr360-rail"\ndata = "a.csv"\n[[entry]]\nrobot = "r2d2"\ndata = "a.csv"\n', "entry 2: "),
    ('[[entry]]\nrobot = "kr360-rail"\ndata = "a.csv"\nmodel = "bogus"\n', "entry 1: unknown effect 'bogus'"),
    ('[[entry]]\nrobot = "kr360-rail"\ndata = "a.csv"\nmax_steps = "6"\n', "entry 1: max_steps must be a int"),
    ('robot = "kr360-rail"\n', "unknown table 'robot'"),
    ('[[entry]\n', "not valid TOML"),
])
def test_manifest_errors_name_file_and_entry(fleet_dir, body, message):
    m = _manifest(fleet_dir, body)
    with pytest.raises(ManifestError) as exc:
        read_manifest(m)
    assert str(exc.value).startswith(f"{m}: ") and message in str(exc.value)


def test_fleet_entry_that_fails_is_reported_and_the_rest_run(fleet_dir):
    # one target only → no independent target pair for the noise floor and no noise_mm: that entry fails
    one = fleet_dir / "one.csv"
    lines = [ln for ln in (fleet_dir / "b.csv").read_text().splitlines() if ",S1," in ln or not ln[:1].isdigit()]
    one.write_text("\n".join(lines) + "\n")
    m = _manifest(fleet_dir, '[[entry]]\nrobot = "kr360-rail"\ndata = "one.csv"\n'
                             '[[entry]]\nrobot = "kr360-rail"\ndata = "b.csv"\nmax_steps = 1\n')
    doc = run_fleet(m)
    assert doc["failed"] == 1 and doc["entries"][0]["status"] == "failed"
    assert "noise floor cannot be estimated" in doc["entries"][0]["error"]
    assert doc["entries"][1]["status"] == "done"


@pytest.mark.slow
def test_bench_study_quick(capsys, monkeypatch):
    import re
    import runpy

    monkeypatch.setattr(sys, "argv", ["bench/study.py", "--quick", "--only", "scaling"])
    runpy.run_path(str(REPO / "bench" / "study.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert re.search(r"^1 worker: [\d.]+ s", out, re.M) and re.search(r"^2 workers: [\d.]+ s", out, re.M)
    assert re.search(r"speed-up: [\d.]+× on 2 workers; identical runs: yes", out)


# ---------------------------------------------------------------------------------------------- REST
@pytest.fixture()
def api(tmp_path):
    from fastapi.testclient import TestClient

    from app.server import Settings, create_app

    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url="http://127.0.0.1:8000") as c:
        yield c


def _wait(c, jid):
    from test_api import _wait as wait_job

    return wait_job(c, "studies", jid)


STUDY_BODY = {"volume": [0, 1500, 300, 4000, 3200, 2300], "counts": [12], "methods": ["random", "optimal"],
              "model": "rigid", "truth": "rigid", "runs": 2, "seed": 5, "grid": [3, 2, 2], "workers": 0}


def test_rest_study_runs_like_the_library(api, serial_study):
    r = api.post("/api/studies", json=STUDY_BODY)
    assert r.status_code == 202, r.text
    j = _wait(api, r.json()["id"])
    assert j["status"] == "done" and j["progress"] == 1.0 and j["message"] == "4 / 4 runs"
    assert j["result"]["runs"] == serial_study.document["runs"]  # the same study as SMALL
    assert [s["id"] for s in api.get("/api/studies").json()] == [j["id"]]
    rep = api.get(f"/api/studies/{j['id']}/report")
    assert rep.status_code == 200 and rep.json()["summary"] == serial_study.document["summary"]
    assert api.delete(f"/api/studies/{j['id']}").status_code == 409  # nothing left to cancel
    assert api.post(f"/api/studies/{j['id']}/scene", json={}).status_code == 409  # headless: no scene


def test_rest_study_of_an_added_robot(api, serial_study):
    """A robot added from its URDF + cell file is studied like a built-in one (the workers load the server's copy
    of its cell file); the same geometry as the built-in KR360 gives the same runs, and the document names it."""
    from kinematics.robot import ROBOTS_DIR

    urdf = (ROBOTS_DIR / "kr360_rail.urdf").read_bytes()
    cell = (ROBOTS_DIR / "kr360-rail.toml").read_text().replace('name = "kr360-rail"', 'name = "my-kr360"')
    assert api.post("/api/robots", files={"cell": ("mine.toml", cell.encode()),
                                          "urdf": ("kr360_rail.urdf", urdf)}).status_code == 201
    r = api.post("/api/studies", json={**STUDY_BODY, "robot": "my-kr360"})
    assert r.status_code == 202, r.text
    j = _wait(api, r.json()["id"])
    assert j["status"] == "done", j
    assert j["result"]["config"]["robot"] == "my-kr360" and "/" not in j["result"]["config"]["robot"]
    assert j["result"]["runs"] == serial_study.document["runs"]


def test_rest_study_cancel(api):
    r = api.post("/api/studies", json={**STUDY_BODY, "counts": [12, 16, 20], "runs": 30})
    jid = r.json()["id"]
    assert api.delete(f"/api/studies/{jid}").json()["status"] == "cancelling"
    j = _wait(api, jid)
    assert j["status"] == "cancelled"


@pytest.mark.parametrize("change, status, detail", [
    ({"counts": [4]}, 422, "count 4: a calibration needs at least 8 poses"),
    ({"methods": ["grid"]}, 422, "method 'grid': valid methods are random, optimal"),
    ({"robot": "my-robot"}, 404, None),
    ({"model": "bogus"}, 422, "unknown effect 'bogus'"),
    ({"volume": [0, 1, 2]}, 422, None),
    ({"workers": 99}, 422, "workers 99: this machine has"),
])
def test_rest_study_refuses_bad_input(api, change, status, detail):
    r = api.post("/api/studies", json={**STUDY_BODY, **change})
    assert r.status_code in (status, 422), r.text
    if detail:
        assert detail in r.json()["detail"]
    assert api.get("/api/studies").json() == []


def test_turbo_colours_run_from_blue_to_red():
    from app.routes.studies import turbo

    c = turbo(np.array([0.0, 0.5, 1.0, 2.0]))
    assert c.dtype == np.uint8 and c[0, 2] > c[0, 0] and c[2, 0] > c[2, 2] and (c[3] == c[2]).all()


def test_a_failed_run_is_recorded_and_the_study_goes_on(monkeypatch):
    import kinematics.study as st

    real = st.calibrate
    calls = []

    def flaky(model, data, hold):
        calls.append(1)
        if len(calls) == 1:
            raise IndexError("index 252 is out of bounds")
        return real(model, data, hold)

    monkeypatch.setattr(st, "calibrate", flaky)
    doc = run_study(replace(SMALL, methods=("random",))).document
    first, second = doc["runs"]
    assert first["status"] == "failed" and first["error"] == "internal error: IndexError: index 252 is out of bounds"
    assert "holdout_rms_mm" not in first and second["status"] == "done"
    s = doc["summary"][0]
    assert (s["runs"], s["failed"]) == (1, 1) and s["mean_rms_mm"] == second["holdout_rms_mm"]


def test_the_fleet_table_and_page_show_the_diagnosis_warning(fleet_dir, capsys, monkeypatch):
    """Issue 23 #5: a diagnosis whose added effects raise the held-out RMS (TIAGo 4.02 -> 4.66 mm) read
    'partly_explained' in the table and FLEET.html; the page inlined 4.8 MB of plotly and the engine as a dict."""
    import kinematics.fleet as fleet

    real = fleet.diagnose
    warning = ("the added effects raise the held-out RMS (4.0200 → 4.6600 mm): what the training poses chose does "
               "not carry over to the held-out poses")

    def warned(*a, **k):  # the real diagnosis, its verdict carrying the warning the verdict writes in that case
        d = real(*a, **k)
        d.report["verdict"]["warning"] = warning
        return d

    monkeypatch.setattr(fleet, "diagnose", warned)
    m = _manifest(fleet_dir, '[[entry]]\nname = "tiago"\nrobot = "kr360-rail"\ndata = "a.csv"\nmax_steps = 1\n')
    html_path = fleet_dir / "w.html"
    assert main(["fleet", str(m), "--workers", "0", "--out", str(fleet_dir / "w.json"), "--html", str(html_path)]) == 0
    out = capsys.readouterr().out
    doc = json.loads((fleet_dir / "w.json").read_text())
    row = doc["entries"][0]
    assert row["warning"] == warning
    assert f"{row['verdict']} (warning)" in out and f"  tiago: warning: {warning}" in out
    assert "on serial (1 worker)" in out
    page = html_path.read_text()
    assert f"<td class='warn'>{warning}</td>" in page and f"<td>{row['verdict']} (warning)</td>" in page
    assert "<script" not in page and len(page) < 20_000  # a table, no plotly
    assert "on serial (1 worker)." in page and "{" not in page.split("<body>")[1]


def test_p95_interval_covers_the_true_percentile_and_says_when_it_cannot_bound_it():
    """Issue 23 #6: a p95 from 4-8 runs is noisy; its distribution-free interval (two one-sided 95 % bounds from
    order statistics) covers the true 95th percentile at least 90 % of the time (more: the order statistics are
    discrete), and has no upper bound below 59 runs."""
    from kinematics.study import p95_interval

    rng = np.random.default_rng(1)
    hits = []
    for _ in range(400):
        lo, hi = p95_interval(rng.uniform(size=120))  # the true p95 of U(0, 1) is 0.95
        hits.append(lo <= 0.95 <= hi)
    assert 0.88 <= np.mean(hits) < 1.0
    for n in (4, 8, 58):
        x = rng.uniform(size=n)
        lo, hi = p95_interval(x)
        assert hi is None and lo in x
    x = rng.uniform(size=59)
    assert p95_interval(x)[1] == x.max()  # 59 runs: the largest bounds it (1 - 0.95^59 > 0.95)


def test_the_study_page_maps_every_design_draws_the_mean_and_names_the_unreachable(serial_study):
    from app.study_report import curve_figure, map_figure, render_study

    doc = json.loads(json.dumps(serial_study.document))
    doc["map"]["unreachable_grid_points"] = 3  # as a volume partly out of reach gives
    designs = [s["design"] for s in doc["summary"]]
    fig = map_figure(doc, designs[1])
    assert [t.name for t in fig.data] == designs and [t.visible for t in fig.data] == [False, True]
    assert [b.label for b in fig.layout.updatemenus[0].buttons] == designs
    n = len(doc["map"]["points_mm"])
    assert fig.layout.annotations[0].text == (f"{n} of {n + 3} test-grid points scored; 3 unreachable with the tool "
                                              "facing the tracker (not drawn)")
    names = [t.name for t in curve_figure(doc).data]
    assert {"random: mean RMS", "optimal: mean RMS", "random: p95 3σ (90 % interval)"} <= set(names)
    assert curve_figure(doc).layout.legend.y > 1  # above the plot: the x title no longer under the legend
    for s in doc["summary"]:
        assert s["p95_interval_mm"][1] is None  # 2 runs: no upper bound
    page = render_study(doc)
    assert f"3 of {n + 3} test-grid points are unreachable with the tool facing the tracker and not scored." in page
    assert "unbounded" in page and "(no upper bound from fewer than 59 runs)" in page


def test_a_fleet_on_a_scheduler_without_workers_stops_naming_it(fleet_dir, capsys):
    """Issue 23 #1 for fleets: the manifest's entries wait on a scheduler with no worker; the fleet stops after
    --no-worker-timeout with the message, writes FLEET.json with what is done and exits 1."""
    from distributed import LocalCluster

    m = _manifest(fleet_dir, '[[entry]]\nrobot = "kr360-rail"\ndata = "b.csv"\nmax_steps = 1\n')
    out = fleet_dir / "none.json"
    with LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        addr = cluster.scheduler_address
        code = main(["fleet", str(m), "--scheduler", addr, "--no-worker-timeout", "1", "--out", str(out)])
    doc = json.loads(out.read_text())
    msg = (f"the dask scheduler at {addr} has had no worker for 1 s; 0 of 1 jobs came back (the rest are cancelled; "
           f"start workers with `dask worker {addr}`); 0 of 1 entries done")
    assert code == 1 and doc["stopped"] == msg and doc["entries"] == [] and doc["done"] == 0
    assert f"cockpit fleet: stopped: {msg} (kept in {out})" in capsys.readouterr().err
