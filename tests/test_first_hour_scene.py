"""The 3D scene (issue 22 #4, #6): the tracker drawn for cells that do not know its placement (the UR10's and
TIAGo's; it was not drawn at all), and error vectors of a large calibration thinned to at most MAX_VECTORS with a
note (14,946 arrows froze the browser), their scale, colours and legend from every reading."""

from __future__ import annotations

import numpy as np
import pytest
from test_scene import _free_port, _residuals

from app.scene import Scene
from app.scene.vectors import MAX_VECTORS


@pytest.fixture(scope="module")
def scene(kr360):
    sc = Scene(kr360, _free_port(), "127.0.0.1")
    yield sc
    sc.stop()


def test_the_tracker_is_drawn_for_every_cell(scene, kr360, ur10, tiago):
    for robot in (ur10, tiago, kr360):
        scene.set_robot(robot)
        assert any(h.name == "/tracker" for h in scene.handles), robot.name
    assert not ur10.tracker_known and not tiago.tracker_known


def test_many_vectors_are_thinned_with_a_note(scene, kr360):
    scene.set_robot(kr360)
    rng = np.random.default_rng(3)
    q = kr360.lower * 0.5 + (kr360.upper - kr360.lower) * 0.5 * rng.random((2000, kr360.dof))
    res = _residuals(kr360, q)  # 2000 poses x 3 SMRs: 6000 readings
    n = len(res["pose"])
    assert n > MAX_VECTORS
    scene.show_errors(res)
    v = scene.state()["vectors"]
    assert v["count"] == n and 0 < v["shown"] <= MAX_VECTORS
    assert len(scene.layer_handles["vectors"][0].points) == v["shown"]
    norms = np.linalg.norm(np.array(res["calibrated_mm"]), axis=1)
    assert v["p95_mm"] == pytest.approx(np.percentile(norms, 95))  # from every reading
    assert f"{v['shown']} of {n} vectors drawn (one reading in 2)" in scene.legend_html.content
    assert f"{v['shown']} of {n} vectors drawn" in scene.mag_text.content
    scene.show_errors({k: val[:100] if isinstance(val, list) and len(val) == n else val for k, val in res.items()})
    v = scene.state()["vectors"]
    assert v["count"] == v["shown"] == 100 and "vectors drawn" not in scene.legend_html.content
    scene.clear_errors()
