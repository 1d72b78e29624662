"""The matrix's process-kill cases over real SocketCAN vcan0: each node its own OS process
(hil.faults.procnode), one of them SIGKILLed mid-run and a fresh one started.

Marked vcan: skipped where vcan0 is down; CI runs it inside the vcan VM (`ddmr vcan run --
python -m pytest -m vcan`). Under QEMU's emulation Python runs ~13x slower than on the host,
so the nodes run the 100 Hz variant of the fault scenario (tests/hil/data/vm-100hz.toml,
paper-a at 100 Hz, started on its reference) for 400 steps (4 s, the kill after 133);
the bounds asserted are the matrix's own, derived from that scenario's timeouts, except
one: the controller's wall-clock safe-stop reaction. The matrix allows 5 ms of scheduling
(REACTION_SLACK_S) on top of the timeouts on the host; here that allowance is scaled by
the emulation's slowdown (13x, docs/VCAN.md): 65 ms, so 120 ms at 100 Hz against the host
bound of 60 ms. Measured in the VM: 36 ms (400 steps); 76 ms in a 1,500-step run, where the
controller process fell behind its own feedback stream (docs/FAULTS.md).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.bus import vcan_is_up
from hil.faults.matrix import CASES, REACTION_SLACK_S, MatrixConfig, _Ctx, fault_scenario
from hil.runner import NodeTimeouts

pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up (`ddmr vcan run -- python -m pytest -m vcan`)"),
]

VM_SCENARIO = Path(__file__).resolve().parent / "data" / "vm-100hz.toml"
EMULATION_SLOWDOWN = 13  # Python under QEMU TCG against the host (docs/VCAN.md)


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
        t = NodeTimeouts.for_mode("realtime", inner_hz=100)
        vm_bound_ms = (t.safe_stop_after_s + t.feedback_timeout_s + EMULATION_SLOWDOWN * REACTION_SLACK_S) * 1000.0
        assert r.reaction_time_ms is not None and r.reaction_time_ms <= vm_bound_ms, (r.reaction_time_ms, vm_bound_ms)
    assert checks and all(checks.values()), r.checks
    assert r.injected == r.detected == 1
