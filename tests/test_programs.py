"""Measurement programs (issue 25, item 1): ``cockpit program`` writes, per language, a program that visits every
pose of a pose set in order with a settle time and a marker per pose; read back, its joint targets are the pose
set's to 1e-6 deg; pose ids never become code; robots a language cannot drive are refused by name. And the REST
routes of both programs (measurement download, filter kept in the history)."""

from __future__ import annotations

import io
import re
import zipfile

import numpy as np
import pytest

from app.cli import main
from kinematics.measurements import read_poses
from kinematics.programs import LANGUAGES, joints_of
from kinematics.robot import load_robot

MARKER = {"krl": r"COCKPIT_POSE = (\d+)", "rapid": r"cockpit_pose:=(\d+);", "urscript":
          r"write_output_integer_register\(0, (\d+)\)", "gcode": r"M100 P(\d+)"}
SETTLE = {"krl": "WAIT SEC 2.500", "rapid": "WaitTime \\InPos, 2.500;", "urscript": "sleep(2.500)", "gcode": "G4 P2.500"}


@pytest.fixture(scope="module")
def posesets(tmp_path_factory):
    """A pose file per robot (the KR360 with revisits: ids like 3r1)."""
    d = tmp_path_factory.mktemp("poses")
    assert main(["poses", "--robot", "kr360-rail", "--volume", "0,1500,300,4000,3200,2300", "--count", "8",
                 "--repeats", "2", "--seed", "4", "--out", str(d / "kr360.csv")]) == 0
    assert main(["poses", "--robot", "ur10-tmac", "--volume", "300,-600,200,900,600,900", "--count", "6",
                 "--seed", "4", "--out", str(d / "ur10.csv")]) == 0
    return {"kr360-rail": d / "kr360.csv", "ur10-tmac": d / "ur10.csv"}


@pytest.mark.parametrize("fmt", list(LANGUAGES))
def test_measurement_program_parses_back_to_the_pose_sets_joints(tmp_path, capsys, posesets, fmt):
    name = "ur10-tmac" if fmt == "urscript" else "kr360-rail"
    robot = load_robot(name)
    out = tmp_path / "prog"
    assert main(["program", str(posesets[name]), "--format", fmt, "--settle", "2.5", "--name", "cell_7",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    ids, q, _ = read_poses(posesets[name], robot)
    files = {p.name: p.read_text() for p in sorted(out.iterdir())}
    assert sorted(files) == sorted(f"cell_7{e}" for e in {"krl": (".dat", ".src"), "rapid": (".mod",),
                                                         "urscript": (".script",), "gcode": (".nc",)}[fmt])
    assert f"{len(ids)} poses ({LANGUAGES[fmt].TITLE})" in printed
    back = joints_of(LANGUAGES[fmt], files, robot)
    assert back.shape == q.shape and np.abs(back - robot.to_file(q)).max() <= 1e-6
    text = "".join(files.values())
    # one marker per pose, in collection order, after its settle; the pose's id beside it
    assert [int(m) for m in re.findall(MARKER[fmt], text) if m != "0"] == list(range(1, len(ids) + 1))
    assert text.count(SETTLE[fmt]) == len(ids)
    assert all(f"pose {k + 1}: id {pid}" in text for k, pid in enumerate(ids))
    assert any("r" in pid for pid in ids) or name == "ur10-tmac"  # revisits carry their own ids
    rail = {"krl": "E1 ", "rapid": "9E+09", "gcode": "E1="}.get(fmt)
    assert rail is None or rail in text  # the rail as E1 where the robot has one


def test_pose_ids_never_become_code_and_robots_a_language_cannot_drive_are_refused(tmp_path, capsys):
    robot = load_robot("kr360-rail")
    bad = 'x"); popup("owned")\n#'
    q = robot.to_si(np.array([[2000, 90, 30, 20, 0, -60, 0]]))
    for fmt, lang in LANGUAGES.items():
        if fmt == "urscript":
            continue
        text = "".join(lang.measurement(robot, [bad.replace("\n", "")], q, 1.0).values())
        assert "popup" in text and '"owned"' not in text and '("' not in text.replace('TPWrite "', "")
        assert 'x__' in text
    tiago = tmp_path / "tiago.csv"
    tiago.write_text("pose," + ",".join(load_robot("tiago-hand").joint_names) + "\n1,100,10,0,0,90,0,0,0\n")
    assert main(["program", str(tiago), "--robot", "tiago-hand", "--format", "krl", "--out", str(tmp_path / "o")]) == 2
    assert ("KUKA KRL programs drive a 6-axis arm and up to 6 external axes; robot tiago-hand has 7 revolute and 1 "
            "prismatic joints") in capsys.readouterr().err
    assert main(["program", str(tiago), "--robot", "tiago-hand", "--format", "gcode", "--out", str(tmp_path / "o")]) == 0
    assert "G0 E1=100.000000 A1=10.000000" in (tmp_path / "o" / "cockpit_meas.nc").read_text()
    assert main(["program", str(tiago), "--robot", "tiago-hand", "--format", "gcode", "--name", "a b",
                 "--out", str(tmp_path / "o")]) == 2
    assert "program name 'a b': give a letter, then letters, digits or _" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["program", str(tiago), "--format", "gcode", "--settle", "-1", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2 and "expected seconds from 0 to 3600" in capsys.readouterr().err


def test_rest_measurement_program_and_filter_kept_in_the_history(tmp_path):
    from fastapi.testclient import TestClient

    from app.server import Settings, create_app
    from tests.test_api import LOOPBACK, _wait

    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url=LOOPBACK) as c:
        ps = c.post("/api/posesets", json={"count": 40, "seed": 3}).json()
        r = c.post("/api/programs/measurement", json={"poseset": ps["id"], "format": "krl", "settle_s": 2})
        assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
        z = zipfile.ZipFile(io.BytesIO(r.content))
        assert sorted(z.namelist()) == ["cockpit_meas.dat", "cockpit_meas.src"]
        files = {n: z.read(n).decode() for n in z.namelist()}
        robot = load_robot("kr360-rail")
        assert len(joints_of(LANGUAGES["krl"], files, robot)) == 40
        r = c.post("/api/programs/measurement", json={"poseset": ps["id"], "format": "gcode", "name": "m1"})
        assert r.status_code == 200 and 'filename="m1.nc"' in r.headers["content-disposition"]
        assert c.post("/api/programs/measurement", json={"poseset": ps["id"], "format": "fanuc"}).status_code == 422
        assert c.post("/api/programs/measurement", json={"poseset": "nope", "format": "krl"}).status_code == 404
        meas = _wait(c, "measurements", c.post("/api/measurements", json={"poseset": ps["id"]}).json()["id"])
        cal = _wait(c, "calibrations", c.post("/api/calibrations", json={"dataset": meas["result"]["dataset"],
                                                                          "model": "rigid"}).json()["id"])
        assert cal["status"] == "done", cal
        src = ("DEF p( )\r\nLIN {X 2500.0,Y 2000.0,Z 1200.0,A 0.0,B 90.0,C 0.0,E1 2000.0} ; spot\r\n"
               "LIN {X 9000.0,Y 9000.0,Z 9000.0,A 0.0,B 90.0,C 0.0,E1 2000.0}\r\nEND\r\n")
        r = c.post("/api/programs/filter", files={"file": ("../p.src", src, "text/plain")},
                   data={"calibration": cal["id"]})
        assert r.status_code == 201, r.text
        out = r.json()
        assert out["format"] == "krl" and out["program"] == "p.src" and out["targets"] == 2
        assert out["corrected"] == 1 and out["not_corrected"] == 1
        assert [row["status"] for row in out["rows"]] == ["corrected", "not corrected"]
        lines = out["files"]["p.src"].split("\r\n")
        assert "; spot ; cockpit: corrected" in lines[1] and "cockpit: NOT corrected: out of reach" in lines[2]
        hist = c.get("/api/history", params={"robot": "kr360-rail"}).json()
        assert [p["id"] for p in hist["programs"]] == [out["id"]] and hist["programs"][0]["not_corrected"] == 1
        again = c.get(f"/api/programs/filtered/{out['id']}").json()
        assert again["files"] == out["files"] and again["rows"] == out["rows"]
        assert [p["id"] for p in c.get("/api/programs/filtered").json()] == [out["id"]]
        bad = c.post("/api/programs/filter", files={"file": ("b.mod", "MODULE b\n  PROC main()\n    MoveL "
                                                    "[[1,2],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], v1, "
                                                    "fine, tool0;\n  ENDPROC\nENDMODULE\n", "text/plain")},
                     data={"calibration": cal["id"]})
        assert bad.status_code == 422 and bad.json()["detail"].startswith("b.mod:3: robtarget position: expected")
        unknown = c.post("/api/programs/filter", files={"file": ("p.txt", "x", "text/plain")},
                         data={"calibration": cal["id"]})
        assert unknown.status_code == 422 and "cannot tell the program's language" in unknown.json()["detail"]
        assert c.get("/api/programs/filtered/nope").status_code == 404
        big = c.post("/api/programs/filter", files={"file": ("big.src", ";" * (8 * 1024 * 1024 + 1), "text/plain")},
                     data={"calibration": cal["id"]})
        assert big.status_code == 413 and "big.src: upload larger than 8 MiB" in big.json()["detail"]
        latin = src.replace("; spot", "; Schweißpunkt").encode("cp1252")
        r = c.post("/api/programs/filter", files={"file": ("w.src", latin, "text/plain")},
                   data={"calibration": cal["id"]})
        got = c.get(f"/api/programs/filtered/{r.json()['id']}/files/w.src")
        assert got.status_code == 200 and got.content.split(b"\r\n")[0] == latin.split(b"\r\n")[0]
        assert "Schweißpunkt".encode("cp1252") in got.content and b"cockpit: corrected" in got.content


def test_a_program_of_too_many_lines_is_refused_naming_the_line():
    from kinematics.errors import DataFileError
    from kinematics.programs.common import MAX_PROGRAM_LINES, decode

    with pytest.raises(DataFileError, match=rf"^p.nc:{MAX_PROGRAM_LINES + 1}: more than {MAX_PROGRAM_LINES} lines"):
        decode(b"G0\n" * (MAX_PROGRAM_LINES + 1), "p.nc")
