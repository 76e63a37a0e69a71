"""PARAMS.json of a robot loaded from a cell file is self-contained (issue 22 #11): it keeps the cell file's and
the URDF's text and SHA-256, so ``cockpit export`` and ``cockpit compensate`` need no ``--robot`` (they failed
with "unknown robot 'my-kr360'"); a ``--robot`` whose URDF or cell differs from the calibrated one is refused
naming the file; the server's calibrations of an added robot carry the same."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from test_api import _wait  # tests/ is on sys.path (rootdir conftest)

from app.cli import main
from app.server import Settings, create_app
from kinematics.robot import ROBOTS_DIR


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    d = tmp_path_factory.mktemp("cell")
    (d / "kr360_rail.urdf").write_text((ROBOTS_DIR / "kr360_rail.urdf").read_text())
    cell = d / "mine.toml"
    cell.write_text((ROBOTS_DIR / "kr360-rail.toml").read_text().replace('name = "kr360-rail"', 'name = "my-kr360"'))
    meas, params = d / "meas.csv", d / "params.json"
    assert main(["simulate", "--robot", str(cell), "--poses", "40", "--seed", "1", "--effects", "rigid",
                 "--out", str(meas)]) == 0
    assert main(["calibrate", str(meas), "--robot", str(cell), "--model", "rigid", "--out", str(params)]) == 0
    return d, cell, params


def test_params_carry_the_cell_and_the_urdf(calibrated):
    d, cell, params = calibrated
    doc = json.loads(params.read_text())
    assert doc["robot"] == "my-kr360"
    assert doc["cell"]["file"] == "mine.toml" and doc["cell"]["text"] == cell.read_text()
    assert doc["cell"]["urdf"] == "kr360_rail.urdf" and doc["cell"]["urdf_text"] == (d / "kr360_rail.urdf").read_text()
    assert len(doc["cell"]["sha256"]) == 64 and len(doc["cell"]["urdf_sha256"]) == 64


def test_export_needs_no_robot(calibrated, tmp_path, capsys):
    _, _, params = calibrated
    out = tmp_path / "cal.urdf"
    assert main(["export", "--params", str(params), "--urdf", str(out)]) == 0, capsys.readouterr().err
    assert out.read_text().lstrip().startswith("<")


def test_compensate_needs_no_robot(calibrated, tmp_path, capsys):
    _, _, params = calibrated
    targets = tmp_path / "targets.csv"
    targets.write_text("pose,x,y,z,rx,ry,rz\nt1,2500,2200,1200,0,90,0\n")
    rc = main(["compensate", str(targets), "--params", str(params), "--frame", "world", "--out", str(tmp_path / "j.csv")])
    err = capsys.readouterr().err
    assert "unknown robot" not in err and rc == 0, err


def test_a_changed_urdf_or_cell_is_refused_by_name(calibrated, tmp_path, capsys):
    d, cell, params = calibrated
    other = tmp_path / "changed"
    other.mkdir()
    urdf = (d / "kr360_rail.urdf").read_text()
    (other / "kr360_rail.urdf").write_text(urdf.replace("0.", "0.0", 1) + "\n<!-- edited -->\n")
    (other / "mine.toml").write_text(cell.read_text())
    rc = main(["export", "--params", str(params), "--robot", str(other / "mine.toml"), "--urdf", str(tmp_path / "x.urdf")])
    err = capsys.readouterr().err
    assert rc == 2 and "the URDF 'kr360_rail.urdf' (sha256" in err and "leave --robot out" in err, err
    (other / "kr360_rail.urdf").write_text(urdf)
    (other / "mine.toml").write_text(cell.read_text().replace("position_mm = [2000.0, 5500.0, 1000.0]",
                                                              "position_mm = [2100.0, 5500.0, 1000.0]"))
    rc = main(["export", "--params", str(params), "--robot", str(other / "mine.toml"), "--urdf", str(tmp_path / "x.urdf")])
    err = capsys.readouterr().err
    assert rc == 2 and f"the cell file {other / 'mine.toml'} (sha256" in err, err
    assert not (tmp_path / "x.urdf").exists()


def test_server_calibrations_of_an_added_robot_carry_the_cell(tmp_path):
    urdf = (ROBOTS_DIR / "kr360_rail.urdf").read_bytes()
    cell = (ROBOTS_DIR / "kr360-rail.toml").read_text().replace('name = "kr360-rail"', 'name = "my-kr360"')
    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url="http://127.0.0.1:8000") as c:
        assert c.post("/api/robots", files={"cell": ("mine.toml", cell.encode()),
                                            "urdf": ("kr360_rail.urdf", urdf)}).status_code == 201
        ps = c.post("/api/posesets", json={"robot": "my-kr360", "count": 30, "seed": 2}).json()
        job = c.post("/api/measurements", json={"poseset": ps["id"]}).json()
        ds = _wait(c, "measurements", job["id"])["result"]["dataset"]
        cal = c.post("/api/calibrations", json={"dataset": ds, "robot": "my-kr360", "model": "rigid"}).json()
        assert _wait(c, "calibrations", cal["id"])["status"] == "done"
        doc = c.get(f"/api/calibrations/{cal['id']}/params").json()
    assert doc["cell"]["text"] == cell and doc["cell"]["urdf_text"] == urdf.decode()
    p = tmp_path / "server_params.json"
    p.write_text(json.dumps(doc))
    assert main(["export", "--params", str(p), "--urdf", str(tmp_path / "s.urdf")]) == 0

