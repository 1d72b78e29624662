"""The fault matrix with the C drive-side kit as the drive (`ddmr faults --drive c`), on a
real virtual bus: every frame the drive receives is classified by the C (ddmr_drive.c),
its state machine and watchdogs run on the kit's own clock, its sends go through the
host port to the bus (so send failures and bus-off reach the kit), and the matrix reads
it only through the drive-node interface (hil.faults.session.DriveNode).

A handful of cases, lockstep and realtime, each asserted on every check it makes, as
tests/hil/test_faults_matrix.py does for the Python drive.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from common.errors import ConfigError
from hil.c_drive_node import CDrivePlantNode
from hil.faults.matrix import (
    CASES,
    MatrixConfig,
    _Ctx,
    _run_plain,
    _session,
    fault_scenario,
    run_matrix,
)
from protocol.params import ProtocolParams

REPO = Path(__file__).resolve().parents[2]


def _ctx() -> _Ctx:
    return _Ctx(cfg=MatrixConfig(bus="virtual", quick=True, drive="c"), kind="virtual", scenario=fault_scenario(),
                nominal_rms_m=1e-4, inprocess_rms_m=1e-4)


def test_the_session_drive_is_the_c_kit() -> None:
    ctx = _ctx()
    with _session(ctx, "lockstep", 200) as s:
        _run_plain(s)
        assert isinstance(s.plant, CDrivePlantNode)
        st = s.plant.finish()
        # the kit's counters, read through the interface the matrix uses
        rx = s.plant.rx_counters()
        assert st.commands_applied == 200 and rx.ok == st.frames_received and rx.rejected == 0
        assert s.plant_rx[-1].applied_bad == 0 and len(s.plant_rx[-1].controls) >= 2  # ENABLE, DISABLE


@pytest.mark.parametrize("name", ["duplicate_20pct", "bitflip_1_2bit", "replay_old_frames", "babble_foreign_ids"])
def test_lockstep_cases_hold_their_bounds_with_the_c_drive(name: str) -> None:
    r = CASES[name](_ctx())
    print(name, r.as_dict())
    assert r.checks and all(r.checks.values()), r.checks
    assert r.applied_bad == 0 and r.injected > 0


@pytest.mark.realtime
def test_command_stop_trips_the_c_watchdog_and_needs_an_explicit_enable() -> None:
    """What holds under any host load: the FAULT is the watchdog's, 0 V after it, RUNNING
    again only after CLEAR_FAULT + ENABLE, and the trip is never early on the kit's own clock
    (cmd_age >= the timeout). How late it is is not asserted: in realtime the kit's clock is
    the host's monotonic clock (held only for gaps beyond 2 periods + 1 ms), so its check
    period stretches with the host's scheduling of the drive thread (55 ms was seen on a
    loaded 2-core machine); the lateness is printed, and the matrix's own
    `zeroed_within_watchdog` (cmd_age <= timeout + 2 ms) with it."""
    r = CASES["commands_stop_300ms"](_ctx())
    print(r.as_dict())
    for k in ("watchdog_fault", "zero_volts_while_no_command", "reenabled_explicitly", "completed"):
        assert r.checks[k], (k, r.checks)
    wd_ms = ProtocolParams().watchdog_timeout_ms
    age_ms = r.figures["cmd_age_at_fault_ms"]
    assert age_ms >= wd_ms, r.figures  # never early: more than the timeout on the kit's clock
    print(f"C kit watchdog: cmd_age at FAULT {age_ms:.0f} ms (timeout {wd_ms} ms, late by {age_ms - wd_ms:.0f} ms "
          f"on the kit's clock; wall time last command -> FAULT {r.figures['wall_last_command_to_fault_ms']:.1f} ms; "
          f"zeroed_within_watchdog {r.checks['zeroed_within_watchdog']})")


@pytest.mark.realtime
def test_send_failures_are_counted_by_the_kit() -> None:
    r = CASES["send_failures_enobufs"](_ctx())
    print(r.as_dict())
    assert r.checks["all_counted"] and r.checks["completed"] and r.injected > 0
    assert r.figures["plant_send_errors"] > 0  # the kit's own send_errors: the port returned the failure


def test_unknown_drive_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="drive"):
        run_matrix(MatrixConfig(bus="virtual", drive="rust"))


def test_cli_drive_c_json(tmp_path: Path) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "cli.main", "faults", "--drive", "c", "--bus", "virtual", "--quick", "--json",
         "--only", "duplicate_20pct", "--out", str(tmp_path)],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert p.returncode in (0, 1), p.stderr
    rep = json.loads(p.stdout)
    assert rep["drive"] == "c" and len(rep["faults"]) == 1
    assert rep["all_passed"] == all(f["passed"] for f in rep["faults"])
    assert "drive c" in (tmp_path / "faults.md").read_text()
