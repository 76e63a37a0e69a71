"""The 3D scene without a browser: mesh resolution stays inside example-robot-data, primitives for box links, link
placements against the chain, framing per robot, vector scaling and colours, picking, and a headless viser
server on a free loopback port (robot switch, layers, selection state)."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from app.scene import (
    LinkKinematics,
    MeshRefused,
    Scene,
    box_edges,
    box_primitives,
    camera_basis,
    camera_for_box,
    error_colors,
    framing_box,
    home_pose,
    legend,
    link_geometry,
    parse_visuals,
    pick,
    resolve_mesh,
    vector_magnification,
)
from kinematics.gravity import nominal_chain
from kinematics.model import FlexibleModel
from kinematics.robot import erd_share

UR10_MESH = "package://example-robot-data/robots/ur_description/meshes/ur10/visual/forearm.dae"


def test_meshes_resolve_inside_example_robot_data_only(tmp_path):
    root = erd_share()
    assert root is not None
    p = resolve_mesh(UR10_MESH)
    assert p.is_file() and p.is_relative_to(root)
    assert resolve_mesh("package://ur_description/meshes/ur10/visual/forearm.dae") == p
    for bad, why in [("package://../../etc/passwd", "outside the example-robot-data package"),
                     ("package://example-robot-data/../../../../../etc/passwd", "outside"),
                     ("package://ur_description/../../../../../../../etc/hostname", "outside"),
                     ("file:///etc/passwd", "only package:// meshes"), ("/etc/passwd", "only package:// meshes"),
                     ("meshes/arm.stl", "only package://"),
                     ("package://ur_description/meshes/nope.stl", "no such mesh")]:
        with pytest.raises(MeshRefused, match=why):
            resolve_mesh(bad)
    # a symlink inside the package that points outside it is refused too
    fake = tmp_path / "erd"
    (fake / "robots" / "r").mkdir(parents=True)
    (tmp_path / "secret.stl").write_text("solid x\nendsolid x\n")
    (fake / "robots" / "r" / "link.stl").symlink_to(tmp_path / "secret.stl")
    with pytest.raises(MeshRefused, match="outside"):
        resolve_mesh("package://r/link.stl", root=fake)


def test_a_refused_mesh_leaves_the_link_without_it(ur10):
    from dataclasses import replace

    evil = ur10.urdf_text.replace(UR10_MESH, "package://../../etc/passwd")
    geo = link_geometry(replace(ur10, urdf_text=evil))
    assert "forearm_link" not in geo and len(geo) == 6


def test_ur10_and_tiago_are_drawn_with_their_meshes(ur10, tiago):
    vis = [v for v in parse_visuals(ur10.urdf_text) if v.kind == "mesh"]
    assert len(vis) == 7 and all(v.filename.endswith(".dae") for v in vis)
    geo = link_geometry(ur10)
    assert set(geo) == {"base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link",
                        "wrist_2_link", "wrist_3_link"}
    assert all(glb[:4] == b"glTF" for shapes in geo.values() for glb, _ in shapes)
    tgeo = link_geometry(tiago)
    assert {f"arm_{k}_link" for k in range(1, 8)} - {"arm_7_link"} <= set(tgeo)


def test_kr360_boxes_become_capsules_and_cylinders(kr360):
    import trimesh

    by_link = {v.link: v for v in parse_visuals(kr360.urdf_text)}
    assert by_link["link2"].kind == "box"
    # link2: 0.3 × 0.3 × 1.5 box → a capsule along z, 1.5 m long, radius 0.15
    (cap,) = box_primitives((0.3, 0.3, 1.5), np.array([0.0, 1.0, 0.0]), False)
    assert np.allclose(cap.extents, [0.3, 0.3, 1.5], atol=2e-3)
    assert not np.allclose(cap.volume, trimesh.creation.box(extents=(0.3, 0.3, 1.5)).volume, rtol=0.05)
    # link5: 0.2 × 0.18 × 0.18, joint axis y → a cylinder along y (radius 0.1, length 0.18)
    (cyl,) = box_primitives((0.2, 0.18, 0.18), np.array([0.0, 1.0, 0.0]), False)
    assert np.allclose(cyl.extents, [0.2, 0.18, 0.2], atol=2e-3)
    assert cyl.volume == pytest.approx(np.pi * 0.1**2 * 0.18, rel=0.02)
    # the carriage (moved by the rail) keeps its box
    (box,) = box_primitives((1.0, 0.8, 0.2), np.array([1.0, 0.0, 0.0]), True)
    assert box.volume == pytest.approx(0.16)
    geo = link_geometry(kr360)
    assert set(geo) == {"carriage", "link1", "link2", "link3", "link4", "link5", "link6"}


@pytest.mark.parametrize("name", ["kr360", "ur10", "tiago"])
def test_link_placements_agree_with_the_chain(name, request):
    robot = request.getfixturevalue(name)
    kin = LinkKinematics(robot)
    rng = np.random.default_rng(1)
    lo, hi = np.maximum(robot.lower, -3), np.minimum(robot.upper, 3)
    import pinocchio as pin

    m = pin.buildModelFromXML(robot.urdf_text)
    child = [next(f.name for f in m.frames if f.parentJoint == m.getJointId(j) and f.type == pin.FrameType.BODY)
             for j in robot.joint_names]
    for _ in range(3):
        q = lo + (hi - lo) * rng.random(robot.dof)
        poses = kin.link_poses(q)
        ch = nominal_chain(robot, q[None])
        for k, link in enumerate(child):
            assert np.allclose(poses[link][:3, :3], ch.R[0, k], atol=1e-9)
            assert np.allclose(poses[link][:3, 3], ch.p[0, k], atol=1e-9)
        # the targets drawn in the flange frame (the last chain frame) land where the nominal model predicts them
        R, p = ch.R[0, -1], ch.p[0, -1]
        drawn = np.array([R @ t.p_flange + p for t in robot.targets] + [R @ robot.T_flange_tcp[:3, 3] + p])
        assert np.allclose(drawn, FlexibleModel(robot, []).predict(q[None], frame="world").points[0], atol=1e-9)


def _corners(lo, hi):
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


@pytest.mark.parametrize("name, diag", [("kr360", (6.0, 12.0)), ("ur10", (2.0, 5.0)), ("tiago", (1.2, 3.5))])
def test_framing_box_and_camera_per_robot(name, diag, request):
    robot = request.getfixturevalue(name)
    lo, hi = framing_box(robot)
    assert diag[0] < np.linalg.norm(hi - lo) < diag[1]
    home = FlexibleModel(robot, []).predict(home_pose(robot)[None], frame="world").points[0]
    assert np.all(home >= lo - 1e-9) and np.all(home <= hi + 1e-9)  # the robot at home is in the frame
    assert np.all(robot.T_world_base[:3, 3] >= lo) and np.all(robot.T_world_base[:3, 3] <= hi)
    if name == "kr360":
        assert lo[0] <= robot.joints[0].lower and hi[0] >= robot.joints[0].upper  # the whole rail
    fov, aspect = np.radians(75.0), 1.3
    cam, at = camera_for_box(lo, hi, fov, aspect)
    assert np.allclose(at, (lo + hi) / 2)
    b, r, u = camera_basis(cam - at)
    o = _corners(lo, hi) - cam
    depth = -(o @ b)
    assert np.all(depth > 0)
    v_ratio, h_ratio = np.abs(o @ u) / depth / np.tan(fov / 2), np.abs(o @ r) / depth / (np.tan(fov / 2) * aspect)
    fill = max(v_ratio.max(), h_ratio.max())
    assert 0.85 < fill <= 1.0  # every corner in view, and the box fills it (not tiny at the edge)


def test_vectors_scaled_to_a_fixed_fraction_of_the_robot():
    rng = np.random.default_rng(0)
    e = np.abs(rng.normal(0, 1e-4, 500))
    for diag in (1.5, 9.0):
        m = vector_magnification(e, diag, 0.04)
        assert np.percentile(e, 95) * m == pytest.approx(0.04 * diag)
    assert vector_magnification(e * 10, 3.0) == pytest.approx(vector_magnification(e, 3.0) / 10)
    assert vector_magnification(np.zeros(5), 3.0) == 1.0 and vector_magnification(np.array([]), 3.0) == 1.0


def test_error_colours_and_legend_in_mm():
    c = error_colors(np.array([0.0, 0.5, 1.0, 7.0]), 1.0)
    assert c.tolist() == [[0, 170, 60], [240, 200, 0], [215, 25, 28], [215, 25, 28]]
    lg = legend(0.27)
    assert [s["mm"] for s in lg] == pytest.approx([0, 0.0675, 0.135, 0.2025, 0.27])
    assert lg[0]["color"] == "#00aa3c" and lg[-1]["color"] == "#d7191c"


def test_pick_nearest_pose_to_a_click_ray():
    pts = np.array([[1.0, 0.0, 0.0], [1.0, 0.5, 0.0], [-1.0, 0.0, 0.0]])
    o = np.zeros(3)
    assert pick(pts, o, np.array([1.0, 0.01, 0.0])) == 0
    assert pick(pts, o, np.array([1.0, 0.49, 0.0])) == 1
    assert pick(pts, o, np.array([-1.0, 0.0, 0.0])) == 2
    assert pick(pts, o, np.array([0.0, 0.0, 1.0])) is None  # nothing near the ray
    assert pick(pts[:1], o, np.array([-1.0, 0.0, 0.0])) is None  # behind the camera
    assert pick(np.zeros((0, 3)), o, np.array([1.0, 0, 0])) is None


def test_volume_drawn_as_its_twelve_edges():
    e = box_edges(np.zeros(3), np.array([1.0, 2.0, 3.0]))
    assert e.shape == (12, 2, 3)
    lengths = sorted(np.linalg.norm(e[:, 1] - e[:, 0], axis=1).round(9))
    assert lengths == [1.0] * 4 + [2.0] * 4 + [3.0] * 4


def test_home_pose_has_no_hard_coded_joint(kr360, ur10):
    q = home_pose(kr360)
    assert q[0] == pytest.approx(0.5 * (kr360.joints[0].lower + kr360.joints[0].upper)) and np.all(q[1:] == 0)
    assert np.all(home_pose(ur10) == 0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def scene(kr360):
    sc = Scene(kr360, _free_port(), "127.0.0.1")
    yield sc
    sc.stop()


def _residuals(robot, q):
    pred = FlexibleModel(robot, []).predict(q, frame="world")
    n_t = pred.points.shape[1] - 1
    pts = pred.points[:, :-1].reshape(-1, 3) * 1000
    ids = [f"P{k // n_t}" for k in range(len(pts))]
    e = np.tile([[0.1, 0.0, 0.0]], (len(pts), 1))
    e[0] = [0.0, 0.0, 2.0]
    qf = robot.to_file(q)
    return {"pose": ids, "joints": robot.joint_names, "q": [qf[k // n_t].tolist() for k in range(len(pts))],
            "world_mm": pts.tolist(), "calibrated_mm": e.tolist(), "nominal_mm": (3 * e).tolist()}


def test_headless_scene_switches_frames_scales_toggles_and_selects(scene, kr360, ur10):
    assert not hasattr(scene, "cell")
    assert scene.state()["robot"] == "kr360-rail" and scene.state()["selected"] is None
    kr_frame = scene.state()["framing"]
    scene.set_robot(ur10)
    st = scene.state()
    assert st["robot"] == "ur10-tmac" and st["framing"] != kr_frame
    assert len(scene.link_frames) == 7 and scene.server.initial_camera.look_at == pytest.approx(st["framing"]["look_at"])
    rng = np.random.default_rng(2)
    q = ur10.lower * 0.5 + (ur10.upper - ur10.lower) * 0.5 * rng.random((6, ur10.dof))
    scene.show_poseset(q, None, [f"P{k}" for k in range(6)])
    res = _residuals(ur10, q)
    scene.show_errors(res)
    v = scene.state()["vectors"]
    norms = np.linalg.norm(np.array(res["calibrated_mm"]), axis=1)
    assert v["p95_mm"] == pytest.approx(np.percentile(norms, 95))
    assert v["p95_mm"] / 1000 * v["magnification"] == pytest.approx(0.04 * scene.diagonal)
    assert v["legend"][-1]["mm"] == pytest.approx(v["p95_mm"]) and "error [mm]" in scene.legend_html.content
    # toggles
    scene.set_layers(vectors=False, ghosts=False)
    assert scene.state()["layers"] == {"ghosts": False, "vectors": False, "volume": True}
    assert all(not h.visible for h in scene.layer_handles["vectors"] + scene.layer_handles["ghosts"])
    assert not scene.legend_panel.visible
    with pytest.raises(ValueError, match="layers are ghosts, vectors, volume"):
        scene.set_layers(tcp=True)
    cam = np.array(st["framing"]["camera"])
    target = np.array(res["world_mm"][7]) / 1000
    assert scene.select_by_ray(cam, target - cam) is None  # hidden layers pick nothing
    scene.set_layers(vectors=True, ghosts=True)
    assert all(h.visible for h in scene.layer_handles["vectors"]) and scene.legend_panel.visible
    # a click ray through reading 7 from the camera selects its pose
    sel = scene.select_by_ray(cam, target - cam)
    assert sel is not None and sel["pose"] == res["pose"][7] and sel["source"] == "reading"
    seq = scene.state()["selected"]["seq"]
    assert np.allclose(scene.q, q[int(sel["pose"][1:])])
    ch = nominal_chain(ur10, scene.q[None])  # the drawn robot follows: flange frame, skeleton, link meshes
    assert np.allclose(scene.tool_frame.position, ch.p[0, -1], atol=1e-6)
    assert np.allclose(scene.skeleton.points[-1, 1], ch.p[0, -1], atol=1e-6)
    assert np.allclose(scene.link_frames["wrist_3_link"].position, ch.p[0, -1], atol=1e-6)
    # a longer vector setting redraws the same nodes in place, the 95th percentile twice as long
    before = np.array(scene.layer_handles["vectors"][0].points)
    scene.length.value = 8.0
    scene._draw_errors()
    after = np.array(scene.layer_handles["vectors"][0].points)
    assert len(scene.layer_handles["vectors"]) == 2 and scene.state()["vectors"]["magnification"] == pytest.approx(
        2 * v["magnification"])
    assert np.allclose(after[:, 1] - after[:, 0], 2 * (before[:, 1] - before[:, 0]), atol=1e-6)
    # with the vectors hidden, the ghosts answer: a ray through the TCP ghost of pose P4
    scene.set_layers(vectors=False)
    tcp = FlexibleModel(ur10, []).predict(q, frame="world").points[4, -1]
    sel = scene.select_by_ray(cam, tcp - cam)
    assert sel == {"pose": "P4", "source": "poseset", "index": 4, "seq": seq + 1}
    assert scene.state()["selected"] == sel
    # another pose set redraws the ghosts in place; one without a volume shows none
    scene.show_poseset(q[:3], [-500, -500, 0, 500, 500, 800], ["A", "B", "C"])
    assert len(scene.layer_handles["volume"]) == 1
    scene.show_poseset(q[:2], None, ["A", "B"])
    ghosts = {h.name: h for h in scene.layer_handles["ghosts"]}
    assert len(scene.layer_handles["ghosts"]) == 2 and len(ghosts["/poses/tcp"].points) == 2
    assert scene.layer_handles["volume"] == []
    # a failed fit opened: the old vectors and their legend leave the scene, the ghosts stay
    scene.clear_errors()
    assert scene.layer_handles["vectors"] == [] and scene.state()["vectors"] is None
    assert not scene.legend_panel.visible and len(scene.layer_handles["ghosts"]) == 2
    # switching robot resets what belonged to the old one
    scene.set_robot(kr360)
    st = scene.state()
    assert st["robot"] == "kr360-rail" and st["selected"] is None and st["vectors"] is None
    assert st["framing"] == kr_frame and not scene.legend_panel.visible


def test_scene_state_route_reports_what_the_scene_shows(tmp_path):
    from fastapi.testclient import TestClient

    from app.server import Settings, create_app

    app = create_app(Settings(data_dir=tmp_path, viser_port=_free_port()))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:  # the server answers its own loopback name
        st = c.get("/api/scene/state").json()
        assert st["robot"] == "kr360-rail" and st["selected"] is None and st["vectors"] is None
        assert c.get("/api/scene/state").json() == st  # reading changes nothing
        vol = c.get("/api/robots/ur10-tmac/volume").json()["volume"]
        ps = c.post("/api/posesets", json={"robot": "ur10-tmac", "volume": vol, "count": 12, "seed": 1}).json()
        assert c.post("/api/scene/focus", json={"kind": "poseset", "id": ps["id"]}).status_code == 200
        st = c.get("/api/scene/state").json()
        assert st["robot"] == "ur10-tmac" and st["layers"] == {"ghosts": True, "vectors": True, "volume": True}
        lo, hi = np.array(st["framing"]["lo"]), np.array(st["framing"]["hi"])
        assert 2.0 < np.linalg.norm(hi - lo) < 5.0
