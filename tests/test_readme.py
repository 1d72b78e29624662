"""The README's test command is the one .ci/run calls, and it installs the pinned versions."""

from __future__ import annotations

import re
import sys
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    first_screen = text.split("\n## ", 3)
    blocks = re.findall(r"```sh\n(.*?)\n```", "\n## ".join(first_screen[:3]), flags=re.S)
    return [b.strip() for b in blocks]


def _lines(text: str) -> list[str]:
    return [ln.strip() for ln in text.splitlines() if ln.strip()]


def test_readme_first_screen_has_two_commands() -> None:
    cmds = _readme_commands()
    assert len(cmds) == 2, cmds
    assert "ddmr demo" in cmds[0]
    assert "pytest" in cmds[1]


def test_ci_runs_readme_test_command() -> None:
    """Every line of the README's test block is a line of .ci/run, in the same order (one
    line today: the install and the pytest run joined by &&)."""
    test_lines = _lines(_readme_commands()[1])
    ci_lines = _lines((ROOT / ".ci/run").read_text())
    assert test_lines
    missing = [ln for ln in test_lines if ln not in ci_lines]
    assert not missing, f"README test command lines not in .ci/run: {missing}"
    at = [ci_lines.index(ln) for ln in test_lines]
    assert at == sorted(at)


def test_readme_test_command_installs_with_the_constraints() -> None:
    installs = [ln for ln in _lines(_readme_commands()[1]) if "pip install" in ln]
    assert installs and all("-c constraints.txt" in ln for ln in installs), installs


def _pins() -> dict[str, str]:
    pins: dict[str, str] = {}
    for ln in _lines((ROOT / "constraints.txt").read_text()):
        if ln.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([0-9][A-Za-z0-9.+!-]*)", ln)
        assert m, f"constraints.txt: {ln!r} is not name==version"
        name = canonicalize_name(m[1])
        assert name not in pins, f"constraints.txt: {name} pinned twice"
        pins[name] = m[2]
    return pins


def test_every_dependency_pyproject_names_is_pinned() -> None:
    """Each requirement of the package and of its `test` and `fast` extras that applies on
    this Python has an exact pin (the closure below them is pinned too, by the freeze the
    file's header describes; this catches a dependency added without one)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [*project["dependencies"], *project["optional-dependencies"]["test"],
            *project["optional-dependencies"]["fast"]]
    pins = _pins()
    for text in reqs:
        req = Requirement(text)
        if req.marker is not None and not req.marker.evaluate():
            continue
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} (pyproject.toml) has no pin in constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), (req, pins[name])
    for tool in ("mypy", "ruff", "cantools", "python-can", "numpy", "numba", "llvmlite"):
        assert tool in pins  # the ones whose verdicts and outputs the tests compare (header)
