"""Issue 21 items 2 and 5 on the REST side: a compensation's σ per row and its colour bands, "X % outside the
calibration's envelope — measure N more poses there", and ``POST /api/posesets/cover`` making that pose set."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from test_api import LOOPBACK, _wait
from test_compensation_file import _target_text, _world_targets

from app.server import Settings, create_app
from kinematics.envelope import Envelope, envelope_of, tcp_pose_world
from kinematics.measurements import dataset_from_arrays, read_poses

SMALL = [1500, 1800, 700, 2600, 2600, 1500]
"""The calibration's volume [mm]: a corner of the default one."""


def program_text(robot) -> str:
    """Ten world-frame targets: six in the calibration's volume, four far from it (another part of the cell)."""
    inside = _world_targets(robot, 6, [1.7, 2.0, 0.9, 2.4, 2.4, 1.3], 4)
    far = _world_targets(robot, 4, [0.2, 1.6, 1.5, 1.0, 3.0, 2.2], 5)
    return _target_text(np.concatenate([inside, far]))


@pytest.fixture(scope="module")
def cell(tmp_path_factory, kr360):
    """A server with a rigid calibration of 30 poses in ``SMALL`` and the compensation of ``program_text``."""
    with TestClient(create_app(Settings(data_dir=tmp_path_factory.mktemp("cover"), headless=True)),
                    base_url=LOOPBACK) as c:
        ps = c.post("/api/posesets", json={"count": 30, "seed": 3, "volume": SMALL}).json()
        meas = _wait(c, "measurements", c.post("/api/measurements", json={"poseset": ps["id"]}).json()["id"])
        cal = _wait(c, "calibrations", c.post("/api/calibrations", json={"dataset": meas["result"]["dataset"],
                                                                          "model": "rigid"}).json()["id"])
        assert cal["status"] == "done", cal
        r = c.post("/api/compensations", files={"file": ("prog.csv", program_text(kr360), "text/csv")},
                   data={"calibration": cal["id"], "frame": "world"})
        assert r.status_code == 200, r.text
        yield c, cal, r.json()


def test_compensation_rows_carry_the_csv_sigma_and_the_offer(cell):
    _, cal, out = cell
    table = [ln.split(",") for ln in out["csv"].splitlines() if not ln.startswith("#")]
    at = table[0].index("sigma_mm")
    assert [row["sigma_mm"] for row in out["rows"]] == [float(t[at]) if t[at] else None for t in table[1:]]
    assert all(s > 0 for s in (row["sigma_mm"] for row in out["rows"]) if s is not None)
    # the bands: 1.5x and 3x the median σ of the TCP over the calibration's own poses: the targets inside its
    # envelope have about that σ (green), the far ones more
    lo, hi = out["sigma_bands_mm"]
    assert hi == pytest.approx(2 * lo, rel=1e-5)
    inside = [row["sigma_mm"] for row in out["rows"] if row["sigma_mm"] is not None and not row["outside"]]
    far = [row["sigma_mm"] for row in out["rows"] if row["sigma_mm"] is not None and "tcp_volume" in row["outside"]]
    assert inside and far and max(inside) <= lo and 0.8 < np.median(inside) / (lo / 1.5) < 1.25
    assert max(far) > lo  # beyond the calibration's volume: not green
    n_out = sum(bool(row["outside"]) for row in out["rows"])
    assert 0 < n_out < out["targets"] and out["outside"] == n_out
    assert out["outside_share"] == pytest.approx(n_out / out["targets"])
    assert out["cover_poses"] == 22  # rigid kr360: 64 parameters, 3 targets a pose -> ceil(64 / 3)


def test_cover_makes_a_pose_set_whose_envelope_covers_the_outside_targets(cell, kr360):
    c, cal, out = cell
    joints = [row["joints"] for row in out["rows"] if row["joints"]]
    r = c.post("/api/posesets/cover", json={"calibration": cal["id"], "joints": joints})
    assert r.status_code == 201, r.text
    ps = r.json()
    assert ps["method"] == "cover" and ps["count"] == out["cover_poses"] == len(ps["poses"])
    assert ps["calibration"] == cal["id"] and ps["targets"] == len(joints)
    q = kr360.to_si(np.array([[j[n] for n in kr360.joint_names] for j in joints]))
    env = Envelope.from_json(cal["result"]["report"]["envelope"])
    outside = np.array([bool(f) for f in env.outside(kr360, q, None, *tcp_pose_world(kr360, q), context=())])
    assert ps["outside"] == int(outside.sum()) > 0
    # the stored pose set's own envelope covers every outside target: joints, TCP volume and tool axis
    stored = c.get(f"/api/posesets/{ps['id']}").json()
    ids, q_new, _ = read_poses("cover", kr360, text=stored["csv"])
    n = len(ids)
    new = envelope_of(kr360, dataset_from_arrays(kr360, ids, q_new, np.arange(n), np.zeros(n, dtype=int),
                                                 np.zeros((n, 3))))
    q_out = q[outside]
    assert new.outside(kr360, q_out, None, *tcp_pose_world(kr360, q_out), context=()) == [[]] * len(q_out)
    assert ps["left_outside"] == 0.0
    assert any(p["id"] == ps["id"] for p in c.get("/api/posesets").json())


def test_cover_bad_input(cell):
    c, cal, out = cell
    inside = [row["joints"] for row in out["rows"] if row["joints"] and not row["outside"]]
    r = c.post("/api/posesets/cover", json={"calibration": cal["id"], "joints": inside})
    assert r.status_code == 422
    assert r.json()["detail"] == (f"none of the {len(inside)} targets lies outside calibration {cal['id']}'s envelope "
                                  "(joints, TCP volume, tool axis): no poses to add there")
    r = c.post("/api/posesets/cover", json={"calibration": "0123456789ab", "joints": inside})
    assert r.status_code == 404 and r.json()["detail"] == "no calibration '0123456789ab'"
    r = c.post("/api/posesets/cover", json={"calibration": cal["id"], "joints": [{"e1": 1000.0}]})
    assert r.status_code == 422
    assert r.json()["detail"] == "joints[0]: no value for q1, q2, q3, q4, q5, q6 (every joint of kr360-rail, deg / mm)"
    bad = dict(inside[0], q2=500.0)
    r = c.post("/api/posesets/cover", json={"calibration": cal["id"], "joints": [bad]})
    assert r.status_code == 422 and r.json()["detail"].startswith("joints: q2 = 500 deg is outside its limits")


def test_the_scene_colours_the_compensated_targets_by_sigma(tmp_path, kr360):
    """The 3D scene draws every reached target's TCP green, amber or red by its σ against the bands."""
    from test_scene import _free_port

    with TestClient(create_app(Settings(data_dir=tmp_path, viser_port=_free_port())), base_url=LOOPBACK) as c:
        ps = c.post("/api/posesets", json={"count": 30, "seed": 3, "volume": SMALL}).json()
        meas = _wait(c, "measurements", c.post("/api/measurements", json={"poseset": ps["id"]}).json()["id"])
        cal = _wait(c, "calibrations", c.post("/api/calibrations", json={"dataset": meas["result"]["dataset"],
                                                                          "model": "rigid"}).json()["id"])
        out = c.post("/api/compensations", files={"file": ("prog.csv", program_text(kr360), "text/csv")},
                     data={"calibration": cal["id"], "frame": "world"}).json()
        shown = c.get("/api/scene/state").json()["sigma"]
        lo, hi = out["sigma_bands_mm"]
        s = np.array([row["sigma_mm"] for row in out["rows"] if row["joints"]])
        assert shown == {"bands_mm": [lo, hi], "counts": [int(np.sum(s <= lo)), int(np.sum((s > lo) & (s <= hi))),
                                                          int(np.sum(s > hi))]}
