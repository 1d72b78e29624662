"""`ddmr hil run --drive c`: the plant emulator with the C drive kit as its protocol logic
(hil.c_drive_node) closes the loop with the controller node over a real python-can bus and
gives the same run as the emulator's own Python protocol logic and the in-process run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hil.cli.main import main
from hil.runner import HilRunConfig, run_hil
from sim.errors import ConfigError


def test_hil_run_drive_c_matches_inprocess_and_the_python_drive() -> None:
    runs = {
        d: run_hil(HilRunConfig(scenario="paper-a", bus="virtual", mode="lockstep", duration_s=0.5, drive=d))
        for d in ("c", "python")
    }
    s = runs["c"].summary
    assert s["drive"] == "c" and s["complete"] is True
    ps = s["plant_stats"]
    assert s["matches_inprocess"] is True, (s.get("first_mismatch_step"), ps, s["controller_stats"])
    assert ps["commands_applied"] == 500 and ps["samples"] == 501 and ps["rx"]["rejected"] == 0
    assert ps["rx"]["ok"] == ps["frames_received"]
    # the C drive's run is the Python drive's, sample for sample
    a, b = runs["c"].result, runs["python"].result
    assert a is not None and b is not None
    for col in ("t_s", "x_m", "y_m", "theta_rad", "v_meas_mps", "w_meas_radps"):
        np.testing.assert_array_equal(getattr(a, col), getattr(b, col), err_msg=col)


def test_drive_c_is_lockstep_only() -> None:
    with pytest.raises(ConfigError, match="drive"):
        run_hil(HilRunConfig(scenario="paper-a", bus="virtual", mode="realtime", duration_s=0.1, drive="c"))
    with pytest.raises(ConfigError, match="drive"):
        HilRunConfig(drive="rust").validate()


def test_cli_drive_c(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["hil", "run", "--drive", "c", "--bus", "virtual", "--duration", "0.2", "--out", str(tmp_path), "--json"]
    assert main(argv) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["drive"] == "c" and s["matches_inprocess"] is True
