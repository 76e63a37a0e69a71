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
