"""Model specs: the grammar, presets, typed options, error messages; the vocabulary's one home per effect."""

import json
import re
from pathlib import Path

import pytest

from kinematics.effects import REGISTRY, docs_table
from kinematics.effects.harmonics import HarmonicOptions
from kinematics.errors import SpecError
from kinematics.model import FlexibleModel
from kinematics.spec import EFFECTS, make_instance, parse_spec, parse_spec_file

REPO = Path(__file__).resolve().parents[1]


def test_spec_errors_name_what_is_valid(kr360):
    with pytest.raises(SpecError, match="link_geometry cannot sit at 'e1' on kr360-rail: valid locations are q1"):
        parse_spec(kr360, "link_geometry@e1")
    with pytest.raises(SpecError, match="option 'order' is not known for joint_harmonic \\(options: orders\\)"):
        parse_spec(kr360, "joint_harmonic@q2(order=3)")
    with pytest.raises(SpecError, match="harmonic orders start at 2"):
        parse_spec(kr360, "joint_harmonic@q2(orders=1,2)")
    with pytest.raises(SpecError, match="knots must be one whole number ≥ 2"):
        parse_spec(kr360, "joint_error_map@q2(knots=1)")
    with pytest.raises(SpecError, match="component 'w' is not one of x, y, z, rx, ry, rz"):
        parse_spec(kr360, "rail_straightness(components=y,w)")
    with pytest.raises(SpecError, match="entry 'tx_qq' is not DEFLECTION_WRENCH"):
        parse_spec(kr360, "link_compliance@q2(entries=tx_qq)")
    with pytest.raises(SpecError, match="unknown effect 'joint_wobble': effects are tracker_frame, smr_offset"):
        parse_spec(kr360, "rigid+joint_wobble")
    insts = parse_spec(kr360, "seed")
    labels = {i.label for i in insts}
    assert "joint_compliance@q2" in labels and "link_compliance@q1(entries=diag)" in labels
    assert "encoder_eccentricity@q6" in labels and "rail_geometry@e1" in labels


def test_options_are_parsed_once_into_typed_config(kr360):
    (inst,) = parse_spec(kr360, "joint_harmonic@q2(orders=5-7,30)")
    assert inst.config == HarmonicOptions((5, 6, 7, 30))
    assert inst.label == "joint_harmonic@q2(orders=5-7,30)"  # the text stays as written (PARAMS.json contract)
    model = FlexibleModel(kr360, [inst])
    assert model.registry.names == [f"joint_harmonic.q2.{f}{k}" for k in (5, 6, 7, 30) for f in ("sin", "cos")]
    assert make_instance("link_compliance", "q2").config.entries == tuple((i, i) for i in range(6))
    lc = parse_spec(kr360, "link_compliance@q3(entries=ry_my,rx_mx)")[0]
    assert FlexibleModel(kr360, [lc]).registry.names == ["link_compliance.q3.ry_my", "link_compliance.q3.rx_mx"]


def test_rotation_flag_and_units_come_from_the_effect(kr360):
    model = FlexibleModel(kr360, "full")
    for p, d in zip(model.registry.params, model.decls, strict=True):
        assert d.rotation == p.unit.startswith("deg"), p.name  # every angle, and nothing else, is shown in deg
    i = model.registry.index("joint_compliance.q2.c")
    assert model.registry.params[i].unit == "deg/(kN·m)" and model.decls[i].rotation


def test_a_spec_string_is_never_read_as_a_file(kr360, tmp_path, monkeypatch):
    # issue 11 #3: a request's model field was read as a JSON file when one existed by that name
    (tmp_path / "evil.json").write_text(json.dumps([{"effect": "tracker_frame"}]))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SpecError, match="spec item 'evil.json' is not EFFECT"):
        parse_spec(kr360, "evil.json")
    assert [i.label for i in parse_spec_file(kr360, tmp_path / "evil.json")] == ["tracker_frame@-"]


def test_json_spec_files(kr360, tmp_path):
    good = tmp_path / "spec.json"
    good.write_text(json.dumps({"effects": [{"effect": "joint_harmonic", "location": "q2", "options": {"orders": "2,3"}},
                                            {"effect": "joint_offset"}]}))
    labels = [i.label for i in parse_spec_file(kr360, good)]
    assert labels[0] == "joint_offset@e1" and "joint_harmonic@q2(orders=2,3)" in labels
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"effect": "link_geometry", "location": "e1"}]))
    with pytest.raises(SpecError, match=r"bad.json: link_geometry cannot sit at 'e1'"):
        parse_spec_file(kr360, bad)
    (tmp_path / "broken.json").write_text("[{")
    with pytest.raises(SpecError, match="broken.json: not valid JSON"):
        parse_spec_file(kr360, tmp_path / "broken.json")
    with pytest.raises(SpecError, match="missing.json: no such file"):
        parse_spec_file(kr360, tmp_path / "missing.json")


def test_readme_effects_table_is_the_registry():
    readme = (REPO / "README.md").read_text()
    assert docs_table() in readme
    assert [e.name for e in REGISTRY if not e.hidden] == list(EFFECTS)


def test_no_effect_name_is_a_string_branch_outside_its_own_module():
    # one home per effect (issue 9): outside kinematics/effects/<its module>.py, code names an effect through
    # its class (Effect.name), never as a string literal
    names = [e.name for e in REGISTRY]
    homes = {e.name: Path(type(e).__module__.replace(".", "/") + ".py") for e in REGISTRY}
    pattern = re.compile(r"""["']({})["']""".format("|".join(names)))
    cell_file = re.compile(r"""(cell\.get\(|\[)["']payload["']|["']payload["']: \{""")  # the cell file's section
    offenders = []
    for path in sorted([*(REPO / "kinematics").rglob("*.py"), *(REPO / "app").rglob("*.py")]):
        rel = path.relative_to(REPO)
        for n, line in enumerate(path.read_text().splitlines(), 1):
            for m in pattern.finditer(cell_file.sub("", line)):
                if rel != homes[m.group(1)]:
                    offenders.append(f"{rel}:{n}: {line.strip()}")
    assert not offenders, "\n".join(offenders)
