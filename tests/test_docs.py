"""The documentation site (issue 26): its reference is generated from the code (docs/hooks.py) and names every CLI
flag and REST route; the files' documented keys are the keys written; the bench scripts write JSON the benchmarks
page renders; `cockpit --version`; the hand-written pages carry no lab notebook (times, loads, commit hashes)."""

from __future__ import annotations

import importlib.util
import json
import re
import runpy
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"


def _hooks():
    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


hooks = _hooks()


def _sections(markdown: str) -> dict[str, str]:
    """``## heading`` → its text."""
    parts = re.split(r"^## (.+)$", markdown, flags=re.M)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts), 2)}


def test_the_cli_reference_names_every_subcommand_and_flag():
    from app.cli import build_parser

    parser = build_parser()
    sections = _sections(hooks.cli_reference(parser))
    flags = hooks.cli_flags(parser)
    assert {"robots", "simulate", "predict", "poses", "calibrate", "compensate", "diagnose", "study", "fleet",
            "serve", "export"} <= set(flags)
    missing = [f"cockpit {cmd} {flag}" for cmd, fl in flags.items() for flag in fl
               if f"cockpit {cmd}" not in sections or not re.search(rf"`[^`]*{re.escape(flag)}\b[^`]*`",
                                                                     sections[f"cockpit {cmd}"])]
    assert missing == []
    assert "--holdout-tracker" in flags["calibrate"] and "--port" in flags["serve"]
    assert "| `--holdout-tracker` | `same|refit` | `same` |" in sections["cockpit calibrate"].replace("\\|", "|")


def test_the_rest_reference_names_every_route():
    doc = hooks.openapi_document()
    text = hooks.rest_reference(doc)
    routes = hooks.rest_routes(doc)
    assert len(routes) > 25 and ("GET", "/api/health") in routes and ("DELETE", "/api/robots/{name}") in routes
    missing = [f"{m} {p}" for m, p in routes if f"\n## {m} {p}\n" not in text]
    assert missing == []
    sections = _sections(text)
    schemas = doc["components"]["schemas"]
    fields = [(f"{m.upper()} {p}", name) for p, ops in doc["paths"].items() for m, op in ops.items()
              for c in op.get("requestBody", {}).get("content", {}).values() if "$ref" in c.get("schema", {})
              for name in schemas[c["schema"]["$ref"].rsplit("/", 1)[-1]].get("properties", {})]
    assert ("POST /api/posesets", "volume") in fields
    assert [f for f in fields if f"| `{f[1]}` |" not in sections[f[0]]] == []


def test_the_reference_pages_hold_their_generated_parts():
    for page, name in (("reference/cli.md", "cli"), ("reference/rest.md", "rest"), ("reference/effects.md", "effects"),
                       ("reference/schemas.md", "schemas"), ("benchmarks.md", "benchmarks")):
        assert f"<!-- generated: {name} -->" in (DOCS / page).read_text(), page
    conf = (REPO / "mkdocs.yml").read_text()
    assert "hooks:\n  - docs/hooks.py" in conf and "font: false" in conf
    out = hooks.on_page_markdown("a\n<!-- generated: effects -->\nb", None, None, None)
    from kinematics.effects import docs_table

    assert docs_table() in out and "<!-- generated" not in out


def _keys_match(doc: dict, keys: dict, optional: frozenset) -> None:
    assert set(doc) <= set(keys), f"written but not documented: {sorted(set(doc) - set(keys))}"
    assert set(keys) - set(optional) <= set(doc), f"documented but not written: {sorted(set(keys) - optional - set(doc))}"


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """The files the commands write on a small simulated rigid cell (in this process)."""
    from app.cli import main

    d = tmp_path_factory.mktemp("written")
    m, t, p, r, s, g = (str(d / n) for n in ("m.csv", "t.json", "p.json", "r.json", "s.json", "d.json"))
    assert main(["simulate", "--poses", "30", "--effects", "rigid", "--seed", "1", "--out", m, "--truth", t]) == 0
    assert main(["calibrate", m, "--model", "rigid", "--out", p, "--report", r]) == 0
    assert main(["diagnose", m, "--model", "rigid", "--out", g, "--max-steps", "1"]) == 0
    assert main(["study", "--volume", "0,1500,300,4000,3200,2300", "--count", "30", "--method", "random",
                 "--model", "rigid", "--truth", "rigid", "--runs", "2", "--seed", "0", "--grid", "2,2,2",
                 "--out", s]) == 0
    return {k: json.loads(Path(v).read_text()) for k, v in (("truth", t), ("params", p), ("report", r),
                                                             ("diagnosis", g), ("study", s))}


def test_the_written_files_have_the_documented_keys(written):
    schemas = hooks.schemas()
    _, keys, optional = schemas["PARAMS.json"]
    _keys_match(written["params"], keys, optional)
    _keys_match(written["truth"], keys, optional)
    assert written["truth"]["truth"] is True and "calibration" in written["params"]
    for name, doc in (("REPORT.json (calibrate)", "report"), ("REPORT.json (diagnose)", "diagnosis"),
                      ("STUDY.json", "study")):
        _, keys, optional = schemas[name]
        _keys_match(written[doc], keys, optional)
    text = hooks.schemas_reference()
    assert "| `tcp_uncertainty` |" in text and "| `holdout` (where it applies) |" in text


def test_the_version_flag(capsys, monkeypatch):
    from app.cli import main, version

    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out == f"cockpit {pyproject}\n"
    import importlib.metadata

    def not_installed(name: str) -> str:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    assert version() == pyproject  # a source tree that is not installed: pyproject's


def test_a_bench_writes_json_and_the_page_renders_it(tmp_path, monkeypatch, capsys):
    out = tmp_path / "model.json"
    monkeypatch.setattr(sys, "argv", ["bench/model.py", "--poses", "12", "--repeat", "1", "--json", str(out)])
    runpy.run_path(str(REPO / "bench" / "model.py"), run_name="__main__")
    printed = capsys.readouterr().out
    run = json.loads(out.read_text())
    assert run["bench"] == "model" and run["format"] == "accurate-robot-cockpit/bench/1"
    import subprocess

    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", run["date"]) and run["commit"] == (head.strip() or "unknown")
    assert run["machine"]["cores"] >= 1 and run["machine"]["cpu"]
    assert len(run["load"]["start"]) == 3 and len(run["load"]["end"]) == 3
    assert "\n".join(run["output"]) == printed.rstrip("\n")  # what it printed, line for line
    assert {f["name"] for f in run["figures"]} >= {"seed: batched evaluation", "full: evaluate kept tape"}
    page = hooks.benchmarks_reference(tmp_path)
    sections = _sections(page)
    seed = next(f for f in run["figures"] if f["name"] == "seed: batched evaluation")
    assert f"| seed: batched evaluation | {seed['value']:.6g} | ms |" in sections["model"]
    assert run["commit"] in sections["model"]
    assert "Not yet run — `python bench/calibration.py --json docs/bench/calibration.json`" in sections["calibration"]


def test_every_bench_script_has_the_json_flag():
    for script in hooks.bench_scripts():
        src = script.read_text()
        assert "benchjson.add_flag(" in src and "benchjson.recording(" in src, script.name


LAB_NOTEBOOK = [
    (re.compile(r"\b\d{1,2}:\d\d(?:[–-]\d{1,2}:\d\d)? UTC\b"), "a time of day"),
    (re.compile(r"\bload [~≈]?\d|\bat load\b|\(load\b"), "a machine load"),
    (re.compile(r"(?<![\w/.-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,12}(?![\w-])"), "a commit hash"),
]


def _lab_notebook(text: str) -> list[str]:
    return [f"{what}: {m.group(0)!r}" for rx, what in LAB_NOTEBOOK for m in rx.finditer(text)]


def test_the_check_finds_a_lab_notebook():
    assert _lab_notebook("at 03:24 UTC, c6f2a16, load 5.8") == ["a time of day: '03:24 UTC'",
                                                               "a machine load: 'load 5'", "a commit hash: 'c6f2a16'"]
    assert _lab_notebook("0.496 → 0.095 mm, 2,773 poses, seed 1, 1e-12") == []


def test_the_pages_and_the_readme_carry_no_lab_notebook():
    pages = [p for p in DOCS.rglob("*.md")]
    found = {str(p.relative_to(REPO)): f for p in [*pages, REPO / "README.md"] if (f := _lab_notebook(p.read_text()))}
    assert found == {}
    assert len((REPO / "README.md").read_text().splitlines()) <= 250


@pytest.mark.slow
def test_the_site_builds_strict_and_offline(tmp_path):
    """`mkdocs build --strict` (what CI runs: a broken link, a missing page or a failing generator fails it), and the
    site loads nothing from elsewhere (no web font, no CDN, no analytics)."""
    import os
    import subprocess

    site = tmp_path / "site"
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)], cwd=REPO,
                         capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"}, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    pages = list(site.rglob("*.html"))
    assert len(pages) > 20
    remote = re.compile(r"""(?:src|href)=["'](?:https?:)?//(?!127\.0\.0\.1|localhost)[^"']+["']""")
    loads = {str(p.relative_to(site)): remote.findall(p.read_text(encoding="utf-8")) for p in pages}
    assert {k: v for k, v in loads.items() if v} == {}
    cli = (site / "reference" / "cli" / "index.html").read_text(encoding="utf-8")
    assert "--holdout-tracker" in cli and "cockpit calibrate" in cli
    assert (site / "img" / "cockpit.png").is_file()
