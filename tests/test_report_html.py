"""The HTML diagnosis report: tables instead of JSON dumps, no clipped SVG label, units per joint kind, the
remaining-gap breakdown, the parameter table, self-contained and printable."""

from __future__ import annotations

import copy
import re
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from types import SimpleNamespace

import numpy as np
import pytest

from app.report_html import bars, factor_values, nice_ticks, render, scatter
from kinematics.diagnosis import DiagnoseOptions, diagnose
from kinematics.poses import random_pose_set
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

SVG = "{http://www.w3.org/2000/svg}"
VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])


@pytest.fixture(scope="module")
def diag_hold(kr360):
    rng = np.random.default_rng(3)
    truth = draw_truth(kr360, effects_for(kr360, "rigid+joint_compliance@q3"), rng)
    q = random_pose_set(kr360, VOLUME, 140, np.radians(35), rng).q
    d = simulate(kr360, q, truth, rng, SimOptions()).data
    train, hold = d.subset(np.arange(80)), d.subset(np.arange(80, d.n_poses))
    return diagnose(kr360, train, hold, "rigid", DiagnoseOptions(max_steps=2)), hold


@pytest.fixture(scope="module")
def page(diag_hold):
    diag, hold = diag_hold
    return render(diag, hold, "Diagnosis – kr360 test cell")


def svgs(page: str) -> list[ET.Element]:
    return [ET.fromstring(m) for m in re.findall(r"<svg\b.*?</svg>", page, flags=re.S)]


def text_extent(t: ET.Element) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) of a text element from its position, anchor, font size and an estimated glyph width
    (0.6 em, a typical sans-serif average), rotation by ±90° about a point included."""
    x, y, size = float(t.get("x", 0)), float(t.get("y", 0)), float(t.get("font-size", 11))
    w = 0.6 * size * len("".join(t.itertext()))
    anchor = t.get("text-anchor", "start")
    a0 = {"start": 0.0, "middle": -0.5, "end": -1.0}[anchor] * w
    rot = re.match(r"rotate\((-?90)\s+([-\d.]+)\s+([-\d.]+)\)", t.get("transform", ""))
    if rot is None:
        return x + a0, x + a0 + w, y - 0.8 * size, y + 0.25 * size
    assert (float(rot.group(2)), float(rot.group(3))) == (x, y), "rotation about the text's own anchor"
    # rotate(-90): the text runs upwards from (x, y); its glyphs lie left of x.
    return x - 0.8 * size, x + 0.25 * size, y - a0 - w, y - a0


def assert_no_clipped_text(svg: ET.Element) -> int:
    _, _, W, H = (float(v) for v in svg.get("viewBox", "").split())
    n = 0
    for t in svg.iter(f"{SVG}text"):
        label = "".join(t.itertext())
        x0, x1, y0, y1 = text_extent(t)
        assert 0 <= x0 and x1 <= W and 0 <= y0 and y1 <= H, \
            f"text {label!r} at x {x0:.1f}…{x1:.1f}, y {y0:.1f}…{y1:.1f} outside the view box {W:g} × {H:g}"
        n += 1
    return n


class Tables(HTMLParser):
    """The page's tables as lists of rows of cell texts, and every tag seen."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self.tags: set[str] = set()
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def parse(page: str) -> Tables:
    p = Tables()
    p.feed(page)
    return p


def test_no_svg_label_leaves_its_view_box(page):
    charts = svgs(page)
    assert len(charts) >= 5  # how far, where, which, residuals before/after
    assert sum(assert_no_clipped_text(s) for s in charts) > 50


def test_the_checker_catches_a_clipped_label():
    bad = ET.fromstring('<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 100 40">'
                        '<text x="95" y="20" font-size="10">0.1016 mm</text></svg>')
    with pytest.raises(AssertionError, match="outside the view box"):
        assert_no_clipped_text(bad)
    left = ET.fromstring('<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 300 40">'
                         '<text x="20" y="20" font-size="10" text-anchor="end">q2: gravity torque</text></svg>')
    with pytest.raises(AssertionError):
        assert_no_clipped_text(left)


def test_longest_bar_keeps_its_value_and_long_labels_fit():
    labels = ["current model: rigid+joint_compliance@q2+link_compliance@q3", "+ joint_harmonic@q4 (orders=7)"]
    svg = bars("Held-out RMS [mm]", labels, [123.4567, 0.0123], line=0.05, line_label="noise floor")
    el = ET.fromstring(svg)
    assert_no_clipped_text(el)
    texts = ["".join(t.itertext()) for t in el.iter(f"{SVG}text")]
    assert "123.4567 mm" in texts and labels[0] in texts
    sc = scatter("against q2", "q2 [deg]", "residual [mm]", np.linspace(-170, 170, 50),
                 [(a, np.linspace(-1234.5, 1234.5, 50)) for a in "xyz"])
    assert_no_clipped_text(ET.fromstring(sc))


def test_steps_and_where_are_tables_not_json(page, diag_hold):
    rep = diag_hold[0].report
    assert "<pre" not in page and "\\u" not in page and '{"' not in page and "': " not in page
    tables = parse(page).tables
    steps = next(t for t in tables if t[0][:3] == ["step", "effect", "location"])
    assert len(steps) - 1 == len(rep["steps"]) >= 1
    assert steps[1][1:3] == [rep["steps"][0]["effect"], rep["steps"][0]["location"]]
    where = next(t for t in tables if t[0] == ["factor", "what", "strength [%]", "p"])
    assert len(where) - 1 == len(rep["where"])
    assert where[1][:2] == [rep["where"][0]["factor"], rep["where"][0]["what"]]
    dashed = [w["what"] for w in rep["where"] if "–" in w["what"]]
    assert dashed and all(w in page for w in dashed)  # the en dash itself, not an escape
    assert "Diagnosis – kr360 test cell" in page


def test_parameter_table_lists_every_parameter(page, diag_hold):
    recs = diag_hold[0].model.registry.to_records()
    table = next(t for t in parse(page).tables if t[0][:2] == ["parameter", "value"])
    assert [r[0] for r in table[1:]] == [r["name"] for r in recs]
    for row, r in zip(table[1:], recs, strict=True):
        assert row[-1] == ("fitted" if r["active"] else "fixed") and row[4] == r["unit"]
        assert float(row[1]) == pytest.approx(r["value"], abs=1e-3)
        assert (row[3] != "") == (r["sigma"] is not None)


def test_self_contained_and_printable(page):
    tags = parse(page).tags
    assert not tags & {"script", "img", "link", "iframe", "object"}
    assert "http" not in page.replace("http://www.w3.org/2000/svg", "") and "url(" not in page
    assert "@media print" in page and "@page" in page and "break-inside:avoid" in page


def test_joint_axes_in_deg_for_revolute_and_mm_for_prismatic(kr360, tiago):
    hold = SimpleNamespace(obs_pose=np.array([0, 0, 1]), q=np.array([[0.5] + [np.pi / 2] * 7] * 2),
                           time_s=None, temp_c=None)
    x, label = factor_values("torso_lift_joint", hold, tiago)
    assert label == "torso_lift_joint [mm]" and x == pytest.approx([500.0] * 3)
    x, label = factor_values("arm_1_joint", hold, tiago)
    assert label == "arm_1_joint [deg]" and x == pytest.approx([90.0] * 3)
    hk = SimpleNamespace(obs_pose=np.array([0]), q=np.array([[1.5] + [0.1] * 6]), time_s=None, temp_c=None)
    assert factor_values("e1", hk, kr360)[1] == "e1 [mm]" and factor_values("q2", hk, kr360)[1] == "q2 [deg]"
    assert factor_values("region", hk, kr360) is None


def test_remaining_breakdown_shown_when_the_report_has_it(diag_hold, page):
    from kinematics.breakdown import remaining_breakdown
    from kinematics.residuals import residuals

    diag, hold = diag_hold
    assert "What the remaining gap is made of" in page  # the diagnosis gives it
    bare = copy.copy(diag)
    bare.report = copy.deepcopy(diag.report)
    del bare.report["verdict"]["remaining_breakdown"]
    assert "What the remaining gap is made of" not in render(bare, hold, "without breakdown")
    robot = diag.model.robot
    e = residuals(diag.model, hold, jacobian=False).r.reshape(-1, 3)
    br = remaining_breakdown(hold, e, diag.report["noise_sigma_axis_mm"] / 1000,
                             np.array([j.kind == "revolute" for j in robot.joints]))
    br["pose_dependent_where"] = br["pose_dependent_where"] or [
        {"factor": "q2", "share": 0.4, "unit": "deg", "range": [10.0, 25.0], "range_rms_mm": 0.05}]
    d2 = copy.copy(diag)
    d2.report = copy.deepcopy(diag.report)
    d2.report["verdict"]["remaining_breakdown"] = br
    out = render(d2, hold, "with breakdown")
    tables = parse(out).tables
    table = next(t for t in tables if t[0] == ["source", "RMS [mm]"])
    expect = {"measurement noise": "noise_mm", "repeatability": "repeatability_mm",
              "time / temperature (upper bound)": "time_temperature_mm", "pose-dependent": "pose_dependent_mm",
              "other": "other_mm"}
    assert [r[0] for r in table[1:]] == list(expect)
    for lab, val in table[1:]:
        x = br[expect[lab]]
        assert val == ("– (no repeated poses)" if x is None else f"{x:.4f}")
    w = br["pose_dependent_where"][0]
    where = next(t for t in tables if t[0][0] == "joint")
    a, _, b, unit = where[1][2].split(" ")
    span = abs(w["range"][1] - w["range"][0])
    assert where[1][0] == w["factor"] and unit == w["unit"]
    assert [float(a), float(b)] == pytest.approx(w["range"], abs=span / 20 + 1e-12)  # resolved to a tenth of it
    assert f"{br['remaining_rms_mm']:.4f} mm held-out RMS left" in out
    for s in svgs(out):
        assert_no_clipped_text(s)


def test_nice_ticks():
    assert nice_ticks(-0.17, 0.17, 4) == [-0.1, 0.0, 0.1]
    assert nice_ticks(-0.17, 0.17, 8) == [-0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 0.15]
    assert nice_ticks(0, 4000, 5) == [0, 1000, 2000, 3000, 4000]
    assert nice_ticks(3, 3) == [3]


def test_says_which_data_each_figure_comes_from(diag_hold, page):
    """Review of issue 10: the page named the training file only (a C -> D report read as if D played no part), gave
    the held-out figures of each step but not the cross-validated ones that chose it, and left out the verdict's
    sentence and REPORT.json's ``sources``."""
    diag, hold = diag_hold
    rep = diag.report
    steps = next(t for t in parse(page).tables if t[0][:3] == ["step", "effect", "location"])
    head = steps[0]
    assert "cross-validated before [mm]" in head and "held-out after [mm]" in head
    s = rep["steps"][0]
    row = dict(zip(head, steps[1], strict=True))
    assert row["cross-validated before [mm]"] == f"{s['cv_rms_mm_before']:.4f}"
    assert row["cross-validated after [mm]"] == f"{s['cv_rms_mm_after']:.4f}"
    assert row["held-out after [mm]"] == f"{s['holdout_rms_mm_after']:.4f}"
    for text in rep["sources"].values():
        assert text in page
    assert rep["verdict"]["remaining_text"] in page
    cands = next(t for t in parse(page).tables if t[0][0] == "candidate")
    assert cands[0][:3] == ["candidate", "cross-validated RMS [mm]", "held-out RMS [mm]"]
    assert cands[1][1] == f"{rep['candidates'][0]['cv_rms_mm']:.4f}"
    d2 = copy.copy(diag)
    d2.report = copy.deepcopy(rep)
    d2.report["holdout_file"] = "<b>series_D.csv</b>"
    d2.report["data"]["holdout_tracker"] = "refit"
    out = render(d2, hold, "C -> D")
    kv = {r[0]: r[1] for r in parse(out).tables[0] if len(r) == 2}
    assert kv["held-out data"] == "<b>series_D.csv</b> (its tracker frame fitted again on it)"
    assert "<b>series_D" not in out  # escaped
    d2.report.pop("holdout_file")
    d2.report["holdout_pose_ids"] = ["1", "2"]
    kv = {r[0]: r[1] for r in parse(render(d2, hold, "split")).tables[0] if len(r) == 2}
    assert kv["held-out data"].startswith("a seeded part of the file's poses")


def test_a_verdict_warning_is_shown_escaped(diag_hold):
    """A diagnosis whose added effects raise the held-out RMS says so in the verdict box (the warning from
    REPORT.json ``verdict.warning``), escaped like everything from the report."""
    diag, hold = diag_hold
    d2 = copy.copy(diag)
    d2.report = copy.deepcopy(diag.report)
    d2.report["verdict"]["warning"] = "the added effects raise the held-out RMS <script>x</script>"
    out = render(d2, hold, "warned")
    assert "<b>Warning:</b> the added effects raise the held-out RMS &lt;script&gt;" in out
    assert "<script>x" not in out
    assert "Warning:" not in render(diag, hold, "plain") or "warning" in diag.report["verdict"]
