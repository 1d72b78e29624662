"""logtools.inspect on what a drive says about itself and its faults: DriveIdentity /
DriveConstants (the last of each, a change without a reboot is a finding), the fault
timeline (each fault's class, every clear request and the drive's answer with its reason),
a board that obeys a bare CLEAR_FAULT with a hardware fault latched, a controller past its
CLEAR_FAULT retry limit, and a log with nothing of the inspected node.

The logs come from the emulator's drive (hil.plant_node.PlantNode, its own state machine and
E2E side) on a python-can virtual bus, with the controller played by the test through
protocol.e2e's controller side (every frame sealed with both sessions and its n, every drive
frame checked) and a third bus node recording every frame, as a logger on the bus would. The
test sets the time, so the logs do not depend on the machine's load."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import pytest

from hil.plant_node import PlantNode, PlantNodeConfig
from logtools.inspect import (
    Frame,
    InspectConfig,
    LogInspection,
    format_report,
    inspect_frames,
    inspect_log,
)
from protocol.codec import (
    COUNTER_BITS,
    PROTOCOL_VERSION,
    SPEC_BY_TYPE,
    CmdId,
    ControllerHeartbeat,
    ControllerState,
    DriveControl,
    DriveRequest,
    DriveState,
    DriveStatus,
    FaultFlag,
    Message,
    WheelVoltageCmd,
    encode,
)
from protocol.e2e import E2EReceiver
from protocol.params import AUTO_CLEAR_MAX, AUTO_CLEAR_WINDOW_S
from sim.scenario import Scenario, load_scenario

CONTROLLER_SESSION = 7_000
DRIVE_SESSION = 50_000
SCENARIO = load_scenario("paper-a")


class _Bench:
    """One drive (a PlantNode class, lockstep: it acts on each frame as it is handed it) and
    the test's controller on one virtual bus; `frames` is the log, stamped with the test's
    clock `t` [s]."""

    def __init__(self, drive_cls: type[PlantNode] = PlantNode, **drive_cfg: Any) -> None:
        self.channel = f"logi-{uuid.uuid4().hex}"
        self.rec = can.Bus(interface="virtual", channel=self.channel)
        self.ctl_bus = can.Bus(interface="virtual", channel=self.channel)
        self.t = 0.0
        self.frames: list[Frame] = []
        self.ctl = E2EReceiver.for_controller(session=CONTROLLER_SESSION)
        self.ctl_session_counter = 0
        self.status: DriveStatus | None = None  # the last DriveStatus the controller accepted
        self.drive: PlantNode | None = None
        self.boot(drive_cls, DRIVE_SESSION, **drive_cfg)

    def close(self) -> None:
        for bus in (self.rec, self.ctl_bus, self.drive.bus if self.drive else None):
            if bus is not None:
                bus.shutdown()

    def boot(self, drive_cls: type[PlantNode], session: int, scenario: Scenario = SCENARIO, **cfg: Any) -> None:
        """A (new) drive boots: its hello, the controller's answer, the handshake."""
        if self.drive is not None:
            self.drive.bus.shutdown()
        bus = can.Bus(interface="virtual", channel=self.channel)
        self.drive = drive_cls(scenario, bus, PlantNodeConfig(session=session, **cfg), clock=lambda: self.t)
        self.drive.boot(self.t)
        self.pump()
        assert self.ctl.peer_s == session and self.drive.rx.peer_s == CONTROLLER_SESSION

    def pump(self) -> None:
        """Deliver every queued frame (each node answers at once), then log them in bus order."""
        assert self.drive is not None
        while True:
            to_ctl = self.ctl_bus.recv(0.0)
            if to_ctl is not None:
                res = self.ctl.classify(to_ctl.arbitration_id, bytes(to_ctl.data[: to_ctl.dlc]))
                assert res.accepted, (hex(to_ctl.arbitration_id), res.status)
                if res.reply:
                    msg, fv = self.ctl.session_message(self.ctl_session_counter, reply=True)
                    self.ctl_session_counter += 1
                    self._send(*encode(msg, fv=fv))
                if isinstance(res.message, DriveStatus):
                    self.status = res.message
            to_drive = self.drive.bus.recv(0.0)
            if to_drive is not None:
                self.drive.handle(to_drive, self.t)
            if to_ctl is None and to_drive is None:
                break
        while (m := self.rec.recv(0.0)) is not None:
            self.frames.append(Frame(t_s=self.t, arbitration_id=m.arbitration_id, data=bytes(m.data[: m.dlc]),
                                     dlc=m.dlc))

    def _send(self, arbitration_id: int, data: bytes) -> None:
        self.ctl_bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def send(self, msg: Message) -> None:
        """A controller data frame: its counter the next n's low bits, sealed with both sessions."""
        cmd = SPEC_BY_TYPE[type(msg)].cmd_id
        n = self.ctl.take_n(cmd)
        assert n is not None
        msg = msg._replace(**{msg._fields[0]: n & ((1 << COUNTER_BITS[cmd]) - 1)})
        self._send(*encode(msg, fv=self.ctl.fv(n)))
        self.pump()

    def request(self, req: DriveRequest) -> None:
        self.send(DriveControl(0, int(req), self.ctl.next_n(CmdId.WHEEL_VOLTAGE_CMD)))

    def state(self) -> DriveState:
        assert self.status is not None
        return DriveState(self.status.state)

    def run(self, steps: int, dt_s: float = 0.001) -> None:
        """`steps` drive periods: a command each (the drive answers with its feedback), the
        10 Hz heartbeats of both nodes on their period."""
        assert self.drive is not None
        for _ in range(steps):
            self.t += dt_s
            if self.t >= self.drive._next_status_s:
                self.drive.send_status(self.t, periodic=True)
                self.send(ControllerHeartbeat(0, PROTOCOL_VERSION, CONTROLLER_SESSION & 0xFF, ControllerState.RUNNING,
                                              0, 0))
            self.send(WheelVoltageCmd(0, True, 0, 1000, 1000))

    def enable(self) -> None:
        self.request(DriveRequest.ENABLE)
        assert self.state() == DriveState.RUNNING

    def watchdog_trip(self) -> None:
        """No command for longer than the drive's watchdog: FAULT with WATCHDOG."""
        assert self.drive is not None
        self.t += self.drive.config.watchdog_timeout_s + 0.005
        self.drive.check_watchdog(self.t)
        self.pump()
        assert self.state() == DriveState.FAULT and self.status is not None
        assert self.status.fault_flags == FaultFlag.WATCHDOG

    def inspect(self) -> LogInspection:
        return inspect_frames(self.frames)


@pytest.fixture
def bench() -> Any:
    b = _Bench()
    yield b
    b.close()


def _ddmr(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cli.main", *args], capture_output=True, text=True, timeout=120)


def _write(frames: list[Frame], path: Path) -> Path:
    with can.Logger(str(path)) as w:
        for f in frames:
            w.on_message_received(can.Message(timestamp=f.t_s, arbitration_id=f.arbitration_id, data=f.data,
                                              is_extended_id=False))
    return path


def _statuses(r: LogInspection, *names: str) -> list[str]:
    return [f["status"] for f in r.findings if not names or f["status"] in names]


BEHAVIOUR = ("IDENTITY_CHANGED", "CONSTANTS_CHANGED", "HARDWARE_FAULT_BARE_CLEAR", "AUTO_CLEAR_LIMIT")


def test_identity_and_constants_are_shown(bench: _Bench) -> None:
    """What the drive says it is, at the handshake and at 1 Hz: the last of each, unchanged."""
    bench.enable()
    bench.run(2500)  # 2.5 s: the handshake's pair, then one with every 10th status from 0.1 s
    r = bench.inspect()
    wd_ms = round(bench.drive.config.watchdog_timeout_s * 1000) if bench.drive else 0
    assert wd_ms == 50
    ident, const = r.drive_identity, r.drive_constants
    assert ident is not None and const is not None
    assert {k: ident[k] for k in ("protocol_version", "firmware_version", "hardware_revision", "watchdog_ms")} == {
        "protocol_version": PROTOCOL_VERSION, "firmware_version": 0x0400, "hardware_revision": 0, "watchdog_ms": wd_ms}
    assert (const["counts_per_rev"], const["supply_mv"]) == (SCENARIO.drive.encoder_cpr, 24000)
    assert ident["frames"] == const["frames"] == r.messages["DriveIdentity"]["valid_frames"] == 4
    assert ident["changes"] == const["changes"] == [] and ident["changes_without_reboot"] == 0
    assert 2.0 <= ident["t_s"] <= 2.5
    assert _statuses(r, *BEHAVIOUR) == []
    text = format_report(r)
    assert f"identity: protocol {PROTOCOL_VERSION}, firmware 4.0, hardware revision 0, watchdog 50 ms" in text
    assert f"constants: {SCENARIO.drive.encoder_cpr} counts/rev, supply 24000 mV" in text and "unchanged" in text


def test_an_identity_change_without_a_reboot_is_a_finding(bench: _Bench) -> None:
    """A board whose DriveIdentity and DriveConstants change mid-run (no new session): one
    finding each, at the frame; a reboot into another firmware and encoder is listed only."""
    assert bench.drive is not None
    bench.enable()
    bench.run(1100)
    bench.drive.config = replace(bench.drive.config, firmware_version=0x0401)  # flashed under way?
    bench.drive.counts_per_rev = 4096
    bench.run(1000)
    r = bench.inspect()
    assert _statuses(r, *BEHAVIOUR) == ["IDENTITY_CHANGED", "CONSTANTS_CHANGED"]
    f_id, f_const = (f for f in r.findings if f["status"] in BEHAVIOUR)
    assert f_id["message"] == "DriveIdentity" and "firmware_version 1024 -> 1025 with no drive reboot" in f_id["detail"]
    assert f_const["message"] == "DriveConstants" and f"counts_per_rev {SCENARIO.drive.encoder_cpr} -> 4096" in (
        f_const["detail"])
    assert r.drive_identity is not None and r.drive_constants is not None
    assert r.drive_identity["firmware_version"] == 0x0401 and r.drive_identity["changes_without_reboot"] == 1
    assert r.drive_identity["changes"] == [{"t_s": f_id["t_s"], "field": "firmware_version", "from": 0x0400,
                                            "to": 0x0401, "after_reboot": False}]
    assert not r.clean
    assert "DriveIdentity changed with no drive reboot between (changes: 1;" in " ".join(r.reasons)
    assert "DriveConstants changed with no drive reboot between (changes: 1;" in " ".join(r.reasons)

    # a reboot into firmware 4.2 on a 2048-count encoder: a change, after a reboot: no finding
    scenario = replace(SCENARIO, drive=replace(SCENARIO.drive, encoder_cpr=2048))
    bench.boot(PlantNode, DRIVE_SESSION + 1, scenario=scenario, firmware_version=0x0402)
    bench.enable()
    bench.run(1100)
    r2 = bench.inspect()
    assert _statuses(r2, *BEHAVIOUR) == ["IDENTITY_CHANGED", "CONSTANTS_CHANGED"]  # the same two, no more
    assert r2.drive_identity is not None and r2.drive_constants is not None
    assert r2.drive_identity["firmware_version"] == 0x0402 and r2.drive_identity["changes_without_reboot"] == 1
    assert r2.drive_identity["changes"][-1]["after_reboot"] is True
    assert [(c["from"], c["to"], c["after_reboot"]) for c in r2.drive_constants["changes"]] == [
        (SCENARIO.drive.encoder_cpr, 4096, False), (4096, 2048, True)]
    assert "after a reboot" in format_report(r2) and "with no reboot" in format_report(r2)


def test_a_hardware_fault_refused_then_operator_cleared(bench: _Bench) -> None:
    """OVERCURRENT mid-run: every clear while its cause holds is refused (CAUSE_PRESENT), a
    bare CLEAR_FAULT after it is gone too (OPERATOR_CLEAR_REQUIRED), then OPERATOR_CLEAR
    clears it; the timeline shows the class, each request and each reason. A watchdog trip
    after it is a communication fault that CLEAR_FAULT clears."""
    assert bench.drive is not None
    bench.enable()
    bench.run(300)
    bench.t += 0.0003
    bench.drive.board_faults(int(FaultFlag.OVERCURRENT), bench.t)
    bench.pump()
    assert bench.state() == DriveState.FAULT
    t_fault = bench.t
    steps = [(DriveRequest.CLEAR_FAULT, True), (DriveRequest.OPERATOR_CLEAR, True),
             (DriveRequest.CLEAR_FAULT, False), (DriveRequest.OPERATOR_CLEAR, False)]
    for req, cause in steps:
        bench.t += 0.04
        bench.drive.board_faults(int(FaultFlag.OVERCURRENT) if cause else 0, bench.t)
        bench.request(req)
    assert bench.state() == DriveState.READY
    bench.enable()
    bench.run(200)
    bench.watchdog_trip()
    bench.t += 0.01
    bench.request(DriveRequest.CLEAR_FAULT)
    bench.enable()
    bench.run(100)
    r = bench.inspect()
    faults = [d for d in r.drive_transitions if d["to"] == "FAULT"]
    assert [(d["t_s"], d["fault_flags"], d["fault_classes"]) for d in faults] == [
        (pytest.approx(t_fault), ["OVERCURRENT"], ["hardware"]), (pytest.approx(faults[1]["t_s"]), ["WATCHDOG"],
                                                                  ["communication"])]
    got = [(c["request"], c["fault_flags"], c["fault_classes"], c["outcome"], c["reason"]) for c in r.clears]
    assert got == [
        ("CLEAR_FAULT", ["OVERCURRENT"], ["hardware"], "refused", "CAUSE_PRESENT"),
        ("OPERATOR_CLEAR", ["OVERCURRENT"], ["hardware"], "refused", "CAUSE_PRESENT"),
        ("CLEAR_FAULT", ["OVERCURRENT"], ["hardware"], "refused", "OPERATOR_CLEAR_REQUIRED"),
        ("OPERATOR_CLEAR", ["OVERCURRENT"], ["hardware"], "accepted", None),
        ("CLEAR_FAULT", ["WATCHDOG"], ["communication"], "accepted", None),
    ]
    assert all(c["answer_t_s"] == pytest.approx(c["t_s"]) for c in r.clears)  # the drive answers at once
    assert r.clear_refusals == 3 == bench.drive.stats.clear_refusals
    assert (r.bare_hardware_clears, r.auto_clear_excess) == (0, 0) and _statuses(r, *BEHAVIOUR) == []
    assert [d["to"] for d in r.drive_transitions] == ["READY", "RUNNING", "FAULT", "READY", "RUNNING", "FAULT",
                                                      "READY", "RUNNING"]
    text = format_report(r)
    assert "FAULT@" in text and "['OVERCURRENT'](hardware)" in text and "['WATCHDOG'](communication)" in text
    assert ("clears (3 refused): CLEAR_FAULT@" in text and "['OVERCURRENT'] refused CAUSE_PRESENT" in text
            and "refused OPERATOR_CLEAR_REQUIRED" in text and "['OVERCURRENT'] accepted" in text)
    assert json.loads(json.dumps(r.as_dict()))["clears"][2]["reason"] == "OPERATOR_CLEAR_REQUIRED"


class BareClearClearsAll(PlantNode):
    """A non-conforming board: a bare CLEAR_FAULT clears every flag, hardware faults included
    (protocol 3's drive)."""

    def _on_control(self, req: int, cmd_next: int, now_s: float) -> None:
        if req == DriveRequest.CLEAR_FAULT and self.state == DriveState.FAULT and not self.bus_off:
            self.fault_flags = 0
            self._set_state(DriveState.READY, now_s)
            return
        super()._on_control(req, cmd_next, now_s)


def test_a_board_that_clears_a_hardware_fault_on_a_bare_clear_fault_is_a_finding(tmp_path: Path) -> None:
    b = _Bench(BareClearClearsAll)
    try:
        assert b.drive is not None
        b.enable()
        b.run(300)
        b.t += 0.0003
        b.drive.board_faults(int(FaultFlag.OVERCURRENT), b.t)
        b.pump()
        b.t += 0.05
        b.drive.board_faults(0, b.t)  # the cause gone: still an OPERATOR_CLEAR's to clear
        b.request(DriveRequest.CLEAR_FAULT)
        assert b.state() == DriveState.READY
        b.enable()
        b.run(100)
        # a communication fault cleared the same way is the protocol's rule, not a finding
        b.watchdog_trip()
        b.request(DriveRequest.CLEAR_FAULT)
        b.enable()
        b.run(100)
    finally:
        b.close()
    r = inspect_frames(b.frames)
    assert [(c["request"], c["fault_flags"], c["outcome"]) for c in r.clears] == [
        ("CLEAR_FAULT", ["OVERCURRENT"], "accepted"), ("CLEAR_FAULT", ["WATCHDOG"], "accepted")]
    assert _statuses(r, *BEHAVIOUR) == ["HARDWARE_FAULT_BARE_CLEAR"] and r.bare_hardware_clears == 1
    f = next(f for f in r.findings if f["status"] == "HARDWARE_FAULT_BARE_CLEAR")
    assert f["message"] == "DriveStatus" and f["t_s"] == pytest.approx(r.clears[0]["t_s"])
    assert "OVERCURRENT latched" in f["detail"] and "non-conforming board" in f["detail"]
    assert not r.clean and any("bare CLEAR_FAULT with a hardware fault latched" in why for why in r.reasons)
    # the CLI: exit 1, the finding in the JSON and the verdict
    p = _ddmr("log", "inspect", str(_write(b.frames, tmp_path / "bare.log")), "--json")
    assert p.returncode == 1, p.stderr
    d = json.loads(p.stdout)
    assert d["clean"] is False and d["bare_hardware_clears"] == 1
    assert "HARDWARE_FAULT_BARE_CLEAR" in [x["status"] for x in d["findings"]]


@pytest.mark.parametrize("clears,spacing_s,excess", [
    (AUTO_CLEAR_MAX, 0.5, 0),  # at the limit
    (AUTO_CLEAR_MAX + 1, 0.5, 1),  # one beyond it within the window
    (AUTO_CLEAR_MAX + 1, AUTO_CLEAR_WINDOW_S / AUTO_CLEAR_MAX + 0.1, 0),  # as many, spread wider than the window
])
def test_a_controller_past_its_clear_retry_limit_is_a_finding(bench: _Bench, clears: int, spacing_s: float,
                                                              excess: int) -> None:
    """Watchdog trips cleared with CLEAR_FAULT each time: more than AUTO_CLEAR_MAX within
    AUTO_CLEAR_WINDOW_S is a controller that does not hold its retry limit."""
    bench.enable()
    t0 = bench.t
    for k in range(clears):
        bench.run(20)
        bench.watchdog_trip()
        bench.t = max(bench.t, t0 + k * spacing_s)
        bench.request(DriveRequest.CLEAR_FAULT)
        bench.enable()
    bench.run(20)
    r = bench.inspect()
    assert [c["outcome"] for c in r.clears] == ["accepted"] * clears
    assert r.auto_clear_excess == excess and _statuses(r, *BEHAVIOUR) == ["AUTO_CLEAR_LIMIT"] * excess
    if excess:
        f = next(f for f in r.findings if f["status"] == "AUTO_CLEAR_LIMIT")
        assert f["message"] == "DriveControl" and f["t_s"] == pytest.approx(r.clears[-1]["t_s"])
        assert f"CLEAR_FAULT number {AUTO_CLEAR_MAX + 1} within {AUTO_CLEAR_WINDOW_S:g} s" in f["detail"]
        assert not r.clean and "CLEAR_FAULTs beyond its retry limit (CLEAR_FAULTs beyond it: 1)" in " ".join(r.reasons)
    else:
        assert not any("retry limit" in why for why in r.reasons)


def test_a_log_with_nothing_of_the_node_is_not_clean(tmp_path: Path) -> None:
    """Every frame another node's (a real run of node 2's drive and controller): node 1's
    inspection says nothing of it was seen and exits 1; node 2's finds its frames."""
    from hil.runner import HilRunConfig, run_hil

    out = tmp_path / "hil"
    s = run_hil(HilRunConfig(bus="virtual", mode="lockstep", duration_s=0.2, out_dir=out, node_id=2,
                             inprocess_reference=False)).summary
    assert s["complete"]
    log = out / "bus.log"
    r = inspect_log(log)
    assert (r.node_frames, r.valid_frames, r.unknown_id_frames) == (0, 0, r.frames) and r.frames > 0
    assert r.other_node_ids == [2] and not r.clean
    assert r.reasons[0] == (f"no frame of node 1 in the log's {r.frames} frames: nothing of the node was seen, so "
                            "nothing of it was checked; the log carries node 2's (--node-id picks the node)")
    p = _ddmr("log", "inspect", str(log))
    assert p.returncode == 1, p.stderr
    assert "not clean: no frame of node 1" in p.stdout
    p = _ddmr("log", "inspect", str(log), "--json")
    d = json.loads(p.stdout)
    assert p.returncode == 1 and d["clean"] is False and d["reasons"] == r.reasons and d["other_node_ids"] == [2]
    r2 = inspect_log(log, InspectConfig(node_id=2))
    assert r2.node_frames == r2.valid_frames == r.frames and not any("no frame of node" in w for w in r2.reasons)
    # an empty log has nothing of the node either
    empty = tmp_path / "empty.log"
    empty.write_text("", encoding="utf-8")
    r3 = inspect_log(empty)
    assert r3.frames == 0 and not r3.clean and r3.reasons == [
        "no frame of node 1 in the log's 0 frames: nothing of the node was seen, so nothing of it was checked"]
