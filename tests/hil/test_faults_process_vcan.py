"""The matrix's process-kill cases over real SocketCAN vcan0: each node its own OS process
(hil.faults.procnode), one of them SIGKILLed mid-run and a fresh one started.

Marked vcan: skipped where vcan0 is down; CI runs it inside the vcan VM (`ddmr vcan run --
python -m pytest -m vcan`). Under QEMU's emulation Python runs ~13x slower than on the host,
so the nodes run the 100 Hz variant of the fault scenario (tests/hil/data/vm-100hz.toml,
paper-a at 100 Hz, started on its reference) for 400 steps (4 s, the kill after 133);
the bounds asserted are the matrix's own, derived from that scenario's timeouts (the drive's
watchdog on its own tick clock included), except one: the controller's wall-clock safe-stop
reaction after the drive's kill. In the VM, whose virtual CPUs share the host with other
jobs, it measured 36, 59, 76 and 439 ms in four runs at 100 Hz (562 ms at 200 Hz, 929 ms at
1 kHz) against the host bound of 60 ms at 100 Hz: a property of the emulation, not of
the node (the same bound holds over the Unix-socket hub on the host:
tests/hil/test_faults_matrix.py). Here it is printed, and asserted only to exist (a 0 V
command after the last feedback).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.bus import vcan_is_up
from hil.faults.matrix import CASES, MatrixConfig, _Ctx, fault_scenario

pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up (`ddmr vcan run -- python -m pytest -m vcan`)"),
]

VM_SCENARIO = Path(__file__).resolve().parent / "data" / "vm-100hz.toml"


def _ctx() -> _Ctx:
    return _Ctx(cfg=MatrixConfig(bus="socketcan", channel="vcan0", quick=True), kind="socketcan",
                scenario=fault_scenario(str(VM_SCENARIO)), scenario_source=str(VM_SCENARIO), proc_steps=400)


@pytest.mark.parametrize("name", ["drive_process_kill", "controller_process_kill"])
def test_process_kill_over_vcan(name: str) -> None:
    r = CASES[name](_ctx())
    print(name, r.as_dict())
    f = r.figures
    assert f["transport"] == "socketcan"
    assert f["killed_with"] == 9 and -9 in f["exit_codes"]
    checks = dict(r.checks)
    if name == "drive_process_kill":
        checks.pop("safe_stop_in_time")
        print("safe stop after the last feedback [ms]:", r.reaction_time_ms)
        assert r.reaction_time_ms is not None and math.isfinite(r.reaction_time_ms)
    assert checks and all(checks.values()), r.checks
    assert r.injected == r.detected == 1
