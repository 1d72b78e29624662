"""`ddmr hil run --drive c`: the plant emulator with the C drive kit as its protocol logic
(hil.c_drive_node) closes the loop with the controller node over a real python-can bus and
gives the same run as the emulator's own Python protocol logic and the in-process run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from common.errors import ConfigError
from hil.runner import HilRunConfig, run_hil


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


@pytest.mark.realtime
def test_hil_run_drive_c_realtime_on_the_kits_own_clock() -> None:
    """Realtime: the kit runs on the host port's CLOCK_MONOTONIC, the node loop is its period
    timer; the run completes with every command applied and tracks as the in-process run."""
    r = run_hil(HilRunConfig(scenario="paper-a", bus="virtual", mode="realtime", duration_s=1.0, drive="c"))
    s = r.summary
    assert s["drive"] == "c" and s["mode"] == "realtime" and s["complete"] is True, s.get("end_reason")
    ps = s["plant_stats"]
    assert ps["watchdog_trips"] == 0 and ps["fault_log"] == [] and ps["final_state"] == "READY"
    assert ps["rx"]["rejected"] == 0 and ps["send_errors"] == 0
    # one sample per period from t = 0, each command applied once (the kit's counts): one per
    # step, plus the one a controller re-sends at each feedback timeout (HOLD) on a busy host
    cs = s["controller_stats"]
    assert s["steps"] == 1000 and ps["commands_applied"] == s["steps"] + cs["fb_timeouts"], (ps, cs)
    assert ps["samples"] >= 1000 and ps["tick_period"]["count"] >= 1000
    # paper-a starts off its reference: the realtime loop follows the in-process run's error
    assert abs(s["rms_position_error_m"] - s["inprocess_rms_position_error_m"]) < 0.1 * s["inprocess_rms_position_error_m"]


def test_drive_name_checked() -> None:
    with pytest.raises(ConfigError, match="drive"):
        HilRunConfig(drive="rust").validate()


def test_cli_drive_c(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["hil", "run", "--drive", "c", "--bus", "virtual", "--duration", "0.2", "--out", str(tmp_path), "--json"]
    assert main(argv) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["drive"] == "c" and s["matches_inprocess"] is True

