"""MkDocs hook: the documentation's generated parts, never typed.

A page holds a marker ``<!-- generated: NAME -->`` where its generated part goes; ``on_page_markdown`` replaces it
with ``GENERATORS[NAME]()``:

- ``cli``: every subcommand of ``cockpit`` with every flag, its default and help (from ``app.cli.build_parser()``);
- ``rest``: every path and method of the REST API with its summary, parameters and answers (from the FastAPI
  app's ``openapi()``);
- ``effects``: the effect vocabulary and each effect's options and defaults (from ``kinematics.effects.REGISTRY``);
- ``schemas``: the top-level keys of PARAMS.json, REPORT.json (calibrate, diagnose) and STUDY.json (from the
  documented dicts kept next to their writers; tests/test_docs.py checks written files against them);
- ``benchmarks``: the figures of ``docs/bench/*.json`` that the bench scripts write with ``--json OUT``.

The tests call the same functions (tests/test_docs.py), so what they check is what the site shows.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `mkdocs build` from a source tree: the product's packages beside the docs
    sys.path.insert(0, str(ROOT))
MARK = re.compile(r"<!-- generated: ([a-z_]+) -->")
BENCH = ROOT / "docs" / "bench"


def _cell(text: object) -> str:
    """Text for one cell of a markdown table."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _code(text: object) -> str:
    s = str(text)
    return f"`` {s} ``" if "`" in s else f"`{s}`"


# ---- the command line -------------------------------------------------------------------------------------------

def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, str, argparse.ArgumentParser]]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help or "" for a in sub._choices_actions}
    return [(name, helps.get(name, ""), p) for name, p in sub.choices.items()]


def _flag(a: argparse.Action) -> tuple[str, str, str, str]:
    """(flag, value, default, help) of one argument."""
    names = ", ".join(a.option_strings) if a.option_strings else a.metavar or a.dest
    if a.nargs == 0:
        value = ""
    elif a.choices is not None:
        value = "|".join(str(c) for c in a.choices)
    else:
        value = str(a.metavar or a.dest.upper())
    if a.required or not a.option_strings:
        default = "required"
    elif a.default in (None, False, argparse.SUPPRESS) or a.nargs == 0:
        default = ""
    else:
        default = str(a.default)
    return names, value, default, (a.help or "").replace("%(default)s", str(a.default))


def cli_flags(parser: argparse.ArgumentParser | None = None) -> dict[str, list[str]]:
    """Every subcommand and its flags (the option strings, ``-h`` aside): what the reference must name."""
    from app.cli import build_parser

    parser = parser or build_parser()
    return {name: [s for a in p._actions for s in a.option_strings if s not in ("-h", "--help")]
            for name, _, p in _subcommands(parser)}


def cli_reference(parser: argparse.ArgumentParser | None = None) -> str:
    """The ``cockpit`` command line, from its argparse parsers."""
    from app.cli import build_parser

    parser = parser or build_parser()
    top = [a for a in parser._actions if a.option_strings and "-h" not in a.option_strings]
    out = ["`cockpit [--version] COMMAND …` — " + _cell(parser.description or ""), ""]
    out += [f"- {_code(', '.join(a.option_strings))}: {_cell(a.help or '')}" for a in top]
    out += ["", "| command | what |", "|---|---|"]
    out += [f"| [`{name}`](#cockpit-{name}) | {_cell(what)} |" for name, what, _ in _subcommands(parser)]
    for name, what, p in _subcommands(parser):
        out += ["", f"## cockpit {name}", "", _cell(what) + ".", "", "```text", p.format_usage().strip(), "```", ""]
        rows = [_flag(a) for a in p._actions if "-h" not in a.option_strings]
        if rows:
            out += ["| flag | value | default | what |", "|---|---|---|---|"]
            out += [f"| {_code(f)} | {_code(v) if v else ''} | {_code(d) if d else ''} | {_cell(h)} |"
                    for f, v, d, h in rows]
    return "\n".join(out) + "\n"


# ---- the REST API -----------------------------------------------------------------------------------------------

def openapi_document() -> dict:
    """``/openapi.json`` of a headless server on a store of its own (a temporary folder, removed after)."""
    from app.server import Settings, create_app

    with tempfile.TemporaryDirectory() as d:
        app = create_app(Settings(data_dir=Path(d), headless=True))
        try:
            return app.openapi()
        finally:
            app.state.cockpit.close()


def rest_routes(doc: dict | None = None) -> list[tuple[str, str]]:
    """Every (METHOD, path) of the API."""
    doc = doc or openapi_document()
    return [(m.upper(), path) for path, ops in doc["paths"].items() for m in ops]


def _body(op: dict) -> str:
    content = op.get("requestBody", {}).get("content", {})
    out = []
    for kind, c in content.items():
        ref = c.get("schema", {}).get("$ref", "")
        out.append(f"{kind}" + (f" ({ref.rsplit('/', 1)[-1]})" if ref else ""))
    return "; ".join(out)


def _type(s: dict) -> str:
    """A JSON schema's type in a few words."""
    if "$ref" in s:
        return s["$ref"].rsplit("/", 1)[-1]
    if "anyOf" in s:
        return " or ".join(_type(x) for x in s["anyOf"])
    if s.get("type") == "array":
        n = s.get("minItems")
        return f"array of {_type(s.get('items', {}))}" + (f" ({n})" if n is not None and n == s.get("maxItems") else "")
    if "enum" in s:
        return " \\| ".join(f"`{v}`" for v in s["enum"])
    return str(s.get("type", "any"))


def _limits(s: dict) -> str:
    parts = [f"{k} {s[k]:g}" for k in ("minimum", "maximum") if isinstance(s.get(k), (int, float)) and abs(s[k]) < 1e15]
    if "pattern" in s:
        parts.append(f"`{s['pattern']}`")
    return ", ".join(parts)


def _fields(doc: dict, op: dict) -> list[str]:
    """The request body's fields (name, type, default, limits, description) from its component schema."""
    rows = []
    for c in op.get("requestBody", {}).get("content", {}).values():
        ref = c.get("schema", {}).get("$ref", "")
        schema = doc.get("components", {}).get("schemas", {}).get(ref.rsplit("/", 1)[-1], {}) if ref else {}
        required = set(schema.get("required", []))
        for name, s in schema.get("properties", {}).items():
            default = "required" if name in required else (json.dumps(s["default"]) if "default" in s else "")
            rows.append(f"| `{name}` | {_cell(_type(s))} | {_cell(default)} | {_cell(_limits(s))} | "
                        f"{_cell(s.get('description', ''))} |")
    return ["| field | type | default | limits | what |", "|---|---|---|---|---|", *rows, ""] if rows else []


def _answer(code: str, r: dict) -> str:
    refs = [c.get("schema", {}).get("$ref", "") for c in r.get("content", {}).values()]
    schema = next((ref.rsplit("/", 1)[-1] for ref in refs if ref), "")
    return f"{code} {_cell(r.get('description', ''))}" + (f" (`{schema}`)" if schema else "")


def rest_reference(doc: dict | None = None) -> str:
    """The REST API, from the app's OpenAPI document."""
    doc = doc or openapi_document()
    out = [_cell(doc["info"].get("description", "")), ""]
    out += ["| method | path | what |", "|---|---|---|"]
    out += [f"| {m.upper()} | [`{path}`](#{_anchor(m, path)}) | {_cell(op.get('summary', ''))} |"
            for path, ops in doc["paths"].items() for m, op in ops.items()]
    for path, ops in doc["paths"].items():
        for m, op in ops.items():
            out += ["", f"## {m.upper()} {path}", ""]
            if op.get("description"):
                out += [op["description"].strip(), ""]
            params = [p for p in op.get("parameters", []) if p["name"] not in ("authorization", "x-cockpit-token")]
            if params:
                out += ["| parameter | in | required | what |", "|---|---|---|---|"]
                out += [f"| `{p['name']}` | {p['in']} | {'yes' if p.get('required') else ''} | "
                        f"{_cell(p.get('description', p.get('schema', {}).get('title', '')))} |" for p in params]
                out += [""]
            if "requestBody" in op:
                out += [f"Body: {_cell(_body(op))}", "", *_fields(doc, op)]
            answers = ", ".join(_answer(code, r) for code, r in op["responses"].items())
            out += [f"Answers: {answers}."]
    return "\n".join(out) + "\n"


def _anchor(method: str, path: str) -> str:
    """The anchor MkDocs' toc extension gives the heading ``METHOD path``."""
    return re.sub(r"[^\w\- ]", "", f"{method} {path}".lower()).strip().replace(" ", "-")


# ---- the effect vocabulary --------------------------------------------------------------------------------------

def effects_reference() -> str:
    """The vocabulary from the registry: the table, then each effect's stage and options."""
    from kinematics.effects import REGISTRY, docs_table
    from kinematics.spec import PRESETS

    out = [docs_table(), "", "## Options and defaults", "",
           "| effect | stage | options (default) | where it may sit |", "|---|---|---|---|"]
    for e in REGISTRY:
        if e.hidden:
            continue
        opts = ", ".join(f"`{k}={v}`" for k, v in e.defaults.items()) or "none"
        out.append(f"| `{e.name}` | {e.stage} | {opts} | {_cell(e.locations_doc)} |")
    out += ["", "## Presets", "", "What each preset holds on the default robot (`kr360-rail`; on another robot the "
            "same rule at its joints):", "", "| preset | effects at locations |", "|---|---|"]
    out += [f"| `{name}` | {_cell(_preset(name))} |" for name in PRESETS]
    return "\n".join(out) + "\n"


def _preset(name: str) -> str:
    from kinematics.robot import load_robot
    from kinematics.spec import preset

    where: dict[str, list[str]] = {}
    for inst in preset(load_robot("kr360-rail"), name):
        where.setdefault(inst.effect, []).append(inst.location)
    return "; ".join(f"`{e}`@{','.join(locs)}" for e, locs in where.items())


# ---- the file schemas -------------------------------------------------------------------------------------------

def schemas() -> dict[str, tuple[str, dict[str, str], frozenset[str]]]:
    """Each file: (who writes it, its documented top-level keys, those written only where they apply)."""
    from app.cli import calibrate as cli_calibrate
    from app.cli import diagnose as cli_diagnose
    from kinematics import params_io, study
    from kinematics.diagnosis import verdict

    return {
        "PARAMS.json": ("`cockpit calibrate --out`, `cockpit diagnose --params-out`, `cockpit simulate --truth`, "
                        "the server's `…/params` exports (kinematics/params_io.py `params_document`)",
                        params_io.PARAMS_KEYS, params_io.PARAMS_OPTIONAL),
        "REPORT.json (calibrate)": ("`cockpit calibrate --report`, `GET /api/calibrations/{id}/report` "
                                    "(kinematics/calibrate.py, app/cli/calibrate.py)",
                                    cli_calibrate.REPORT_FILE_KEYS, cli_calibrate.REPORT_FILE_OPTIONAL),
        "REPORT.json (diagnose)": ("`cockpit diagnose --out`, `GET /api/diagnoses/{id}/report` "
                                   "(kinematics/diagnosis/verdict.py, app/cli/diagnose.py)",
                                   {**verdict.REPORT_KEYS, **cli_diagnose.REPORT_FILE_KEYS},
                                   cli_diagnose.REPORT_FILE_OPTIONAL),
        "STUDY.json": ("`cockpit study --out`, `GET /api/studies/{id}/report` (kinematics/study.py `run_study`)",
                       study.STUDY_KEYS, frozenset()),
    }


def schemas_reference() -> str:
    out = []
    for name, (writer, keys, optional) in schemas().items():
        out += [f"## {name}", "", f"Written by {writer}.", "", "| key | what |", "|---|---|"]
        out += [f"| `{k}`{' (where it applies)' if k in optional else ''} | {_cell(v)} |" for k, v in keys.items()]
        out += [""]
    return "\n".join(out)


# ---- benchmarks -------------------------------------------------------------------------------------------------

def bench_scripts() -> list[Path]:
    """The bench scripts (their shared helper aside)."""
    return sorted(p for p in (ROOT / "bench").glob("*.py") if p.name != "benchjson.py")


def _first_line(path: Path) -> str:
    import ast

    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    return doc.strip().split("\n\n")[0].replace("\n", " ")


def _load(run: dict) -> str:
    a, b = run.get("load", {}).get("start"), run.get("load", {}).get("end")
    return " / ".join(f"{x[0]:.2f}" if x else "?" for x in (a, b))


def _run(run: dict, source: str) -> list[str]:
    m = run.get("machine", {})
    out = [f"`{_cell(run.get('command', ''))}` — from `{source}`", "",
           "| date (UTC) | commit | machine | load (1 min) at start / end | wall time |", "|---|---|---|---|---|",
           f"| {run.get('date', '?')} | `{run.get('commit', '?')}`{' (+ local changes)' if run.get('dirty') else ''}"
           f" | {_cell(m.get('cpu', '?'))}, {m.get('cores', '?')} cores | {_load(run)} | "
           f"{run.get('wall_time_s', 0):.1f} s |", ""]
    if run.get("figures"):
        out += ["| figure | value | unit | aim |", "|---|---|---|---|"]
        out += [f"| {_cell(f['name'])} | {_value(f)} | {_cell(f.get('unit', ''))} | {_cell(f.get('aim') or '')} |"
                for f in run["figures"]]
        out += [""]
    out += ["What it printed:", "", "```text", *run.get("output", []), "```", ""]
    return out


def _value(f: dict) -> str:
    v = f.get("value")
    return f"{v:.6g}" if isinstance(v, (int, float)) else _cell(v)


def _aims(folder: Path) -> list[str]:
    """One table of every recorded figure that has an aim, across the runs."""
    rows = []
    for script in bench_scripts():
        for path in sorted(folder.glob(f"{script.stem}.json")) + sorted(folder.glob(f"{script.stem}-*.json")):
            run = json.loads(path.read_text(encoding="utf-8"))
            rows += [f"| [{script.stem}](#{script.stem}) | {_cell(f['name'])} | {_value(f)} {_cell(f.get('unit', ''))} | "
                     f"{_cell(f['aim'])} | {run.get('date', '?')[:10]} | {_load(run)} |"
                     for f in run.get("figures", []) if f.get("aim")]
    if not rows:
        return []
    return ["## Figures with an aim", "", "| bench | figure | value | aim | date | load at start / end |",
            "|---|---|---|---|---|---|", *rows, ""]


def benchmarks_reference(folder: Path = BENCH) -> str:
    out = _aims(folder)
    for script in bench_scripts():
        name = script.stem
        out += [f"## {name}", "", _cell(_first_line(script)), ""]
        runs = sorted(folder.glob(f"{name}.json")) + sorted(folder.glob(f"{name}-*.json"))
        if not runs:
            out += [f"Not yet run — `python bench/{name}.py --json docs/bench/{name}.json`.", ""]
        for path in runs:
            out += _run(json.loads(path.read_text(encoding="utf-8")), f"docs/bench/{path.name}")
    return "\n".join(out)


GENERATORS = {"cli": cli_reference, "rest": rest_reference, "effects": effects_reference,
              "schemas": schemas_reference, "benchmarks": benchmarks_reference}


def on_page_markdown(markdown: str, page: object, config: object, files: object, **_: object) -> str:
    """MkDocs' hook: each marker becomes its generated part."""
    return MARK.sub(lambda m: GENERATORS[m.group(1)](), markdown)
