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


def test_ci_runs_readme_test_command() -> None:
    test_cmd = _readme_commands()[1]
    ci_lines = [ln.strip() for ln in (ROOT / ".ci/run").read_text().splitlines()]
    assert test_cmd in ci_lines
