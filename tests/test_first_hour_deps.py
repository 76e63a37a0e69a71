"""The README's test command in a fresh venv (issue 22 #1): pyproject's test extras are bounded to versions that
work together (pytest 9.2.0 broke schemathesis 4.32.5: tests/test_api_fuzz.py died with "AttributeError: 'Function'
object has no attribute '_nodeid'"), requirements-test.lock pins a set inside those bounds, and .ci/run installs
the lock, runs the README's command, and tries the newest versions in a venv of their own without failing."""

from __future__ import annotations

import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]
LOCK = REPO / "requirements-test.lock"


def _project() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def _requirements() -> dict[str, Requirement]:
    p = _project()
    reqs = [Requirement(r) for r in p["dependencies"] + p["optional-dependencies"]["test"]]
    return {canonicalize_name(r.name): r for r in reqs}


def _lock() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            name, sep, version = line.partition("==")
            assert sep, f"{LOCK.name}: {line!r} is not pinned with =="
            pins[canonicalize_name(name)] = version
    return pins


def test_the_broken_pair_cannot_be_resolved():
    reqs = _requirements()
    assert not (reqs["pytest"].specifier.contains("9.2.0") and reqs["schemathesis"].specifier.contains("4.32.5"))
    for name in ("pytest", "schemathesis", "hypothesis", "ruff", "mypy", "httpx", "playwright", "pytest-xdist"):
        assert any(s.operator in ("<", "<=", "==", "~=") for s in reqs[name].specifier), f"{name} has no upper bound"


def test_the_lock_pins_every_requirement_within_the_bounds():
    pins = _lock()
    for name, req in _requirements().items():
        assert name in pins, f"{LOCK.name} does not pin {name}"
        assert req.specifier.contains(pins[name], prereleases=True), \
            f"{LOCK.name}: {name}=={pins[name]} is outside pyproject's {req}"


def test_ci_installs_the_lock_then_runs_the_readme_command_and_tries_the_newest_without_failing():
    ci = (REPO / ".ci" / "run").read_text()
    readme = (REPO / "README.md").read_text()
    command = "pip install '.[test]' && ruff check . && mypy && python -m pytest -q"
    assert command in readme and command in ci
    lock_at = ci.index("pip install -q -r requirements-test.lock")
    assert lock_at < ci.index(command)
    assert "pip install -q --no-deps ." in ci[lock_at:ci.index(command)]
    # under set -e a failure inside an && list (ruff, mypy) does not end the script: the line must end it itself
    assert command + " || exit 1\n" in ci
    tail = ci[ci.index(command):]
    assert "NEWEST VERSIONS BREAK" in tail and "newest >" in tail and "|| rc=$?" in tail  # reported, never fatal
