"""`ddmr hil run --controller c`: the C firmware through the Python controller node over a
real python-can bus equals the in-process run of the Python model, tick for tick."""

from __future__ import annotations

from pathlib import Path

import pytest

from cli.main import main
from hil.runner import HilRunConfig, run_hil


def test_hil_run_controller_c_matches_model_inprocess() -> None:
    res = run_hil(HilRunConfig(scenario="paper-a", bus="virtual", mode="lockstep", duration_s=1.0, controller="c"))
    s = res.summary
    assert s["controller"] == "c"
    assert s["complete"] is True
    assert s["matches_inprocess"] is True, s.get("first_mismatch_step")


def test_cli_accepts_controller_c(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["hil", "run", "--controller", "c", "--bus", "virtual", "--duration", "0.2", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert "controller c" in capsys.readouterr().out
