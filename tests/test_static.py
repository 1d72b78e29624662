"""The test command runs ruff and mypy on every package (every room of docs/ARCHITECTURE.md)
and ruff on the tests: a lint or type error fails CI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# every top-level package: a new room is checked from its first commit
PACKAGES = sorted(p.parent.name for p in ROOT.glob("*/__init__.py") if p.parent.name != "tests")


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *cmd], cwd=ROOT, capture_output=True, text=True)


def test_ruff_clean() -> None:
    res = _run("ruff", "check", *PACKAGES, "tests")
    assert res.returncode == 0, res.stdout + res.stderr


def test_mypy_clean() -> None:
    res = _run("mypy", *PACKAGES)
    assert res.returncode == 0, res.stdout + res.stderr


def test_every_room_is_checked() -> None:
    assert {"common", "protocol", "sim", "studies", "firmware_model", "firmware", "hil", "logtools", "verify",
            "cli"} <= set(PACKAGES)
