"""Code layout (issue 9): every function in kinematics/ and app/ stays under 80 lines."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 80


def long_functions(paths: list[Path], root: Path = ROOT, limit: int = MAX_LINES) -> list[str]:
    """``file:line name (n lines)`` of every function (nested ones too) longer than ``limit`` lines."""
    out = []
    for p in paths:
        for n in ast.walk(ast.parse(p.read_text(encoding="utf-8"), str(p))):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = (n.end_lineno or n.lineno) - n.lineno + 1
                if length > limit:
                    out.append(f"{p.relative_to(root)}:{n.lineno} {n.name} ({length} lines)")
    return out


def test_no_function_over_80_lines() -> None:
    paths = sorted([*(ROOT / "kinematics").rglob("*.py"), *(ROOT / "app").rglob("*.py")])
    assert len(paths) > 10
    assert long_functions(paths) == [], "split these into well-named helpers"


MAX_MODULE_LINES = 600
COMPILED_KERNELS = {"tape_kernel.py"}


def test_no_library_module_over_600_lines() -> None:
    """A newcomer finds the room to enter: no module of kinematics/ over 600 lines, but the compiled kernel."""
    long = {str(p.relative_to(ROOT)): n for p in (ROOT / "kinematics").rglob("*.py") if p.name not in COMPILED_KERNELS
            and (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES}
    assert long == {}, "split these modules by what they do"


def test_the_check_sees_a_long_function(tmp_path: Path) -> None:
    f = tmp_path / "long.py"
    f.write_text("def f():\n" + "    x = 1\n" * 80 + "\n\ndef g():\n    return 1\n")
    assert long_functions([f], tmp_path) == ["long.py:1 f (81 lines)"]


def test_the_layout_page_names_every_module() -> None:
    layout = (ROOT / "docs" / "reference" / "layout.md").read_text(encoding="utf-8")  # the site's "Code layout"
    folders = ("kinematics", "kinematics/effects", "kinematics/diagnosis", "app", "app/cli", "app/routes", "app/scene")
    files = [p for d in folders for p in (ROOT / d).glob("*.py")
             if p.name != "__init__.py" or d == "kinematics/effects"]
    files += [p for p in (ROOT / "static").iterdir() if p.suffix in (".html", ".js", ".css")]
    missing = [str(p.relative_to(ROOT)) for p in files if f"`{p.name}`" not in layout]
    assert missing == [], "name these modules in the layout table of docs/reference/layout.md"


def test_every_package_is_installed() -> None:
    """`pip install .` ships every package (a missing one breaks `cockpit serve` outside the repository)."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for top in ("kinematics", "app")
             for p in (ROOT / top).rglob("__init__.py")}
    assert found <= listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"
