from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from kinematics.errors import RobotError
from kinematics.gravity import gravity_wrench, nominal_chain
from kinematics.model import FlexibleModel
from kinematics.robot import load_robot


def test_check_value_all_joints_zero(kr360):
    pred = FlexibleModel(kr360, []).predict(np.zeros((1, 7)), frame="world")
    assert pred.names == ["S1", "S2", "S3", "TCP"]
    assert np.allclose(pred.points[0, 0] * 1000, [2165.0, 0.0, 2550.0], atol=1e-9)
    assert np.allclose(pred.points[0, 3] * 1000, [2265.0, 0.0, 2400.0], atol=1e-9)


def test_hand_derived_pose(kr360):
    # e1 = 1000 mm, q1 = 90°: the arm turns to +Y; q2 = 90° tips the upper arm forward (about +Y, z → x),
    # so link2's 1300 mm points along the arm's forward direction (world +Y) at shoulder height.
    q_file = np.array([[1000.0, 90.0, 90.0, 0.0, 0.0, 0.0, 0.0]])
    pred = FlexibleModel(kr360, []).predict(kr360.to_si(q_file), frame="world")
    # shoulder at (1000, 500, 1045); q3 frame after 1300 along rotated z: Ry(90°) maps z → x → world +Y
    # then (0,0,55) → forward, (1025+290) along x → world −Z, TCP 450 along x → −Z.
    shoulder = np.array([1000.0, 500.0, 1045.0])
    wrist = shoulder + np.array([0.0, 1300.0 + 55.0, 0.0])
    tcp = wrist + np.array([0.0, 0.0, -(1025.0 + 290.0 + 450.0)])
    assert np.allclose(pred.points[0, 3] * 1000, tcp, atol=1e-9)
    s1 = wrist + np.array([0.0, 150.0, -(1025.0 + 290.0 + 350.0)])
    assert np.allclose(pred.points[0, 0] * 1000, s1, atol=1e-9)


def test_builtin_robots_load(ur10, tiago):
    assert ur10.joint_names[0] == "shoulder_pan_joint" and ur10.dof == 6
    assert [t.name for t in ur10.targets] == ["T", "TX", "TY"]
    # T is 100 mm along tool0's z: tool0 sits 92.2 mm from wrist_3 along its y, turned so z → y.
    assert np.allclose(ur10.targets[0].p_flange, [0.0, 0.1922, 0.0], atol=1e-9)
    assert tiago.joint_names == ["torso_lift_joint"] + [f"arm_{i}_joint" for i in range(1, 8)]
    assert tiago.joints[0].kind == "prismatic" and not tiago.targets[0].known


def test_nominal_matches_pinocchio_fk(ur10, tiago, kr360):
    rng = np.random.default_rng(0)
    for robot in (kr360, ur10, tiago):
        m = pin.buildModelFromUrdf(robot.urdf_path)
        d = m.createData()
        fid = m.getFrameId(robot.tool_link)
        q = rng.uniform(robot.lower, robot.upper, size=(5, robot.dof))
        pred = FlexibleModel(robot, []).predict(q, frame="world")
        ids = [m.getJointId(n) for n in robot.joint_names]
        for k in range(5):
            qq = pin.neutral(m)
            for jid, v in zip(ids, q[k], strict=True):
                qq[m.joints[jid].idx_q] = v
            pin.framesForwardKinematics(m, d, qq)
            oMbase = d.oMf[m.getFrameId(robot.base_link)]
            tool = oMbase.actInv(d.oMf[fid])
            T_base_flange_tcp = tool.homogeneous
            # TCP in the tool frame = 100 mm along z for ur10/tiago; kr360 tool = flange, TCP (450,0,0).
            cell_tcp = {"kr360-rail": [0.45, 0, 0], "ur10-tmac": [0, 0, 0.1], "tiago-hand": [0, 0, 0.1]}[robot.name]
            expect = T_base_flange_tcp[:3, :3] @ cell_tcp + T_base_flange_tcp[:3, 3]
            got = np.linalg.inv(robot.T_world_base)[:3, :3] @ pred.points[k, -1] + np.linalg.inv(robot.T_world_base)[:3, 3]
            assert np.allclose(got, expect, atol=1e-9), robot.name


def test_gravity_wrench_matches_rnea(kr360, tiago):
    rng = np.random.default_rng(1)
    for robot in (kr360, tiago):
        m = pin.buildModelFromUrdf(robot.urdf_path)
        m.gravity.linear = robot.gravity
        chain_ids = [m.getJointId(n) for n in robot.joint_names]
        # payload rides on the last chain joint
        m.appendBodyToJoint(chain_ids[-1], pin.Inertia(robot.payload_mass, robot.payload_com, np.eye(3) * 0.1),
                            pin.SE3.Identity())
        d = m.createData()
        q = rng.uniform(robot.lower, robot.upper, size=(4, robot.dof))
        W = gravity_wrench(robot, nominal_chain(robot, q), robot.payload_mass, robot.payload_com)
        for k in range(4):
            qq = pin.neutral(m)
            for jid, v in zip(chain_ids, q[k], strict=True):
                qq[m.joints[jid].idx_q] = v
            pin.rnea(m, d, qq, np.zeros(m.nv), np.zeros(m.nv))
            F_pin = -np.array([d.f[j].vector for j in chain_ids])  # load = −support
            assert np.allclose(W.F[k], F_pin, atol=1e-6 * np.abs(F_pin).max()), robot.name


def test_gravity_payload_derivatives(kr360):
    rng = np.random.default_rng(2)
    q = rng.uniform(kr360.lower, kr360.upper, size=(6, kr360.dof))
    ch = nominal_chain(kr360, q)
    m0, c0 = 200.0, np.array([0.25, 0.01, -0.02])
    W = gravity_wrench(kr360, ch, m0, c0)
    h = 1e-4
    fd_m = (gravity_wrench(kr360, ch, m0 + h, c0).F - gravity_wrench(kr360, ch, m0 - h, c0).F) / (2 * h)
    assert np.allclose(W.dF_dmass, fd_m, atol=1e-6)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd_c = (gravity_wrench(kr360, ch, m0, c0 + e).F - gravity_wrench(kr360, ch, m0, c0 - e).F) / (2 * h)
        assert np.allclose(W.dF_dcom[..., k], fd_c, atol=1e-4)


def test_unknown_robot_message(tmp_path):
    with pytest.raises(RobotError, match="unknown robot 'kr999'.*kr360-rail, ur10-tmac, tiago-hand"):
        load_robot("kr999")
    bad = tmp_path / "cell.toml"
    bad.write_text('name = "x"\nurdf = "missing.urdf"\nbase_link = "a"\ntool_link = "b"\ntargets = []\n')
    with pytest.raises(RobotError, match="URDF not found"):
        load_robot(bad)


def test_other_urdf_with_its_cell_file(tmp_path, kr360):
    # The default robot's URDF with a cell file of one's own: chain from link1 to link5 only.
    cell = tmp_path / "mine.toml"
    cell.write_text(f'name = "mine"\nurdf = "{kr360.urdf_path}"\nbase_link = "link1"\ntool_link = "link5"\n'
                    '[[targets]]\nname = "P"\nposition_mm = [100, 0, 0]\n')
    r = load_robot(cell)
    assert r.joint_names == ["q2", "q3", "q4", "q5"]
    p = FlexibleModel(r, []).predict(np.zeros((1, 4)), frame="world").points[0, 0] * 1000
    assert np.allclose(p, [500 + 1025 + 100, 0, 1045 + 1300 + 55])


# --- hardening (issue 11 #1, #3, #12): URDF limits before pinocchio, example-robot-data containment, cache

def _chain_urdf(n: int, dof: int | None = None) -> str:
    """A serial chain l0 → l1 → … → ln; the first ``dof`` joints revolute, the rest fixed."""
    parts = ['<robot name="chain">', '<link name="l0"/>']
    for i in range(1, n + 1):
        kind = "revolute" if dof is None or i <= dof else "fixed"
        parts.append(f'<link name="l{i}"/><joint name="j{i}" type="{kind}"><parent link="l{i - 1}"/>'
                     f'<child link="l{i}"/><origin xyz="0 0 0.01"/><axis xyz="0 0 1"/>'
                     '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>')
    return "\n".join([*parts, "</robot>"])


def _cell(urdf: str = "chain.urdf", tool: str = "l3", base: str = "l0", name: str = "chain") -> str:
    return (f'name = "{name}"\nurdf = "{urdf}"\nbase_link = "{base}"\ntool_link = "{tool}"\n'
            '[[targets]]\nname = "P"\nposition_mm = [100, 0, 0]\n')


def test_load_robot_from_text(kr360):
    from kinematics.robot import load_robot_text

    r = load_robot_text(_cell(), _chain_urdf(3))
    assert r.joint_names == ["j1", "j2", "j3"] and r.urdf_text.startswith("<robot")
    p = FlexibleModel(r, []).predict(np.zeros((1, 3)), frame="world").points[0, 0]
    assert np.allclose(p, [0.1, 0, 0.03])
    # a built-in robot's own texts give the same robot as its files
    cell = (Path(kr360.cell_path)).read_text()
    r2 = load_robot_text(cell, kr360.urdf_text, cell_name="kr360.toml")
    assert r2.joint_names == kr360.joint_names and np.allclose(r2.T_flange_tcp, kr360.T_flange_tcp)
    with pytest.raises(RobotError, match=r"cell.toml: names the URDF 'chain.urdf': give its text too"):
        load_robot_text(_cell())


@pytest.mark.parametrize("n,dof,message", [
    (5000, None, "chain.urdf: 5000 joints, more than the limit of 1000 joints in a URDF"),
    (3000, None, "chain.urdf: 3000 joints, more than the limit of 1000 joints in a URDF"),
    (40, None, "cell.toml: 40 moving joints between base link 'l0' and tool link 'l40', more than the limit of 32"),
])
def test_urdf_limits_before_pinocchio(n, dof, message):
    from kinematics.robot import load_robot_text

    with pytest.raises(RobotError) as exc:
        load_robot_text(_cell(tool=f"l{n}"), _chain_urdf(n, dof))
    assert str(exc.value) == message


def test_long_chain_of_fixed_joints_is_fine():
    from kinematics.robot import load_robot_text

    assert load_robot_text(_cell(tool="l200"), _chain_urdf(200, dof=6)).dof == 6


@pytest.mark.parametrize("urdf,message", [
    ("<robot name='x'>" + " " * (4 << 20) + "</robot>", "chain.urdf: 4194328 bytes, more than the limit of 4 MiB"),
    ('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaa">]><robot name="x">&a;</robot>',
     "chain.urdf: a URDF must not have a DOCTYPE or declare entities"),
    ("<robot name='x'><link name='a'/>", "chain.urdf: not well-formed XML (no element found: line 1, column 32)"),
    ("<model/>", "chain.urdf: the root element is <model>, not <robot>"),
    ("<robot name='x'><link name='l0'/><link name='l1'/><joint name='j' type='revolute'><parent link='l1'/>"
     "<child link='l0'/></joint><joint name='k' type='revolute'><parent link='l0'/><child link='l1'/></joint></robot>",
     "chain.urdf: the links do not form a tree (link 'l0' has a loop above it)"),
    ("<robot name='x'><link name='l0'/><joint name='j' type='revolute'><parent link='l0'/><child link='l9'/>"
     "</joint></robot>", "chain.urdf: joint 'j' names link 'l9', which is not in the URDF"),
    ("<robot name='x'><link name='l0'/><link name='l1'/><link name='l2'/>"
     "<joint name='j' type='revolute'><parent link='l0'/><child link='l2'/></joint>"
     "<joint name='k' type='revolute'><parent link='l1'/><child link='l2'/></joint></robot>",
     "chain.urdf: link 'l2' is the child of two joints ('j' and 'k')"),
], ids=["size", "entities", "xml", "root", "loop", "link", "two-parents"])
def test_urdf_checks(urdf, message):
    from kinematics.robot import load_robot_text

    with pytest.raises(RobotError) as exc:
        load_robot_text(_cell(), urdf)
    assert str(exc.value) == message


def test_base_and_tool_links_checked(tmp_path):
    from kinematics.robot import load_robot_text

    with pytest.raises(RobotError, match=r"^cell.toml: link 'l9' is not in chain.urdf$"):
        load_robot_text(_cell(tool="l9"), _chain_urdf(3))
    with pytest.raises(RobotError, match=r"^cell.toml: tool link 'l1' is not below base link 'l2'$"):
        load_robot_text(_cell(base="l2", tool="l1"), _chain_urdf(3))


@pytest.mark.parametrize("spec", [
    "example-robot-data:../../../../../../../../etc/passwd",
    "example-robot-data:../../../../../../../../etc/no-such-file",
    "example-robot-data:/etc/passwd",
    "example-robot-data:ur_description/../../../../../../../../../../etc/hostname",
])
def test_example_robot_data_stays_inside(tmp_path, spec):
    cell = tmp_path / "c.toml"
    cell.write_text(_cell(urdf=spec))
    with pytest.raises(RobotError) as exc:
        load_robot(cell)
    # the same answer whether the file exists or not, and no install path in it
    assert str(exc.value) == f"{cell}: urdf = {spec!r}: not a URDF of the example-robot-data package"
    assert "site-packages" not in str(exc.value) and "cmeel" not in str(exc.value)


def test_missing_example_robot_data_urdf_names_no_install_path(tmp_path):
    cell = tmp_path / "c.toml"
    cell.write_text(_cell(urdf="example-robot-data:ur_description/urdf/nope.urdf"))
    with pytest.raises(RobotError) as exc:
        load_robot(cell)
    assert str(exc.value) == (f"{cell}: urdf = 'example-robot-data:ur_description/urdf/nope.urdf': not a URDF of "
                              "the example-robot-data package")


def test_summary_names_no_absolute_path(ur10, kr360):
    for r in (ur10, kr360):
        s = r.summary()
        assert not s["urdf"].startswith("/") and not s["cell"].startswith("/"), s
    assert ur10.summary()["urdf"] == "example-robot-data:ur_description/urdf/ur10_robot.urdf"


def test_cache_is_keyed_by_content(tmp_path):
    cell = tmp_path / "c.toml"
    (tmp_path / "chain.urdf").write_text(_chain_urdf(3))
    cell.write_text(_cell())
    a = load_robot(cell)
    assert load_robot(cell) is a  # same content: the cached robot
    cell.write_text(_cell().replace("[100, 0, 0]", "[200, 0, 0]"))
    b = load_robot(cell)
    assert np.allclose(b.targets[0].p_flange, [0.2, 0, 0])
    (tmp_path / "chain.urdf").write_text(_chain_urdf(3).replace('xyz="0 0 0.01"', 'xyz="0 0 0.02"'))
    c = load_robot(cell)
    assert np.allclose(c.joints[1].t_prev_joint, [0, 0, 0.02])


def test_cached_robot_is_read_only(kr360):
    with pytest.raises(ValueError, match="read-only"):
        kr360.joints[0].axis[0] = 2.0
    with pytest.raises(ValueError, match="read-only"):
        kr360.T_flange_tcp[0, 3] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        kr360.targets[0].p_flange[:] = 0.0


def test_api_refuses_hostile_robots_and_serves_a_reuploaded_one(tmp_path):
    """Through POST /api/robots: a 5,000-joint chain is a 422 naming the limit (the server lives on), an
    example-robot-data path out of the package is one answer without a path, and a robot uploaded again under its
    name is served as uploaded (issue 11 #1, #3, #12)."""
    from fastapi.testclient import TestClient

    from app.server import Settings, create_app

    def post(c, cell, urdf=None):
        files = {"cell": ("mine.toml", cell.encode())}
        if urdf is not None:
            files["urdf"] = ("chain.urdf", urdf.encode())
        return c.post("/api/robots", files=files)

    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url="http://127.0.0.1:8000") as c:
        r = post(c, _cell(tool="l5000"), _chain_urdf(5000))
        assert r.status_code == 422 and r.json()["detail"] == ("chain.urdf: 5000 joints, more than the limit of "
                                                               "1000 joints in a URDF")
        answers = {post(c, _cell(urdf=f"example-robot-data:../../../../../../../../etc/{f}")).json()["detail"]
                   .replace(f, "F") for f in ("passwd", "no-such-file")}
        assert answers == {"mine.toml: urdf = 'example-robot-data:../../../../../../../../etc/F': not a URDF of the "
                           "example-robot-data package"}
        assert post(c, _cell(), _chain_urdf(3)).status_code == 201
        again = post(c, _cell().replace("[100, 0, 0]", "[250, 0, 0]"), _chain_urdf(3))
        assert again.status_code == 201
        mine = [x for x in c.get("/api/robots").json() if x["name"] == "chain"][0]
        assert mine["targets"][0]["position_mm"] == [250.0, 0.0, 0.0]
        assert c.get("/api/health").status_code == 200


def test_a_robot_loaded_from_text_exports_its_urdf(tmp_path):
    from kinematics.robot import load_robot_text
    from kinematics.urdf_export import export_urdf

    r = load_robot_text(_cell(), _chain_urdf(3))
    assert r.urdf_path == ""
    out = tmp_path / "calibrated.urdf"
    export_urdf(FlexibleModel(r, "rigid"), out)
    again = load_robot_text(_cell(), out.read_text())
    q = np.array([[0.1, -0.2, 0.3]])
    a = FlexibleModel(r, []).predict(q, frame="world").points
    b = FlexibleModel(again, []).predict(q, frame="world").points
    assert np.allclose(a, b, atol=1e-12)


def test_mutated_urdfs_are_a_robot_error_or_a_robot():
    """Bounded fuzz (hypothesis, derandomized): a mutated URDF never gets past the checks into a crash."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from kinematics.robot import load_robot_text

    base = _chain_urdf(4)
    pieces = ["<", ">", "/", '"', "'", "<joint", "</joint>", "<link name='l9'/>", "revolute", "fixed", "floating",
              "planar", "continuous", "nan", "inf", "1e400", "-", " ", "l0", "l1", "l3", "<!--", "-->", "&amp;",
              "&#0;", "\x00"]
    ops = st.lists(st.tuples(st.sampled_from(["insert", "replace", "delete"]), st.integers(0, 1 << 20),
                             st.sampled_from(pieces)), min_size=1, max_size=5)

    @settings(max_examples=150, deadline=None, derandomize=True)
    @given(ops=ops)
    def check(ops):
        text = base
        for op, at, piece in ops:
            k = at % (len(text) + 1)
            text = {"insert": text[:k] + piece + text[k:], "replace": text[:k] + piece + text[k + len(piece):],
                    "delete": text[:k] + text[k + len(piece):]}[op]
        try:
            r = load_robot_text(_cell(), text)
        except RobotError as exc:
            assert str(exc) and "Traceback" not in str(exc)
        else:
            assert r.dof <= 4

    check()
