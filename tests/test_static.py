"""The test command runs ruff and mypy on all three packages: a lint or type error fails CI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["sim", "firmware_model", "hil"]


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *cmd], cwd=ROOT, capture_output=True, text=True)


def test_ruff_clean() -> None:
    res = _run("ruff", "check", *PACKAGES, "tests")
    assert res.returncode == 0, res.stdout + res.stderr


def test_mypy_clean() -> None:
    res = _run("mypy", *PACKAGES)
    assert res.returncode == 0, res.stdout + res.stderr
