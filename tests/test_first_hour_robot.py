"""A file for another robot (issue 22 #9): its header comment names the robot (``# simulated by cockpit simulate:
robot ur10-tmac, …``). Without --robot the CLI reads it as that robot's (it assumed the KR360 for any file and
listed the joint columns the KR360 lacks); with another --robot, and on upload to another robot, it is refused
naming both robots, the file and the line."""

from __future__ import annotations

import io

import pytest
from fastapi.testclient import TestClient

from app.cli import main
from app.server import Settings, create_app


@pytest.fixture(scope="module")
def ur10_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("ur10")
    path = d / "ur10.csv"
    assert main(["simulate", "--robot", "ur10-tmac", "--poses", "40", "--seed", "2", "--effects", "rigid",
                 "--out", str(path)]) == 0
    assert "robot ur10-tmac" in path.read_text().splitlines()[0]
    return path


def test_calibrate_without_robot_reads_the_files_robot(ur10_file, tmp_path, capsys):
    out = tmp_path / "params.json"
    assert main(["calibrate", str(ur10_file), "--model", "rigid", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "robot ur10-tmac (named in the file's header, line 1" in err
    assert '"robot": "ur10-tmac"' in out.read_text()


def test_another_robot_is_refused_by_name(ur10_file, tmp_path, capsys):
    rc = main(["calibrate", str(ur10_file), "--robot", "kr360-rail", "--model", "rigid",
               "--out", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"{ur10_file}:1: the file is for robot ur10-tmac" in err and "not kr360-rail" in err
    assert "missing" not in err and "Traceback" not in err
    assert not (tmp_path / "p.json").exists()


def test_a_file_without_a_robot_in_its_header_keeps_the_default(tmp_path, capsys):
    f = tmp_path / "poses.csv"
    assert main(["poses", "--volume", "0,1500,300,4000,3200,2300", "--count", "5", "--seed", "1",
                 "--out", str(f)]) == 0
    # issue 22 #13: --count 5 with the default 3 repeated configurations gives 11 poses, and says so
    assert f"{f}: 11 poses in all: 5 (random, --count) + 6 revisits of 3 configurations" in capsys.readouterr().out
    assert main(["simulate", "--poses", str(f), "--out", str(tmp_path / "m.csv")]) == 0  # cockpit poses: kr360-rail
    assert "named in the file's header" not in capsys.readouterr().err  # the default robot: nothing to say
    bare = tmp_path / "bare.csv"
    bare.write_text("\n".join(ln for ln in (tmp_path / "m.csv").read_text().splitlines() if not ln.startswith("#")))
    assert main(["predict", str(bare), "--out", str(tmp_path / "pred.csv")]) == 0


def test_upload_to_another_robot_names_the_files_robot(ur10_file, tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url="http://127.0.0.1:8000") as c:
        text = ur10_file.read_bytes()
        r = c.post("/api/datasets", files={"file": ("ur10.csv", io.BytesIO(text))}, data={"robot": "kr360-rail"})
        assert r.status_code == 422
        assert r.json()["detail"].startswith("ur10.csv:1: the file is for robot ur10-tmac")
        assert "not kr360-rail" in r.json()["detail"]
        r = c.post("/api/datasets", files={"file": ("ur10.csv", io.BytesIO(text))})  # no robot: the file's
        assert r.status_code == 201, r.text
        assert c.get(f"/api/datasets/{r.json()['id']}").json()["robot"] == "ur10-tmac"


def test_only_a_header_naming_the_robot_counts():
    from kinematics.measurements import file_robot

    assert file_robot("a.csv", text="# cockpit poses: robot kr360-rail, volume 0\npose,e1\n")[:2] == ("kr360-rail", 1)
    assert file_robot("a.csv", text="# robot: tiago-hand\npose,e1\n")[:2] == ("tiago-hand", 1)
    assert file_robot("a.csv", text="# robot warm after 1 h, robot ur10 nearby\npose,e1\n") is None
    assert file_robot("a.csv", text="pose,e1\n# simulated by cockpit simulate: robot ur10-tmac\n") is None  # below
