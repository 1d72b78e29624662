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


def test_readme_first_screen_has_two_commands() -> None:
    cmds = _readme_commands()
    assert len(cmds) == 2, cmds
    assert "ddmr demo" in cmds[0]
    assert "pytest" in cmds[1]


def _ci_lines() -> list[str]:
    return [ln.strip() for ln in (ROOT / ".ci/run").read_text().splitlines()]


def test_ci_runs_readme_test_command() -> None:
    """CI runs the README's install as it is, and its test command inside the
    loopback-only namespace (`lo_only`): the same command, with no network."""
    install, sep, tests = _readme_commands()[1].rpartition(" && ")
    assert sep and "pip install" in install and "pytest" in tests
    ci = _ci_lines()
    assert install in ci
    assert f"lo_only {tests}" in ci
    assert ci.index(install) < ci.index(f"lo_only {tests}")


def test_every_ci_test_pass_is_in_the_namespace() -> None:
    ci = _ci_lines()
    assert any(ln.startswith("lo_only()") and "unshare -n" in ln and "ip link set lo up" in ln for ln in ci)
    passes = [ln for ln in ci if not ln.startswith("#") and re.search(r"\bpytest\b", ln)
              and "PYTEST_ADDOPTS" not in ln]
    assert passes, "no pytest pass found in .ci/run"
    outside = [ln for ln in passes if not ln.startswith(("lo_only ", "if lo_only "))]
    assert not outside, f"pytest passes outside the loopback-only namespace: {outside}"


def test_readme_says_the_tests_need_no_network() -> None:
    text = (ROOT / "README.md").read_text()
    assert "need no network" in text or "needs no network" in text


def test_readme_test_command_installs_with_the_constraints() -> None:
    install = _readme_commands()[1].rpartition(" && ")[0]
    assert "pip install" in install and "-c constraints.txt" in install, install


def _pins() -> dict[str, str]:
    pins: dict[str, str] = {}
    for ln in (ROOT / "constraints.txt").read_text().splitlines():
        ln = ln.strip()
        if not ln or ln.startswith("#"):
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
