"""Robot programs filtered through a calibration (issue 25, item 3): the golden programs of tests/data/programs/ —
one hand-written program per language — filtered with a known calibration give the targets ``cockpit compensate``
gives on the same poses (to 1 µm), put the real robot on the original targets and leave every other byte as it
was; bad input names file and line; targets not reached or outside the envelope are never written silently."""

from __future__ import annotations

import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from kinematics.compensate import compensated_ik
from kinematics.model import FlexibleModel
from kinematics.params_io import save_params
from kinematics.programs import LANGUAGES, filter_program, joints_of
from kinematics.programs.common import NUMBER
from kinematics.robot import load_robot
from kinematics.simulate import draw_truth, effects_for
from kinematics.tcps import find_tcp
from kinematics.transforms import inv_T, make_T, rot_to_wxyz, rotation_angle

DATA = Path(__file__).parent / "data" / "programs"
CASES = [  # program (+ the .dat beside it), format, robot, the cell's TCP the program's tool is
    (("kr360.src", "kr360.dat"), "krl", "kr360-rail", "TCP2"),
    (("kr360.mod",), "rapid", "kr360-rail", "TCP"),
    (("ur10.script",), "urscript", "ur10-tmac", "TCP"),
    (("kr360.nc",), "gcode", "kr360-rail", "TCP"),
]
COMMENT = re.compile(r" (?:; |! |# |\()cockpit: [^\r\n]*")


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """PARAMS.json of a known calibration (rigid errors of realistic size) per robot, and its model."""
    d = tmp_path_factory.mktemp("cal")
    out = {}
    for name in ("kr360-rail", "ur10-tmac"):
        robot = load_robot(name)
        model = draw_truth(robot, effects_for(robot, "rigid"), np.random.default_rng(11))
        save_params(model, d / f"{name}.json")
        out[name] = (d / f"{name}.json", model)
    return out


def _files(names: tuple[str, ...]) -> dict[str, str]:
    return {n: (DATA / n).read_bytes().decode("latin-1") for n in names}


def _cartesian(lang, files, robot):
    """The program's Cartesian targets, each once (a declared point used twice is one target), in order."""
    seen, out = set(), []
    for t in lang.targets(files, robot):
        if t.T is not None and (t.file, t.start) not in seen:
            seen.add((t.file, t.start))
            out.append(t)
    return out


def _compensate_reference(tmp_path, lang, files, robot, tcp, params):
    """``T_cmd`` per target from ``cockpit compensate`` (world frame, the program's tool as the named TCP, seeded
    with the program's joint move and its rail) and nominal forward kinematics, in the program's frame."""
    targets = _cartesian(lang, files, robot)
    home = joints_of(lang, files, robot)[0]
    root = robot.T_world_base if lang.ROOT == "base" else np.eye(4)
    rows = []
    for k, t in enumerate(targets):
        T = root @ (np.eye(4) if t.base is None else t.base) @ t.T
        q = home.copy()
        if "E1" in t.q:
            q[0] = t.q["E1"]
        qw = rot_to_wxyz(T[:3, :3])
        rows.append(",".join([f"T{k}", *(f"{v * 1000:.9f}" for v in T[:3, 3]), *(f"{v:.12f}" for v in qw),
                              *(f"{v:.9f}" for v in q)]))
    (tmp_path / "targets.csv").write_text("pose,x,y,z,qw,qx,qy,qz," + ",".join(robot.joint_names) + "\n"
                                          + "\n".join(rows) + "\n")
    assert main(["compensate", str(tmp_path / "targets.csv"), "--params", str(params), "--frame", "world",
                 "--tcp", tcp, "--out", str(tmp_path / "joints.csv")]) == 0
    lines = [ln.split(",") for ln in (tmp_path / "joints.csv").read_text().splitlines() if not ln.startswith("#")]
    q = robot.to_si(np.array([[float(v) for v in row[1:1 + robot.dof]] for row in lines[1:]]))
    nominal = FlexibleModel(replace(robot, T_flange_tcp=find_tcp(robot, tcp).T_flange_tcp), [])
    pred = nominal.predict(q, frame="world")
    T_cmd = make_T(pred.R_tcp, pred.points[:, -1])
    frames = np.stack([root @ (np.eye(4) if t.base is None else t.base) for t in targets])
    return targets, inv_T(frames) @ T_cmd, q


def _skeleton(line: str) -> str:
    return re.sub(NUMBER, "#", COMMENT.sub("", line))


@pytest.mark.parametrize(("names", "fmt", "robot_name", "tcp"), CASES, ids=[c[1] for c in CASES])
def test_golden_program_filtered_equals_compensate_and_keeps_every_other_byte(
        tmp_path, capsys, calibrated, names, fmt, robot_name, tcp):
    robot = load_robot(robot_name)
    params, truth = calibrated[robot_name]
    lang = LANGUAGES[fmt]
    for n in names:
        shutil.copy(DATA / n, tmp_path / n)
    out = tmp_path / "out" / names[0]
    assert main(["filter", str(tmp_path / names[0]), "--params", str(params), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    before = {n: (tmp_path / n).read_bytes().decode("latin-1") for n in names}
    after = {n: (out.parent / n).read_bytes().decode("latin-1") for n in names}
    targets, T_ref, q_ref = _compensate_reference(tmp_path, lang, before, robot, tcp, params)
    got = _cartesian(lang, after, robot)
    assert len(got) == len(targets) >= 4 and f"{len(targets)} corrected" in printed
    T_got = np.stack([t.T for t in got])
    # the filtered targets are compensate's, to 1 µm and 1 µrad
    assert np.abs(T_got[:, :3, 3] - T_ref[:, :3, 3]).max() < 1e-6
    assert rotation_angle(T_got[:, :3, :3] @ np.swapaxes(T_ref[:, :3, :3], 1, 2)).max() < 1e-6
    # and they matter: the calibration moves every target by a millimetre or more
    T_old = np.stack([t.T for t in targets])
    assert (np.linalg.norm(T_got[:, :3, 3] - T_old[:, :3, 3], axis=1) > 1e-3).all()
    # every byte but the corrected numbers and the comments is as it was, line endings too
    commented = 0
    for n in names:
        a, b = before[n].splitlines(keepends=True), after[n].splitlines(keepends=True)
        assert len(a) == len(b)
        for la, lb in zip(a, b, strict=True):
            if la == lb:
                continue
            commented += bool(COMMENT.search(lb))  # (a robtarget over two lines: the comment on its last)
            assert lb.endswith(la[len(la.rstrip("\r\n")):]) and not COMMENT.search(la)
            assert _skeleton(lb).startswith(_skeleton(la).rstrip("\r\n")) and (
                fmt == "gcode" or _skeleton(lb) == _skeleton(la))
    assert commented == len({(t.file, t.line) for t in targets}) and "NOT corrected" not in "".join(after.values())


@pytest.mark.parametrize(("names", "fmt", "robot_name", "tcp"), CASES, ids=[c[1] for c in CASES])
def test_the_real_robot_lands_on_the_original_targets(calibrated, names, fmt, robot_name, tcp):
    """The filtered targets commanded to the nominal controller (its IK) put the calibrated robot's TCP on the
    targets as written, to 1 µm."""
    robot = load_robot(robot_name)
    _, truth = calibrated[robot_name]
    lang = LANGUAGES[fmt]
    files = _files(names)
    res = filter_program(lang, files, truth)
    assert not res.not_corrected and not res.outside
    old, new = _cartesian(lang, files, robot), _cartesian(lang, res.files, robot)
    T_tool = find_tcp(robot, tcp).T_flange_tcp
    root = robot.T_world_base if lang.ROOT == "base" else np.eye(4)
    frame = np.stack([root @ (np.eye(4) if t.base is None else t.base) for t in old])
    seed = np.tile(joints_of(lang, files, robot)[0], (len(old), 1))
    for k, t in enumerate(old):
        seed[k, 0] = t.q.get("E1", seed[k, 0])
    seed = robot.to_si(seed)
    nominal = FlexibleModel(replace(robot, T_flange_tcp=T_tool), [])
    hold = [j.name for j in robot.joints if j.kind == "prismatic"]
    cmd = compensated_ik(nominal, frame @ np.stack([t.T for t in new]), seed, hold)  # the controller's IK
    real = FlexibleModel(replace(robot, T_flange_tcp=T_tool), truth.effects)
    real.registry.values[:] = truth.registry.values
    p = real.predict(cmd.q, frame="world").points[:, -1]
    assert np.linalg.norm(p - (frame @ np.stack([t.T for t in old]))[:, :3, 3], axis=1).max() < 1e-6


@pytest.mark.parametrize(("names", "fmt", "robot_name", "tcp"), CASES, ids=[c[1] for c in CASES])
def test_a_nominal_calibration_changes_nothing(names, fmt, robot_name, tcp):
    files = _files(names)
    res = filter_program(LANGUAGES[fmt], files, FlexibleModel(load_robot(robot_name), []))
    assert res.files == files and {r["status"] for r in res.rows} == {"unchanged"}


BAD = [
    ("bad.src", "DEF bad( )\nPTP {A1 0,A2 -90,A3 90,A4 0,A5 0,A6 0,E1 2000}\nLIN {X 2000.0,Y abc,Z 1500,A 0,B 90,C 0}\n"
                "END\n", "bad.src:3: ", "'abc' is not a number"),
    ("bad.src", "DEF bad( )\nLIN {X 2000.0,Y 2500.0,Z 1500.0}\nEND\n", "bad.src:2: ", "the position lacks A, B, C"),
    ("bad.mod", "MODULE bad\n  PROC main()\n    MoveL [[2000,2500,1500],[1,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], "
                "v100, fine, tool0;\n  ENDPROC\nENDMODULE\n", "bad.mod:3: ", "expected [4 numbers]"),
    ("bad.script", "def bad():\n  movel(p[0.5, 0.2, 0.4, 0, 3.14], a=1)\nend\n", "bad.script:2: ",
     "expected 6 numbers, found 5"),
    ("bad.nc", "G90 G21\nG91\nG1 X2000 Y2500 Z1500 A0 B90 C0\n", "bad.nc:2: ", "G91: incremental programs"),
    ("bad.nc", "G90\nG1 X2000 Y2500 Z1500\n", "bad.nc:2: ", "A, B, C not given on this line or before"),
]


@pytest.mark.parametrize(("name", "text", "where", "what"), BAD, ids=[b[3][:20] for b in BAD])
def test_a_malformed_target_is_named_by_file_and_line(tmp_path, capsys, calibrated, name, text, where, what):
    (tmp_path / name).write_text(text)
    out = tmp_path / "out" / name
    assert main(["filter", str(tmp_path / name), "--params", str(calibrated["kr360-rail"][0]), "--out",
                 str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / name}:{where.split(':')[1]}: " in err and what in err and "Traceback" not in err
    assert not out.exists()


def test_the_program_itself_is_never_overwritten(tmp_path, capsys, calibrated):
    shutil.copy(DATA / "kr360.nc", tmp_path / "p.nc")
    before = (tmp_path / "p.nc").read_bytes()
    assert main(["filter", str(tmp_path / "p.nc"), "--params", str(calibrated["kr360-rail"][0]), "--out",
                 str(tmp_path / "." / "p.nc")]) == 2
    assert "that is the program itself" in capsys.readouterr().err and (tmp_path / "p.nc").read_bytes() == before


def test_unknown_format_and_missing_file(tmp_path, capsys, calibrated):
    (tmp_path / "p.txt").write_text("PTP HOME\n")
    params = str(calibrated["kr360-rail"][0])
    assert main(["filter", str(tmp_path / "p.txt"), "--params", params, "--out", str(tmp_path / "o.txt")]) == 2
    assert "cannot tell the program's language from '.txt': give --format (krl, rapid, urscript, gcode)" in \
        capsys.readouterr().err
    assert main(["filter", str(tmp_path / "none.src"), "--params", params, "--out", str(tmp_path / "o.src")]) == 2
    assert "none.src: no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["filter", str(tmp_path / "p.txt"), "--format", "fanuc", "--params", params, "--out", "o"])
    assert exc.value.code == 2 and "invalid choice: 'fanuc'" in capsys.readouterr().err


def test_unreached_and_undeclared_base_are_left_as_written_with_a_comment_and_exit_1(tmp_path, capsys, calibrated):
    src = ("DEF far( )\r\n"
           "LIN {X 9000.0,Y 9000.0,Z 9000.0,A 0.0,B 90.0,C 0.0,E1 2000.0} ; beyond the arm\r\n"
           "BAS(#BASE,3)\r\n"
           "LIN {X 2500.0,Y 2500.0,Z 1200.0,A 0.0,B 90.0,C 0.0,E1 2000.0}\r\n"
           "END\r\n")
    (tmp_path / "far.src").write_bytes(src.encode())
    out = tmp_path / "out" / "far.src"
    assert main(["filter", str(tmp_path / "far.src"), "--params", str(calibrated["kr360-rail"][0]), "--out",
                 str(out)]) == 1
    printed = capsys.readouterr().out
    assert f"{tmp_path / 'far.src'}:2: not corrected: out of reach by" in printed
    assert f"{tmp_path / 'far.src'}:4: not corrected: base 3 (BASE_DATA[3]) lives in the controller" in printed
    lines = out.read_bytes().decode().split("\r\n")
    assert lines[1].startswith(src.split("\r\n")[1] + " ; cockpit: NOT corrected: out of reach by")
    assert lines[3].startswith(src.split("\r\n")[3] + " ; cockpit: NOT corrected: base 3")
    assert [ln for k, ln in enumerate(lines) if k not in (1, 3)] == [
        ln for k, ln in enumerate(src.split("\r\n")) if k not in (1, 3)]


def test_outside_the_envelope_is_listed_and_refused_on_request(tmp_path, capsys, calibrated):
    robot = load_robot("kr360-rail")
    _, model = calibrated["kr360-rail"]
    model = FlexibleModel(robot, model.effects)
    model.registry.values[:] = calibrated["kr360-rail"][1].registry.values
    model.envelope = {"poses": 10, "joints": {"q1": {"unit": "deg", "intervals": [[80.0, 95.0]]}}, "context": {}}
    params = tmp_path / "params.json"
    save_params(model, params)
    shutil.copy(DATA / "kr360.nc", tmp_path / "p.nc")
    out = tmp_path / "o.nc"
    assert main(["filter", str(tmp_path / "p.nc"), "--params", str(params), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert re.search(rf"warning: {re.escape(str(tmp_path / 'p.nc'))}:\d+: outside the calibration's envelope: "
                     r"q1 by \d+\.\d{3} deg", err)
    assert "outside the calibration's envelope: q1 by" in out.read_text()
    out.unlink()
    assert main(["filter", str(tmp_path / "p.nc"), "--params", str(params), "--outside", "refuse", "--out",
                 str(out)]) == 2
    assert "(--outside refuse)" in capsys.readouterr().err and not out.exists()


def test_latin1_bytes_and_a_tool_the_program_does_not_declare(tmp_path, capsys, calibrated):
    """A KRL file in Windows-1252 (an umlaut in a comment) comes back byte for byte; ``BAS(#TOOL,2)`` is a tool
    of the controller's: the calibration's TCP is used, and said."""
    src = ("DEF weld( )\r\n; Schweißpunkt am Träger\r\nBAS(#TOOL,2)\r\n"
           "LIN {X 2500.0,Y 2500.0,Z 1200.0,A 0.0,B 90.0,C 0.0,E1 2000.0}\r\nEND\r\n").encode("cp1252")
    (tmp_path / "weld.src").write_bytes(src)
    out = tmp_path / "o" / "weld.src"
    assert main(["filter", str(tmp_path / "weld.src"), "--params", str(calibrated["kr360-rail"][0]), "--out",
                 str(out)]) == 0
    assert f"{tmp_path / 'weld.src'}:3: tool 2 (TOOL_DATA[2]) lives in the controller, not the program: the " \
           "calibration's TCP (--tcp) is used" in capsys.readouterr().err
    a, b = src.split(b"\r\n"), out.read_bytes().split(b"\r\n")
    assert b[1] == a[1] and b"cockpit: corrected" in b[3] and [x for k, x in enumerate(b) if k != 3] == [
        x for k, x in enumerate(a) if k != 3]


def test_an_ilf_fold_takes_tool_and_base_from_its_fdat(calibrated):
    """KSS inline forms: ``FDAT_ACT=FP1`` names the motion's tool and base by number (``TOOL_NO``, ``BASE_NO``):
    base 0 is the world (corrected), tool 1 lives in the controller (the calibration's TCP, said); a base number
    other than 0 leaves the target as written."""
    src = ("DEF ilf( )\r\n"
           ";FOLD LIN P1 CONT Vel=2 m/s CPDAT1 Tool[1] Base[0];%{PE}%R 8.3.31,%MKUKATPBASIS,%CMOVE,%VLIN,%P 1:LIN\r\n"
           "$BWDSTART=FALSE\r\nLDAT_ACT=LCPDAT1\r\nFDAT_ACT=FP1\r\nBAS(#CP_PARAMS,2)\r\nLIN XP1 C_DIS\r\n;ENDFOLD\r\n"
           "FDAT_ACT=FP2\r\nLIN XP2\r\nEND\r\n")
    dat = ("DEFDAT ilf\r\n"
           "DECL E6POS XP1={X 2500.0,Y 2500.0,Z 1200.0,A 0.0,B 90.0,C 0.0,S 2,T 10,E1 2000.0,E2 0.0}\r\n"
           'DECL FDAT FP1={TOOL_NO 1,BASE_NO 0,IPO_FRAME #BASE,POINT2[] " "}\r\n'
           "DECL E6POS XP2={X 2400.0,Y 2500.0,Z 1200.0,A 0.0,B 90.0,C 0.0,S 2,T 10,E1 2000.0,E2 0.0}\r\n"
           'DECL FDAT FP2={TOOL_NO 1,BASE_NO 2,IPO_FRAME #BASE,POINT2[] " "}\r\nENDDAT\r\n')
    res = filter_program(LANGUAGES["krl"], {"ilf.src": src, "ilf.dat": dat}, calibrated["kr360-rail"][1])
    assert [(r["file"], r["line"], r["status"]) for r in res.rows] == [("ilf.dat", 2, "corrected"),
                                                                        ("ilf.dat", 4, "not corrected")]
    assert res.rows[1]["reason"].startswith("base 2 (BASE_DATA[2]) lives in the controller, not the program")
    assert res.warnings == ["ilf.src:5 (FP1): tool 1 (TOOL_DATA[1]) lives in the controller, not the program: the "
                            "calibration's TCP (--tcp) is used"]
    assert res.files["ilf.src"] == src and res.files["ilf.dat"].split("\r\n")[2:3] == dat.split("\r\n")[2:3]


def test_the_howto_shows_what_the_filter_writes(calibrated):
    """docs/howto/robot-programs.md: every corrected line it shows is a line of a golden program filtered with the
    tests' calibration, byte for byte."""
    doc = (Path(__file__).parents[1] / "docs" / "howto" / "robot-programs.md").read_text()
    shown = [ln for ln in doc.splitlines() if "cockpit: corrected" in ln]
    written = set()
    for names, fmt, robot_name, _ in CASES:
        res = filter_program(LANGUAGES[fmt], _files(names), calibrated[robot_name][1])
        written |= {ln for text in res.files.values() for ln in text.splitlines()}
    assert len(shown) >= 4 and [ln for ln in shown if ln not in written] == []
