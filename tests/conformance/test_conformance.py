"""`ddmr conformance` against the project's drives and against planted defects.

The project's Python drive and C kit (in process), and the Python drive behind the board
link as a process (`--board-cmd`, tests/conformance/board_proc.py), pass every case that can
run. Defective boards (the Python drive subclassed here, product code untouched) each fail
the case that covers the defect and only plausible others. The CLI: exit codes, the --json
keys docs/OUTPUTS.md documents, bad arguments (exit 2 naming the flag)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import pytest

from conformance.battery import BatteryConfig, run_battery
from conformance.cases import CASE_NAMES
from hil.plant_node import PlantNode
from protocol.codec import CONTROLLER_TX_CMDS, DriveRequest, DriveState, FaultFlag, decode
from protocol.e2e import E2EReceiver, RxResult, RxStatus

REPO = Path(__file__).resolve().parents[2]
BOARD_PROC = Path(__file__).resolve().parent / "board_proc.py"


def _results(report: dict[str, Any]) -> dict[str, str]:
    return {r["name"]: r["result"] for r in report["cases"]}


def _evidence(report: dict[str, Any]) -> str:
    return "\n".join(f"{r['name']}: {r['result']}: {r['evidence']}" for r in report["cases"])


@pytest.mark.parametrize("board", ["python", "c-kit"])
def test_the_projects_drives_pass_every_case(board: str) -> None:
    report = run_battery(BatteryConfig(board=board, quick=True))
    res = _results(report)
    assert set(res) == set(CASE_NAMES)
    assert {k for k, v in res.items() if v != "pass"} == set(), _evidence(report)
    assert report["all_passed"] and report["failed"] == 0


# --- defective boards -------------------------------------------------------------------------


class NoBrakeOnWatchdog(PlantNode):
    """(a) The watchdog trips (FAULT, flag, status) but the H-bridge keeps the last command."""

    def _fault(self, flag: FaultFlag, now_s: float) -> None:
        super()._fault(flag, now_s)
        if flag == FaultFlag.WATCHDOG and self._segments and self._segments[-1][1] == (0, 0):
            self._segments.pop()


class _ReplayBlind(E2EReceiver):
    """A receiver that takes a frame whose count is older than the last accepted one."""

    def classify(self, arbitration_id: int, data: Any, **kw: Any) -> RxResult:
        res = super().classify(arbitration_id, data, **kw)
        if res.status == RxStatus.STALE and data is not None:
            msg = decode(arbitration_id, data)
            assert msg is not None
            return RxResult(RxStatus.OK, msg, 0)
        return res


class ReplayAccepted(PlantNode):
    """(b) The counter check lets a replayed (older) frame through."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        rx = _ReplayBlind(node_id=self.config.node_id, cmd_ids=sorted(CONTROLLER_TX_CMDS), role="Drive")
        rx.set_own_session(self.session)
        self.rx = rx


class WatchdogFedByAnyFrame(PlantNode):
    """(d) The watchdog is fed by every frame with the command's ID, before the E2E checks."""

    def handle(self, msg: can.Message, now_s: float) -> None:
        if msg.arbitration_id == self.id_cmd:
            self.last_cmd_tick = self._drive_ticks(now_s)
        super().handle(msg, now_s)


class BareClearClearsAll(PlantNode):
    """(c) A bare CLEAR_FAULT clears every flag, hardware faults included (protocol 3's drive)."""

    def _on_control(self, req: int, cmd_next: int, now_s: float) -> None:
        if req == DriveRequest.CLEAR_FAULT and self.state == DriveState.FAULT and not self.bus_off:
            self.fault_flags = 0
            self._set_state(DriveState.READY, now_s)
            return
        super()._on_control(req, cmd_next, now_s)


class WrongEncoder(PlantNode):
    """(e) A board built for another encoder: it announces 4x the robot's counts per revolution."""

    def send_identity(self) -> None:
        self.counts_per_rev *= 4
        try:
            super().send_identity()
        finally:
            self.counts_per_rev //= 4


class NoRebootFault(PlantNode):
    """(d') A new controller session while RUNNING does not fault the drive."""

    def _fault(self, flag: FaultFlag, now_s: float) -> None:
        if flag != FaultFlag.CONTROLLER_REBOOT:
            super()._fault(flag, now_s)


@pytest.mark.parametrize(("factory", "only", "fails"), [
    (NoBrakeOnWatchdog, ("watchdog", "brake_on_expiry", "controller_reboot"), {"brake_on_expiry"}),
    (ReplayAccepted, ("replayed", "stale", "repeated", "corrupted"), {"replayed", "stale"}),
    (WatchdogFedByAnyFrame, ("watchdog", "brake_on_expiry", "replayed"), {"watchdog", "brake_on_expiry"}),
    (BareClearClearsAll, ("fault_classes", "watchdog"), {"fault_classes"}),
    (NoRebootFault, ("controller_reboot", "drive_reboot"), {"controller_reboot"}),
    (WrongEncoder, ("identity", "enable_disable"), {"identity"}),
], ids=["no_brake", "replay_accepted", "watchdog_fed_by_rejects", "bare_clear_clears_hardware", "no_reboot_fault",
        "wrong_encoder"])
def test_a_planted_defect_fails_its_case(factory: type[PlantNode], only: tuple[str, ...], fails: set[str]) -> None:
    report = run_battery(BatteryConfig(board="python", quick=True, only=only, node_factory=factory))
    res = _results(report)
    assert {k for k, v in res.items() if v == "fail"} == fails, _evidence(report)
    assert {k for k, v in res.items() if v == "pass"} == {"handshake", *only} - fails, _evidence(report)
    assert not report["all_passed"]


# --- the CLI ----------------------------------------------------------------------------------


def _ddmr(*argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cli.main", "conformance", *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout_s)


def _why(res: subprocess.CompletedProcess[str]) -> str:
    """A failed run's cases that did not pass, with their evidence (the report's tail alone
    can miss them), else the output's tail."""
    try:
        report = json.loads(res.stdout)
    except ValueError:
        return res.stdout[-3000:] + res.stderr[-2000:]
    return "\n".join(f"{r['name']}: {r['result']}: {r['bound']} | {r['evidence']} | {r['figures']}"
                     for r in report["cases"] if r["result"] != "pass") + "\n" + res.stderr[-2000:]


REPORT_KEYS = {"board", "board_detail", "node_id", "watchdog_ms", "period_us", "protocol_version", "quick", "cases",
               "passed", "failed", "not_run", "all_passed", "wall_s"}
CASE_KEYS = {"name", "result", "evidence", "bound", "sends", "figures", "wall_s"}


def test_board_cmd_runs_the_battery_against_a_board_process() -> None:
    """The Python drive behind the board link, as a process: every case that can run passes."""
    res = _ddmr("--board-cmd", f"{sys.executable} {BOARD_PROC}", "--quick", "--json")
    assert res.returncode == 0, _why(res)
    report = json.loads(res.stdout)
    assert set(report) == REPORT_KEYS
    assert all(set(c) == CASE_KEYS for c in report["cases"])
    assert report["board"] == "board-cmd" and report["all_passed"]
    assert {c["name"] for c in report["cases"] if c["result"] != "pass"} == set()


def test_the_example_ports_host_build_passes_every_case() -> None:
    """The STM32G431 example port's drive app on the board link (firmware/port/conformance):
    the same app file the image is built from passes the whole battery."""
    from firmware import cbuild

    exe = cbuild.build_stm32_port().board_host
    res = _ddmr("--board-cmd", str(exe), "--quick", "--json")
    assert res.returncode == 0, _why(res)
    report = json.loads(res.stdout)
    assert report["all_passed"] and report["failed"] == 0 and report["not_run"] == [], _evidence(report)


def test_board_cmd_exits_1_on_a_defective_board() -> None:
    import os

    env = {**os.environ, "DDMR_TEST_DEFECT": "no-brake"}
    res = subprocess.run(
        [sys.executable, "-m", "cli.main", "conformance", "--board-cmd", f"{sys.executable} {BOARD_PROC}",
         "--only", "brake_on_expiry"], cwd=REPO, capture_output=True, text=True, timeout=120, env=env,
    )
    assert res.returncode == 1, res.stdout + res.stderr
    assert "| brake_on_expiry | fail |" in res.stdout and "| handshake | pass |" in res.stdout


def test_a_real_bus_runs_the_frame_cases_and_lists_the_others_not_run() -> None:
    """--interface: a drive on a bus the harness only sends and receives on (here python-can's
    virtual bus with the Python drive of this process): the frame cases run, the cases that need
    the plant link, a reboot or fault injection are 'not run' and do not fail the run."""
    import threading
    import uuid

    from hil.bus import open_bus
    from hil.plant_node import PlantNodeConfig
    from sim.scenario import load_scenario

    ch = f"ddmr-conformance-{uuid.uuid4().hex[:8]}"
    bus, _ = open_bus("virtual", virtual_channel=ch)
    node = PlantNode(load_scenario("paper-a"), bus, PlantNodeConfig(mode="realtime", record=False))
    stop = threading.Event()
    th = threading.Thread(target=node.run, args=(stop,), daemon=True)
    th.start()
    try:
        report = run_battery(BatteryConfig(board="bus", interface="virtual", channel=ch, quick=True,
                                           only=("stale", "brake_on_expiry", "drive_reboot", "bus_off")))
    finally:
        stop.set()
        th.join(timeout=5)
        bus.shutdown()
    res = _results(report)
    assert res == {"handshake": "pass", "stale": "pass", "brake_on_expiry": "not run", "drive_reboot": "not run",
                   "bus_off": "not run"}, _evidence(report)
    assert report["all_passed"] and set(report["not_run"]) == {"brake_on_expiry", "drive_reboot", "bus_off"}


def test_nothing_on_the_bus_fails_the_handshake_and_the_rest() -> None:
    res = _ddmr("--interface", "virtual", "--channel", "ddmr-conformance-nobody", "--only", "brake_on_expiry",
                "--only", "stale", "--json")
    assert res.returncode == 1, res.stderr
    r = {c["name"]: c["result"] for c in json.loads(res.stdout)["cases"]}
    assert r == {"handshake": "fail", "stale": "fail", "brake_on_expiry": "not run"}


@pytest.mark.parametrize(("argv", "flag"), [
    (["--watchdog-ms", "2"], "--watchdog-ms"),
    (["--period-us", "50"], "--period-us"),
    (["--node-id", "64"], "--node-id"),
    (["--only", "nope"], "--only"),
    (["--channel", "can0"], "--channel"),
    (["--board", "stm32"], "--board"),
    (["--board-cmd", ""], "--board-cmd"),
    (["--board", "python", "--board-cmd", "x"], "--board-cmd"),
])
def test_bad_arguments_exit_2_naming_the_flag(argv: list[str], flag: str) -> None:
    res = _ddmr(*argv, timeout_s=30.0)
    assert res.returncode == 2, res.stdout + res.stderr
    assert flag in res.stderr and "Traceback" not in res.stderr and res.stdout == ""
