"""The README's test command is the one .ci/run calls."""

from __future__ import annotations

import re
from pathlib import Path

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
    outside = [ln for ln in passes if not ln.startswith("lo_only ")]
    assert not outside, f"pytest passes outside the loopback-only namespace: {outside}"


def test_readme_says_the_tests_need_no_network() -> None:
    text = (ROOT / "README.md").read_text()
    assert "need no network" in text or "needs no network" in text
