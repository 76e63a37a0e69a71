"""Issue 27 #1, #2, #6, #7, #8: added robots that would exhaust the server, hostile cell values, the schema of a
cell file and the URDF's numbers, the DOCTYPE rule by parsing; DELETE /api/robots/{name}."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from app.server import Settings, create_app
from kinematics.errors import RobotError
from kinematics.robot import load_robot_text

CELL = ('name = "chain"\nurdf = "chain.urdf"\nbase_link = "l0"\ntool_link = "l3"\n'
        '[[targets]]\nname = "P"\nposition_mm = [100, 0, 0]\n')


def chain_urdf(n: int, dof: int | None = None, joint: str = "", link: str = "") -> str:
    """A serial chain l0 → … → ln, the first ``dof`` joints revolute; ``joint``/``link`` replace j1's / l1's
    inner XML."""
    parts = ['<robot name="chain">', '<link name="l0"/>']
    for i in range(1, n + 1):
        kind = "revolute" if dof is None or i <= dof else "fixed"
        inner = (joint if i == 1 and joint else '<origin xyz="0 0 0.01"/><axis xyz="0 0 1"/>'
                 '<limit lower="-1" upper="1" effort="1" velocity="1"/>')
        parts.append(f'<link name="l{i}">{link if i == 1 else ""}</link><joint name="j{i}" type="{kind}">'
                     f'<parent link="l{i - 1}"/><child link="l{i}"/>{inner}</joint>')
    return "\n".join([*parts, "</robot>"])


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("data"), headless=True))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        yield c


def post(c: TestClient, cell: str, urdf: str | None = None, name: str = "mine.toml"):
    files = {"cell": (name, cell.encode())}
    if urdf is not None:
        files["urdf"] = ("chain.urdf", urdf.encode())
    return c.post("/api/robots", files=files)


# ------------------------------------------------------------------------------ 1: a robot's cost before its build
def test_400_joint_chain_is_refused_before_it_is_built(client):
    r = post(client, CELL.replace('"l3"', '"l6"'), chain_urdf(400))
    assert r.status_code == 422
    assert r.json()["detail"] == ("chain.urdf: 400 degrees of freedom (moving joints), more than the limit of 128 in "
                                  "a URDF (the model's memory grows with their cube)")
    assert client.get("/api/health").status_code == 200


def test_too_many_links_named():
    urdf = "<robot name='x'>" + "<link name='a'/>" * 1002 + "</robot>"
    with pytest.raises(RobotError) as exc:
        load_robot_text(CELL, urdf)
    assert str(exc.value) == "chain.urdf: 1002 links, more than the limit of 1001 links in a URDF"


def test_a_build_past_its_memory_limit_is_refused_naming_the_limit():
    from app.workers import build_robot

    with pytest.raises(RobotError) as exc:  # 120 joints need ~110 MB of model data
        build_robot(CELL.replace('"l3"', '"l6"'), chain_urdf(120), "big.toml", memory=40 << 20)
    assert str(exc.value) == "big.toml: building the robot needs more than the limit of 40 MiB of memory"
    r = build_robot(CELL, chain_urdf(3), "small.toml")  # within the limit: the robot, read-only as built here
    assert r.joint_names == ["j1", "j2", "j3"] and not r.joints[0].axis.flags.writeable


# ------------------------------------------------------------------------------ 2: cell size, key depth, delete
def test_long_dotted_key_is_refused_before_parsing(client):
    cell = CELL + "a" + ".a" * 30000 + " = 1\n"
    r = post(client, cell)
    assert r.status_code == 422
    assert r.json()["detail"] == "mine.toml:8: a key of more than the limit of 8 dotted parts"


@pytest.mark.parametrize("extra,message", [
    ("x" * 200 + " = 1\n", "mine.toml:8: a key longer than the limit of 128 characters"),
    ('"' + "x" * 200 + '" = 1\n', "mine.toml:8: a key longer than the limit of 128 characters"),
    ("[" + ".".join("t" * 9) + "]\n", "mine.toml:8: a key of more than the limit of 8 dotted parts"),
    ("big = " + "[" * 5000 + "]" * 5000 + "\n", "mine.toml:8: arrays and inline tables nested deeper than the limit of 16"),
    ("big = " + "{a = " * 100 + "1" + "}" * 100 + "\n", "mine.toml:8: arrays and inline tables nested deeper than the "
     "limit of 16"),
    ("pad = '" + "x" * (70 << 10) + "'\n", "mine.toml: the cell file has 71807 bytes, more than the limit of 64 KiB"),
], ids=["key-length", "quoted-key", "header-depth", "deep-array", "deep-inline-table", "size"])
def test_cell_bounds(client, extra, message):
    r = post(client, CELL + extra)
    assert (r.status_code, r.json()["detail"]) == (422, message)


def test_strings_and_comments_are_not_keys():
    cell = CELL.replace('name = "P"', 'name = "P" # a.b.c.d.e.f.g.h.i.j [[[[[[[[[[[[[[[[[[[[')
    cell += 'note = """a.b.c.d.e.f.g.h.i.j\n[[[[[[[[[[[[[[[[[[[[[[ x.y.z.w.v.u.t.s.r = 1"""\n'
    assert load_robot_text(cell, chain_urdf(3)).dof == 3


def test_delete_robot(client):
    cell = CELL.replace('"chain"', '"gone"')
    assert post(client, cell, chain_urdf(3)).status_code == 201
    assert "gone" in [x["name"] for x in client.get("/api/robots").json()]
    r = client.delete("/api/robots/gone")
    assert (r.status_code, r.json()) == (200, {"removed": "gone"})
    assert "gone" not in [x["name"] for x in client.get("/api/robots").json()]
    r = client.delete("/api/robots/gone")
    assert r.status_code == 404 and r.json()["detail"].startswith("unknown robot 'gone': the cockpit knows kr360-rail")
    r = client.delete("/api/robots/kr360-rail")
    assert (r.status_code, r.json()["detail"]) == (409, "'kr360-rail' is a built-in robot: it cannot be removed")


def test_a_stored_robot_that_no_longer_loads_leaves_the_list_usable(tmp_path):
    """A robot stored before today's limits (written to the store directly) is left out of the list and can be
    removed; the others are listed."""
    from app.store import Store

    store = Store(tmp_path)
    store.add_robot("old", CELL.replace('"chain"', '"old"') + "a" + ".a" * 50 + " = 1\n", chain_urdf(3), "chain.urdf")
    store.close()
    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url="http://127.0.0.1:8000") as c:
        r = c.get("/api/robots")
        assert r.status_code == 200 and [x["name"] for x in r.json()] == ["kr360-rail", "ur10-tmac", "tiago-hand"]
        v = c.get("/api/robots/old/volume")
        assert (v.status_code, v.json()["detail"]) == (422, "cell.toml:8: a key of more than the limit of 8 dotted "
                                                             "parts")
        assert c.delete("/api/robots/old").status_code == 200


# ------------------------------------------------------------------------------ 6 and 7: the cell's schema
@pytest.mark.parametrize("edit,message", [
    (("[100, 0, 0]", '"abc"'), "mine.toml: targets[0].position_mm: Input should be a valid list, got 'abc'"),
    (("[100, 0, 0]", "[100, 0, nan]"), "mine.toml: targets[0].position_mm[2]: Input should be a finite number, got nan"),
    (("[100, 0, 0]", "[100, 0, 0]\naxis = [0, 0, 0]"), "mine.toml: targets[0].axis: the nest axis must not be zero"),
    (("[100, 0, 0]", '[100, 0, 0]\nknown = "no"'), "mine.toml: targets[0].known: Input should be a valid boolean, got "
     "'no'"),
    (('name = "P"\n', ""), "mine.toml: targets[0]: missing 'name'"),
    (("[[targets]]", "smr_acceptance_deg = \"x\"\n[[targets]]"), "mine.toml: smr_acceptance_deg: Input should be a "
     "valid number, got 'x'"),
    (("[[targets]]", "smr_acceptance_deg = nan\n[[targets]]"), "mine.toml: smr_acceptance_deg: Input should be a "
     "finite number, got nan"),
    (("[[targets]]", "smr_acceptance_deg = -5\n[[targets]]"), "mine.toml: smr_acceptance_deg: Input should be "
     "greater than 0, got -5"),
    (("[[targets]]", 'gravity = "down"\n[[targets]]'), "mine.toml: gravity: Input should be a valid list, got 'down'"),
    (("[[targets]]", "gravity = [1e308, 0, 0]\n[[targets]]"), "mine.toml: gravity[0]: Input should be less than or "
     "equal to 1000000000, got 1e+308"),
    (("[[targets]]", "gravity = [0, 0, -900]\n[[targets]]"), "mine.toml: gravity: gravity must be at most 100 m/s² "
     "long"),
    (("[[targets]]", "payload = 5\n[[targets]]"), "mine.toml: payload: Input should be a valid dictionary or instance "
     "of PayloadEntry, got 5"),
    (("[[targets]]", '[payload]\nmass_kg = "heavy"\n[[targets]]'), "mine.toml: payload.mass_kg: Input should be a "
     "valid number, got 'heavy'"),
    (("[[targets]]", "[payload]\nmass_kg = nan\n[[targets]]"), "mine.toml: payload.mass_kg: Input should be a finite "
     "number, got nan"),
    (("[[targets]]", "[payload]\nmass_kg = inf\n[[targets]]"), "mine.toml: payload.mass_kg: Input should be a finite "
     "number, got inf"),
    (("[[targets]]", "[payload]\nmass_kg = -5\n[[targets]]"), "mine.toml: payload.mass_kg: Input should be greater "
     "than or equal to 0, got -5"),
    (("[[targets]]", 'tracker = "x"\n[[targets]]'), "mine.toml: tracker: Input should be a valid dictionary or "
     "instance of TrackerEntry, got 'x'"),
    (("[[targets]]", "joints = 5\n[[targets]]"), "mine.toml: joints: Input should be a valid list, got 5"),
    (('tool_link = "l3"', 'tool_link = "l0"'), "mine.toml: base_link and tool_link are both 'l0': the chain has no "
     "joint"),
    (('name = "chain"\n', ""), "mine.toml: 'name' must be 1–64 letters, digits, '_', '.' or '-', got ''"),
], ids=["position-str", "position-nan", "axis-zero", "known-str", "target-name", "smr-str", "smr-nan", "smr-neg",
        "gravity-str", "gravity-huge", "gravity-long", "payload-int", "mass-str", "mass-nan", "mass-inf", "mass-neg",
        "tracker-str", "joints-int", "no-joint", "no-name"])
def test_cell_schema(client, edit, message):
    r = post(client, CELL.replace(*edit), chain_urdf(3))
    assert (r.status_code, r.json()["detail"]) == (422, message)


# ------------------------------------------------------------------------------ 7: the URDF's numbers
@pytest.mark.parametrize("joint,link,message", [
    ('<origin xyz="1e308 0 0"/><axis xyz="0 0 1"/>', "",
     "chain.urdf: joint 'j1' <origin xyz='1e308 0 0'>: must be 3 finite numbers within ±1e+06"),
    ('<origin xyz="0 0 nan"/>', "", "chain.urdf: joint 'j1' <origin xyz='0 0 nan'>: must be 3 finite numbers within "
     "±1e+06"),
    ('<axis xyz="0 0 0"/>', "", "chain.urdf: joint 'j1' <axis xyz='0 0 0'>: the axis must not be zero"),
    ('<axis xyz="0 0 1"/><limit lower="1" upper="-1" effort="1" velocity="1"/>', "",
     "chain.urdf: joint 'j1' <limit>: lower 1 is above upper -1"),
    ("", '<inertial><mass value="nan"/></inertial>', "chain.urdf: link 'l1' <mass value='nan'>: must be 1 finite "
     "number within ±1e+06"),
    ("", '<inertial><mass value="-1"/></inertial>', "chain.urdf: link 'l1' <mass value='-1'>: a mass must not be "
     "negative"),
], ids=["origin-huge", "origin-nan", "axis-zero", "limits", "mass-nan", "mass-neg"])
def test_urdf_numbers(client, joint, link, message):
    r = post(client, CELL, chain_urdf(3, joint=joint, link=link))
    assert (r.status_code, r.json()["detail"]) == (422, message)


# ------------------------------------------------------------------------------ 8: DOCTYPE by parsing
@pytest.mark.parametrize("head", [
    '<!-- <robot --><!DOCTYPE robot SYSTEM "http://127.0.0.1:9/x.dtd">',
    '<!-- <robot name="a"> --><!DOCTYPE robot>',
    "<?xml version='1.0'?>\n<!--x--><!DOCTYPE robot [<!ELEMENT robot ANY>]>",
])
def test_doctype_behind_a_comment_is_refused(client, head):
    r = post(client, CELL, head + chain_urdf(3))
    assert (r.status_code, r.json()["detail"]) == (422, "chain.urdf: a URDF must not have a DOCTYPE or declare "
                                                        "entities")


# ------------------------------------------------------------------------------ 6: a volume, a robot without joints
def test_volume_of_a_robot_whose_targets_never_face_the_tracker(client):
    cell = CELL.replace('"chain"', '"blind"').replace("[100, 0, 0]", "[100, 0, 0]\naxis = [0, 0, -1]").replace(
        "[[targets]]", "smr_acceptance_deg = 1\n[tracker]\nposition_mm = [0, 0, 5000]\n[[targets]]")
    assert post(client, cell, chain_urdf(3)).status_code == 201
    r = client.get("/api/robots/blind/volume")
    assert (r.status_code, r.json()["detail"]) == (422, "blind: no working volume to suggest: only 0 of 2000 random "
                                                        "poses of blind show targets to the tracker (move the tracker "
                                                        "or turn the targets' axes in the cell file)")


def test_a_chain_without_moving_joints_is_refused(client):
    r = post(client, CELL, chain_urdf(3, dof=0))
    assert (r.status_code, r.json()["detail"]) == (422, "mine.toml: no moving joint between base link 'l0' and tool "
                                                        "link 'l3': a robot needs at least one")
