"""The drive-side protocol kit in C (firmware/src/ddmr_drive.c) against its specification,
the plant emulator's protocol logic (hil.plant_node.PlantNode, lockstep): the same scripted
frame sequences go to both and every sent frame (bytes), state, held voltage, counter and
statistic must be identical after every step. The kit runs from its UBSan build (any
undefined behaviour aborts the test process). The clock is a 1024 Hz tick (exact in binary,
so the emulator's float seconds and the kit's uint32 ticks describe the same instants) that
starts near 0xFFFFFFF0 and wraps during every sequence."""

from __future__ import annotations

import ctypes
import dataclasses
import subprocess
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware import c_drive
from hil.bus import open_bus
from hil.plant_node import PlantNode, PlantNodeConfig
from protocol.codec import (
    PROTOCOL_VERSION,
    CmdId,
    ControllerHeartbeat,
    DriveControl,
    DriveRequest,
    DriveState,
    FaultFlag,
    WheelVoltageCmd,
    decode_drive_status,
    encode,
    encode_controller_heartbeat,
    encode_drive_control,
    encode_wheel_voltage_cmd,
    frame_id,
)
from protocol.crc8 import e2e_crc as crc8_v1
from protocol.crc16 import e2e_crc16
from protocol.e2e import E2EReceiver
from protocol.params import ProtocolParams
from sim.params import Rates
from sim.scenario import load_scenario

TICK_HZ = 1024
T0 = 0xFFFFFFF0 - 40  # wraps 40 ticks into every sequence
NODE = 1
SESSION = 0x5A00_0001  # the drive's
ID_CMD = frame_id(NODE, CmdId.WHEEL_VOLTAGE_CMD)
ID_CTRL = frame_id(NODE, CmdId.DRIVE_CONTROL)
ID_HB = frame_id(NODE, CmdId.CONTROLLER_HEARTBEAT)
ID_CSESS = frame_id(NODE, CmdId.CONTROLLER_SESSION)
ID_DSESS = frame_id(NODE, CmdId.DRIVE_SESSION)
ID_STATUS = frame_id(NODE, CmdId.DRIVE_STATUS)
CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED = 0x040, 0x004, 0x100


@pytest.fixture(scope="module")
def kit_lib() -> Any:
    return c_drive.host_library(ubsan=True)


class Twin:
    """A PlantNode (the specification) and a C kit fed the same frames at the same ticks."""

    def __init__(self, lib: Any, **node_cfg: Any) -> None:
        mode = node_cfg.get("mode", "lockstep")
        vch = f"ddmr-kit-{uuid.uuid4().hex[:10]}"
        self.node_bus, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
        self.tap, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
        opts: dict[str, Any] = {
            "mode": "lockstep", "install_filters": False, "session": SESSION, "watchdog_timeout_s": 0.05,
            "controller_lost_timeout_s": 0.5, "status_period_s": 0.1, "record": False, **node_cfg,
        }
        self.pcfg = PlantNodeConfig(**opts)
        sc = load_scenario("paper-a")
        if mode == "realtime":
            # a 1024 Hz drive period: the emulator's tick clock (ticks x T) is exact in binary
            sc = dataclasses.replace(sc, rates=Rates(outer_hz=128, inner_hz=TICK_HZ))
        self.stored_ids: list[int] = []  # what the emulator's NVM stored (SET_NODE_ID)
        self.node = PlantNode(sc, self.node_bus, self.pcfg, store_node_id=self._store)
        self.kcfg = c_drive.kit_config_for(
            watchdog_timeout_s=self.pcfg.watchdog_timeout_s,
            controller_lost_timeout_s=self.pcfg.controller_lost_timeout_s,
            status_period_s=self.pcfg.status_period_s, max_cmd_mv=self.node.max_cmd_mv, tick_hz=TICK_HZ,
            node_id=NODE, session=self.pcfg.session or 0, lockstep=mode == "lockstep", self_test=self.pcfg.self_test,
            firmware_version=self.pcfg.firmware_version, hardware_revision=self.pcfg.hardware_revision,
            counts_per_rev=self.node.counts_per_rev, supply_mv=self.node.supply_mv,
        )
        self.kit = c_drive.CDrive(lib, self.kcfg, read_encoders=self.node.plant.encoder_counts)
        self.tick = T0
        self.steps = 0
        self.kit_statuses: list[int] = []
        # the controller that hears what the drive sends (the handshake's other half)
        self.listener: Controller | None = None
        self.last_status = b""  # the last DriveStatus both sent

    def _store(self, node_id: int) -> bool:
        self.stored_ids.append(node_id)
        return True

    def close(self) -> None:
        self.node_bus.shutdown()
        self.tap.shutdown()

    @property
    def now_s(self) -> float:
        """The emulator's clock: in realtime its drive clock is ticks x T from boot."""
        if self.node.config.mode == "realtime":
            return (self.tick - T0) / TICK_HZ
        return self.tick / TICK_HZ

    def _py_frames(self) -> list[tuple[int, bytes]]:
        out = []
        while (m := self.tap.recv(timeout=0)) is not None:
            out.append((m.arbitration_id, bytes(m.data)))
        return out

    def _compare(self, what: str) -> None:
        py = self._py_frames()
        kit = [(f.arbitration_id, f.data) for f in self.kit.take()]
        ctx = f"step {self.steps} ({what}) at tick {self.tick:#x}"
        assert kit == py, f"{ctx}: sent frames differ\n kit {kit}\n py  {py}"
        for arb, data in py:
            if arb == ID_STATUS:
                self.last_status = data
        if self.listener is not None:
            for arb, data in py:
                self.listener.hear(arb, data)
        n, w = self.node, self.kit.words()
        assert w["dropped"] == 0, ctx
        # realtime: the held voltage changes inside the period (segments), at its end in u_mv
        u = n._segments[-1][1] if n._segments else n.u_mv
        py_words = {
            "state": int(n.state), "fault_flags": n.fault_flags, "u_r_mv": u[0], "u_l_mv": u[1],
            "echo": n.echo, "sample_count": n.sample_count, "started": int(n.started), "bus_off": int(n.bus_off),
            "controller_state": n.controller_state or 0, "can_state": int(n.can_state),
            "fault_causes": n.fault_causes, "clear_refusal": int(n.clear_refusal),
            "stored_node_id": self.stored_ids[-1] if self.stored_ids else -1,
        }
        assert {k: w[k] for k in py_words} == py_words, ctx
        rx = n.rx.counters
        assert self.kit.rx_counters() == {k: getattr(rx, k) for k in c_drive.RX_COUNTER_NAMES}, ctx
        s = n.stats
        assert self.kit.stats() == {k: getattr(s, k) for k in c_drive.STAT_NAMES}, ctx
        self.steps += 1

    def boot(self) -> None:
        self.node.boot(self.now_s)
        if self.node.config.mode == "realtime":
            self.node._realtime_begin()  # PlantNode._run_realtime: sample 0 right after boot
        self.kit.boot(self.tick)
        self._compare("boot")

    def period(self) -> None:
        """One drive period of PlantNode._run_realtime (its tick body, _period_elapsed,
        without the host clock's lateness bookkeeping) and ddmr_drive_period, at the same
        instant."""
        self.tick += 1
        n, now = self.node, self.now_s
        n.ticks += 1
        n._period_elapsed(now, now)
        self.kit.period(self.tick)
        self._compare("period")

    def wait(self, ticks: int) -> None:
        """Let time pass with the node's housekeeping running once per tick."""
        for _ in range(ticks):
            self.tick += 1
            self.poll()

    def poll(self) -> None:
        """hil.plant_node.PlantNode._poll's housekeeping: status when due, watchdogs."""
        now = self.now_s
        if now >= self.node._next_status_s:
            self.node.send_status(now, periodic=True)
        self.node.check_watchdog(now)
        self.kit.poll(self.tick)
        self._compare("poll")

    def rx(self, arb_id: int, data: bytes, *, flags: int = 0, dlc: int | None = None) -> int:
        self.poll()
        n = len(data) if dlc is None else dlc
        msg = can.Message(
            arbitration_id=arb_id, data=data, dlc=n, is_extended_id=bool(flags & c_drive.FLAG_EXT),
            is_remote_frame=bool(flags & c_drive.FLAG_RTR), is_error_frame=bool(flags & c_drive.FLAG_ERR),
            is_fd=bool(flags & c_drive.FLAG_FD), check=False,
        )
        before = self.node.rx.counters.as_dict()
        self.node.handle(msg, self.now_s)
        rc = self.kit.rx(arb_id, data, self.tick, flags=flags, dlc=n)
        self.kit_statuses.append(rc)
        after = self.node.rx.counters.as_dict()
        # the kit's return code names the reason the emulator counted
        accepted = after["accepted"] > before["accepted"]
        assert (rc == 0) == accepted, f"kit returned {rc}, emulator accepted={accepted}"
        self._compare(f"rx {arb_id:#x} {data.hex()} flags {flags}")
        return rc


class Controller:
    """Sender side of a controller (protocol's E2E state: its session, the drive's as it
    learns it from the frames the Twin hands it, the counts n per message)."""

    def __init__(self, session: int = 0x3300_0000) -> None:
        self.e2e = E2EReceiver.for_controller(node_id=NODE, session=session)
        self.session_counter = 0
        self.reply_due = False  # a drive frame asked for one session frame at once

    @property
    def session(self) -> int:
        return self.e2e.own_s

    def hear(self, arb: int, data: bytes) -> None:
        res = self.e2e.classify(arb, data)
        if res.reply:
            self.reply_due = True

    def session_frame(self, *, reply: bool | None = None) -> bytes:
        r = self.reply_due if reply is None else reply
        self.reply_due = False
        msg, fv = self.e2e.session_message(self.session_counter, reply=r)
        self.session_counter = (self.session_counter + 1) & 0xFF
        return encode(msg, node_id=NODE, fv=fv)[1]

    def take(self, cmd: int, n: int | None) -> int:
        """n for the next frame of cmd (an explicit n: that one, nothing consumed). Before
        the drive's session is known the frame is sealed with receiver session 0 (what the
        drive must refuse: WRONG_SESSION)."""
        if n is not None:
            return n
        got = self.e2e.take_n(cmd)
        return self.e2e.next_n(cmd) if got is None else got

    @property
    def cmd_next(self) -> int:
        return self.e2e.next_n(CmdId.WHEEL_VOLTAGE_CMD)

    def cmd(self, u_r: int, u_l: int, *, enable: bool = True, mode: int = 0, n: int | None = None) -> bytes:
        n = self.take(CmdId.WHEEL_VOLTAGE_CMD, n)
        return encode_wheel_voltage_cmd(WheelVoltageCmd(n & 0xFFF, enable, mode, u_r, u_l), node_id=NODE,
                                        fv=self.e2e.fv(n))

    def control(self, req: int, *, cmd_next: int | None = None) -> bytes:
        n = self.take(CmdId.DRIVE_CONTROL, None)
        nxt = self.cmd_next if cmd_next is None else cmd_next
        return encode_drive_control(DriveControl(n & 0xFFF, req, nxt), node_id=NODE, fv=self.e2e.fv(n))

    def heartbeat(self, *, version: int = PROTOCOL_VERSION, state: int = 1) -> bytes:
        n = self.take(CmdId.CONTROLLER_HEARTBEAT, None)
        msg = ControllerHeartbeat(n & 0xFF, version, self.session & 0xFF, state, 0, 0)
        return encode_controller_heartbeat(msg, node_id=NODE, fv=self.e2e.fv(n))

    def handshake(self, t: Twin, *, strict: bool = True) -> None:
        """Session frames to the drive until both know each other (from cold: the drive's
        hello, this node's reply, the drive's reply, this node's refresh)."""
        t.listener = self
        for _ in range(4):
            if self.e2e.peer_s == t.node.session and t.node.rx.peer_s == self.session and not self.reply_due:
                return
            rc = t.rx(ID_CSESS, self.session_frame())
            assert rc == 0 or not strict, rc
        assert not strict, "no handshake"

    def kit_handshake(self, k: c_drive.CDrive, now: int) -> None:
        """The same with a kit alone (its sent frames taken from the host port's queue)."""
        for _ in range(4):
            for f in k.take():
                self.hear(f.arbitration_id, f.data)
            if not self.reply_due and self.e2e.peer_s:
                return
            assert k.rx(ID_CSESS, self.session_frame(), now) == 0
        raise AssertionError("no handshake")


def old_heartbeat(version: int, payload: bytes = bytes(5)) -> bytes:
    """A ControllerHeartbeat of a protocol-1 (CRC-8 in byte 0) or -2 (Profile 5 CRC) peer."""
    raw = bytearray(8)
    raw[2], raw[3] = 1, version
    raw[4:] = payload[:4].ljust(4, b"\0")
    if version == 1:
        raw[0] = crc8_v1(ID_HB, raw)
    else:
        crc = e2e_crc16(ID_HB, raw)
        raw[0], raw[1] = crc & 0xFF, crc >> 8
    return bytes(raw)


@pytest.fixture
def twin(kit_lib: Any) -> Iterator[Twin]:
    t = Twin(kit_lib)
    yield t
    t.close()


def enable(t: Twin, c: Controller) -> None:
    t.listener = c
    t.boot()
    c.handshake(t)
    assert t.rx(ID_HB, c.heartbeat()) == 0
    assert t.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0
    assert t.node.state == DriveState.RUNNING


def test_nominal_handshake_and_run(twin: Twin) -> None:
    c = Controller()
    enable(twin, c)
    for k in range(300):  # crosses the uint32 wrap of the tick and several status periods
        twin.wait(1)
        assert twin.rx(ID_CMD, c.cmd(1000 + k, -2000 - k)) == 0
        if k % 50 == 0:
            assert twin.rx(ID_HB, c.heartbeat()) == 0
    w = twin.kit.words()
    assert (w["u_r_mv"], w["u_l_mv"]) == (1299, -2299) and w["n_advance"] == 300
    assert (w["adv_u_r_mv"], w["adv_u_l_mv"]) == (1299, -2299)
    assert twin.kit.stats()["samples"] == 301  # the t = 0 feedback and one per command
    assert T0 < 1 << 32 <= twin.tick  # the kit's uint32 tick wrapped during the run
    assert twin.rx(ID_CTRL, c.control(DriveRequest.DISABLE)) == 0
    assert twin.kit.words()["state"] == DriveState.READY and twin.kit.words()["u_r_mv"] == 0


def test_identity_and_constants_at_the_handshake_and_at_1_hz(kit_lib: Any) -> None:
    """DriveIdentity + DriveConstants go out when the handshake completes (after its
    DriveStatus) and with every 10th periodic status, carrying the configured versions, the
    watchdog to the nearest ms and the robot constants; Python and C byte for byte."""
    from protocol.codec import decode_drive_constants, decode_drive_identity

    t = Twin(kit_lib, firmware_version=0x0107, hardware_revision=3)
    try:
        c = Controller()
        seen: list[tuple[int, bytes]] = []
        t.listener = c
        orig = c.hear

        def hear(arb: int, data: bytes) -> None:
            seen.append((arb, data))
            orig(arb, data)

        c.hear = hear  # type: ignore[method-assign]
        t.boot()
        c.handshake(t)
        ids = [a for a, _ in seen]
        id_ident, id_const = frame_id(NODE, CmdId.DRIVE_IDENTITY), frame_id(NODE, CmdId.DRIVE_CONSTANTS)
        i = ids.index(id_ident)  # right after the handshake's DriveStatus + DriveDiagnostics
        assert ids[i - 2 : i + 2] == [ID_STATUS, frame_id(NODE, CmdId.DRIVE_DIAGNOSTICS), id_ident, id_const], ids
        ident = decode_drive_identity(next(d for a, d in seen if a == id_ident))
        const = decode_drive_constants(next(d for a, d in seen if a == id_const))
        assert (ident.protocol_version, ident.firmware_version, ident.hardware_revision, ident.watchdog_ms) == (
            PROTOCOL_VERSION, 0x0107, 3, 50)
        assert (const.counts_per_rev, const.supply_mv) == (t.node.counts_per_rev, t.node.supply_mv)
        seen.clear()
        t.wait(2100)  # 21 status periods: 2 or 3 more of each
        assert 2 <= sum(a == id_ident for a, _ in seen) <= 3 and 2 <= sum(a == id_const for a, _ in seen) <= 3
        assert sum(a == ID_STATUS for a, _ in seen) >= 20
    finally:
        t.close()


def test_boot_self_test_holds_init_until_power_ok(kit_lib: Any) -> None:
    """cfg.self_test / PlantNodeConfig.self_test: the drive boots and talks (session frames,
    DriveStatus INIT once the handshake is done) but stays INIT, refusing ENABLE, until the
    board's self-test passes; then READY at once, and ENABLE works. Python and C alike."""
    t = Twin(kit_lib, self_test=True)
    try:
        c = Controller()
        t.listener = c
        t.boot()
        c.handshake(t)
        assert t.node.state == DriveState.INIT
        assert t.rx(ID_HB, c.heartbeat()) == 0
        assert t.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0  # accepted, not acted on
        t.wait(5)
        assert t.node.state == DriveState.INIT and t.kit.words()["state"] == DriveState.INIT
        t.node.power_ok(t.now_s)
        t.kit.power_ok(t.tick)
        t._compare("power ok")  # the READY DriveStatus went out at once, the same bytes
        assert t.node.state == DriveState.READY
        t.node.power_ok(t.now_s)  # once only: nothing more
        t.kit.power_ok(t.tick)
        t._compare("power ok again")
        assert t.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0
        assert t.node.state == DriveState.RUNNING
    finally:
        t.close()


def test_can_status_from_the_controller_register(twin: Twin) -> None:
    """ddmr_drive_can_status (a board's FDCAN/bxCAN status register): error-passive is
    counted and changes nothing; bus-off faults at once and CLEAR_FAULT is refused until the
    controller is back on the bus; counted on changes, not per call. Python and C alike."""
    from protocol.e2e import CanState

    c = Controller()
    enable(twin, c)

    def status(state: CanState) -> None:
        twin.node.can_status(state, twin.now_s)
        twin.kit.can_status(state, 130, 5, twin.tick)
        twin._compare(f"can status {state.name}")

    for _ in range(3):  # reported every period: counted once
        status(CanState.ERROR_PASSIVE)
    assert twin.node.state == DriveState.RUNNING and twin.node.rx.counters.error_passive == 1
    status(CanState.BUS_OFF)
    assert twin.node.state == DriveState.FAULT and twin.node.fault_flags == FaultFlag.BUS_OFF
    status(CanState.BUS_OFF)
    assert twin.node.stats.bus_off_events == 1
    status(CanState.ERROR_ACTIVE)
    assert not twin.node.bus_off and twin.node.rx.counters.bus_restarted == 1
    assert twin.rx(ID_CTRL, c.control(DriveRequest.CLEAR_FAULT)) == 0
    assert twin.node.state == DriveState.READY
    twin.node.can_status(7, twin.now_s)  # not a state: ignored by both
    twin.kit.can_status(7, 0, 0, twin.tick)
    twin._compare("can status 7")


def test_hardware_fault_latches_until_an_operator_clear_with_the_cause_gone(twin: Twin) -> None:
    """ddmr_drive_board_faults / PlantNode.board_faults: a hardware cause faults the drive at
    once (0 V) from any state; a bare CLEAR_FAULT is refused while it is latched (CAUSE_PRESENT
    while the cause holds, then OPERATOR_CLEAR_REQUIRED), OPERATOR_CLEAR while the cause holds
    (CAUSE_PRESENT), each refusal a DriveStatus at once with its reason; OPERATOR_CLEAR with
    the cause gone clears it. A new cause while FAULT goes out at once. Python and C alike,
    byte for byte."""
    from protocol.codec import ClearRefusal, decode_drive_status

    c = Controller()
    enable(twin, c)
    assert twin.rx(ID_CMD, c.cmd(3000, 3000)) == 0
    assert twin.node.u_mv == (3000, 3000)

    def causes(bits: int) -> None:
        twin.node.board_faults(bits, twin.now_s)
        assert twin.kit.board_faults(bits, twin.tick) == 0
        twin._compare(f"causes {bits:#x}")

    def last_status() -> tuple[int, int, int]:
        st = decode_drive_status(twin.last_status)
        return st.state, st.fault_flags, st.clear_refusal

    def request(req: DriveRequest) -> None:
        assert twin.rx(ID_CTRL, c.control(req)) == 0

    causes(FaultFlag.OVERCURRENT)
    assert last_status() == (DriveState.FAULT, FaultFlag.OVERCURRENT, ClearRefusal.NONE)
    assert twin.node.u_mv == (0, 0) and twin.kit.words()["u_r_mv"] == 0
    assert twin.rx(ID_CMD, c.cmd(3000, 3000)) == 0 and twin.node.u_mv == (0, 0)  # accepted, not applied
    causes(FaultFlag.OVERCURRENT)  # reported every period: one fault
    request(DriveRequest.CLEAR_FAULT)
    assert last_status() == (DriveState.FAULT, FaultFlag.OVERCURRENT, ClearRefusal.CAUSE_PRESENT)
    request(DriveRequest.OPERATOR_CLEAR)
    assert last_status() == (DriveState.FAULT, FaultFlag.OVERCURRENT, ClearRefusal.CAUSE_PRESENT)
    causes(FaultFlag.OVERCURRENT | FaultFlag.OVERTEMP)  # a second cause: its flag at once
    assert last_status() == (DriveState.FAULT, FaultFlag.OVERCURRENT | FaultFlag.OVERTEMP, ClearRefusal.CAUSE_PRESENT)
    causes(0)  # the causes went away: nothing clears by itself
    assert twin.node.state == DriveState.FAULT
    request(DriveRequest.CLEAR_FAULT)
    assert last_status()[2] == ClearRefusal.OPERATOR_CLEAR_REQUIRED
    request(DriveRequest.ENABLE)  # no way out of FAULT but a clear
    assert twin.node.state == DriveState.FAULT
    request(DriveRequest.OPERATOR_CLEAR)
    assert last_status() == (DriveState.READY, 0, ClearRefusal.NONE)
    assert (twin.node.stats.hardware_faults, twin.node.stats.clear_refusals) == (2, 3)
    request(DriveRequest.ENABLE)
    assert twin.node.state == DriveState.RUNNING
    # a cause while READY faults too; the other bits are refused, naming the allowed ones
    request(DriveRequest.DISABLE)
    causes(FaultFlag.UNDERVOLTAGE)
    assert twin.node.state == DriveState.FAULT
    from common.errors import ConfigError

    for bad in (FaultFlag.WATCHDOG, FaultFlag.BUS_OFF, 0x400, -1, True):
        with pytest.raises(ConfigError, match="fault_causes"):
            twin.node.board_faults(bad, twin.now_s)
        if isinstance(bad, int) and not isinstance(bad, bool) and bad >= 0:
            assert twin.kit.board_faults(bad, twin.tick) == c_drive.E_ARG
    twin._compare("bad causes: nothing changed")


def test_set_node_id_is_stored_in_ready_only(twin: Twin) -> None:
    """SET_NODE_ID hands the ID in cmd_next to the board's NVM (port.store_node_id) in READY
    only, and only an ID of 0..63; Python and C alike."""
    c = Controller()
    enable(twin, c)
    assert twin.rx(ID_CTRL, c.control(DriveRequest.SET_NODE_ID, cmd_next=7)) == 0  # RUNNING: refused
    assert twin.stored_ids == [] and twin.kit.words()["stored_node_id"] == -1
    assert twin.rx(ID_CTRL, c.control(DriveRequest.DISABLE)) == 0
    assert twin.rx(ID_CTRL, c.control(DriveRequest.SET_NODE_ID, cmd_next=64)) == 0  # not an ID
    assert twin.rx(ID_CTRL, c.control(DriveRequest.SET_NODE_ID, cmd_next=7)) == 0
    assert twin.stored_ids == [7] and twin.kit.words()["stored_node_id"] == 7
    assert twin.node.stats.node_id_stores == 1 and twin.node.state == DriveState.READY


def test_a_communication_fault_clears_with_a_bare_clear_fault(twin: Twin) -> None:
    """The watchdog (a communication fault) clears with CLEAR_FAULT, which a controller may
    send on its own; so does OPERATOR_CLEAR. Python and C alike."""
    from protocol.codec import ClearRefusal

    c = Controller()
    enable(twin, c)
    for req in (DriveRequest.CLEAR_FAULT, DriveRequest.OPERATOR_CLEAR):
        twin.wait(60)  # no command: the watchdog trips
        assert twin.node.state == DriveState.FAULT and twin.node.fault_flags == FaultFlag.WATCHDOG
        assert twin.rx(ID_CTRL, c.control(req)) == 0
        assert twin.node.state == DriveState.READY and twin.node.clear_refusal == ClearRefusal.NONE
        assert twin.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0
    assert twin.node.stats.clear_refusals == 0


def test_every_rejection_class(twin: Twin) -> None:
    c = Controller()
    enable(twin, c)
    for _ in range(5):
        twin.wait(1)
        assert twin.rx(ID_CMD, c.cmd(400, 400)) == 0
    good = c.cmd(500, 500)
    assert twin.rx(ID_CMD, good) == 0
    assert twin.rx(ID_CMD, good) == -2  # REPEAT
    # the frames rejected here carry an n of their own without using the sender's count
    nxt = c.cmd_next
    bad = bytearray(c.cmd(600, 600, n=nxt))
    bad[5] ^= 0x10
    assert twin.rx(ID_CMD, bytes(bad)) == -4  # BAD_CRC
    assert twin.rx(ID_CMD, c.cmd(700, 700, n=nxt - 3)) == -3  # STALE: a genuine late frame
    # beyond the window or the time bound (1 period + 3): the candidate n is the older one
    # with those bits, which the CRC refuses
    assert twin.rx(ID_CMD, c.cmd(700, 700, n=nxt + 3000)) == -4
    assert twin.rx(ID_CMD, c.cmd(700, 700, n=nxt + 10)) == -4
    assert twin.rx(ID_CMD, c.cmd(700, 700, n=nxt + 4096)) == -4  # the next frame's bits, 4096 on
    assert twin.rx(ID_CMD, c.cmd(800, 800, n=nxt)[:6]) == -5  # WRONG_DLC
    assert twin.rx(frame_id(2, CmdId.WHEEL_VOLTAGE_CMD), c.cmd(800, 800, n=nxt)) == -6  # other node
    assert twin.rx(frame_id(NODE, CmdId.DRIVE_STATUS), c.cmd(800, 800, n=nxt)) == -6  # not drive-received
    assert twin.rx(ID_DSESS, c.cmd(800, 800, n=nxt)) == -6
    assert twin.rx(ID_CMD, c.cmd(800, 800, n=nxt), flags=c_drive.FLAG_EXT) == -6
    assert twin.rx(ID_CMD, c.cmd(800, 800, n=nxt), flags=c_drive.FLAG_RTR) == -7  # NOT_DATA
    assert twin.rx(ID_CMD, c.cmd(800, 800, n=nxt), flags=c_drive.FLAG_FD) == -7
    lim = twin.node.max_cmd_mv
    assert lim == twin.kcfg.max_cmd_mv == 25200
    assert twin.rx(ID_CMD, c.cmd(lim + 1, 0)) == c_drive.E_IMPLAUSIBLE
    assert twin.rx(ID_CMD, c.cmd(0, -lim - 1)) == c_drive.E_IMPLAUSIBLE
    # the implausible frames' counters were taken back: this frame is 3 ahead of the last
    # accepted one (the two implausible frames used counters), within the time bound
    # (1 drive period since it, lockstep, + 3)
    assert twin.rx(ID_CMD, c.cmd(lim, -lim)) == 0
    assert twin.kit.rx_counters()["counter_skip"] == 1 and twin.kit.rx_counters()["lost_frames"] == 2
    assert twin.rx(ID_CMD, c.cmd(100, 100, enable=False)) == 0  # accepted, brakes
    assert twin.kit.words()["u_r_mv"] == 0
    assert twin.rx(ID_CMD, c.cmd(100, 100, mode=3)) == 0  # reserved mode: brakes
    assert twin.kit.words()["u_r_mv"] == 0
    # sessions: a DriveControl sealed for another drive session or by another controller
    # session fails the CRC (the CRC binds every frame to both sessions)
    n = c.e2e.next_n(CmdId.DRIVE_CONTROL)
    for fv in ((n, c.session, SESSION + 1), (n, c.session - 1, SESSION)):
        frame = encode_drive_control(DriveControl(n & 0xFFF, DriveRequest.DISABLE, c.cmd_next), node_id=NODE, fv=fv)
        assert twin.rx(ID_CTRL, frame) == -4
    assert twin.kit.words()["state"] == DriveState.RUNNING
    # version: a version-2 byte under the v3 CRC, a protocol-2 heartbeat (Profile 5 CRC) and a
    # protocol-1 one (CRC-8 in byte 0)
    assert twin.rx(ID_HB, c.heartbeat(version=2)) == -8
    assert twin.rx(ID_HB, old_heartbeat(2)) == -8
    assert twin.rx(ID_HB, old_heartbeat(1)) == -8
    # error frames: error-passive (TX and RX) is counted, not bus-off: still RUNNING
    for passive in (bytes((0, 0x20, 0, 0, 0, 0, 0, 0)), bytes((0, 0x10, 0, 0, 0, 0, 0, 0))):
        assert twin.rx(CAN_ERR_CRTL, passive, flags=c_drive.FLAG_ERR) == -10
        assert twin.kit.words()["state"] == DriveState.RUNNING and twin.kit.words()["fault_flags"] == 0
    # bus-off -> FAULT BUS_OFF, CLEAR_FAULT refused until the bus is back
    assert twin.rx(CAN_ERR_BUSOFF, bytes(8), flags=c_drive.FLAG_ERR) == -10
    assert twin.kit.words()["state"] == DriveState.FAULT and twin.kit.words()["fault_flags"] == 0x100
    assert twin.rx(ID_CTRL, c.control(DriveRequest.CLEAR_FAULT)) == 0  # accepted frame: bus is back
    assert twin.kit.words()["state"] == DriveState.READY
    assert twin.rx(CAN_ERR_BUSOFF, bytes(8), flags=c_drive.FLAG_ERR) == -10
    assert twin.rx(CAN_ERR_RESTARTED, bytes(8), flags=c_drive.FLAG_ERR) == -10
    assert twin.kit.words()["bus_off"] == 0
    counters = twin.kit.rx_counters()
    for name in ("counter_repeat", "counter_stale", "bad_crc", "wrong_dlc", "unknown_id", "not_data",
                 "wrong_version", "error_frames", "implausible", "bus_off", "error_passive", "bus_restarted"):
        assert counters[name] > 0, name


@pytest.mark.parametrize("start", [0xFFFFFFF0, 0xFFFFFFF0 - 60, 5])
def test_watchdog_expiry_brakes_on_time(kit_lib: Any, start: int) -> None:
    t = Twin(kit_lib)
    try:
        t.tick = start
        c = Controller()
        enable(t, c)
        assert t.rx(ID_CMD, c.cmd(3000, 3000)) == 0
        last = t.tick
        # heartbeats keep coming, commands do not: they must not feed the command watchdog
        while t.kit.words()["state"] == DriveState.RUNNING:
            t.wait(1)
            if (t.tick - last) % 20 == 0:
                t.rx(ID_HB, c.heartbeat())
            assert t.tick - last < 200
        # trips at the first tick with elapsed * T > 50 ms: 52 ticks of 1/1024 s
        assert t.tick - last == 52 == t.kcfg.watchdog_ticks + 1
        w = t.kit.words()
        assert w["fault_flags"] == 0x001 and (w["u_r_mv"], w["u_l_mv"]) == (0, 0)
        assert t.kit.stats()["watchdog_trips"] == 1
        # commands in FAULT are accepted (they feed nothing) but never applied
        assert t.rx(ID_CMD, c.cmd(3000, 3000)) == 0
        assert t.kit.words()["u_r_mv"] == 0
        assert t.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0  # refused in FAULT
        assert t.kit.words()["state"] == DriveState.FAULT
        assert t.rx(ID_CTRL, c.control(DriveRequest.CLEAR_FAULT)) == 0
        assert t.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0
        assert t.rx(ID_CMD, c.cmd(-4000, 4000)) == 0
        assert t.kit.words()["u_l_mv"] == 4000
    finally:
        t.close()


def test_controller_lost(twin: Twin) -> None:
    c = Controller()
    enable(twin, c)
    for _ in range(600):  # commands keep coming, heartbeats do not
        twin.wait(1)
        twin.rx(ID_CMD, c.cmd(10, 10))
        if twin.kit.words()["state"] != DriveState.RUNNING:
            break
    assert twin.kit.words()["fault_flags"] == 0x002
    assert twin.kit.stats()["controller_lost_trips"] == 1


def test_controller_reboot_and_reenable(twin: Twin) -> None:
    c = Controller(session=0x1000)
    enable(twin, c)
    assert twin.rx(ID_CMD, c.cmd(2000, 2000)) == 0
    old = [c.control(DriveRequest.CLEAR_FAULT), c.cmd(2000, 2000)]
    c2 = Controller(session=0x1001)  # the controller restarted: a greater session, a hello
    twin.listener = c2
    assert twin.rx(ID_CSESS, c2.session_frame()) == 0
    w = twin.kit.words()
    assert w["state"] == DriveState.FAULT and w["fault_flags"] == 0x200 and w["u_r_mv"] == 0
    assert twin.kit.rx_counters()["peer_reboots"] == 1 and twin.kit.stats()["controller_reboots"] == 1
    assert twin.node.rx.peer_s == 0  # the old session dropped: nothing of it is accepted
    assert twin.rx(ID_CTRL, old[0]) == -9
    c2.handshake(twin)
    assert twin.rx(ID_CTRL, old[0]) == -4  # the old session's frames fail the CRC
    assert twin.rx(ID_CMD, old[1]) == -4
    assert twin.rx(ID_CMD, c2.cmd(2000, 2000)) == 0  # accepted, not applied
    assert twin.kit.words()["u_r_mv"] == 0
    assert twin.rx(ID_CTRL, c2.control(DriveRequest.ENABLE)) == 0  # refused in FAULT
    assert twin.kit.words()["state"] == DriveState.FAULT
    assert twin.rx(ID_CTRL, c2.control(DriveRequest.CLEAR_FAULT)) == 0
    assert twin.rx(ID_CTRL, c2.control(DriveRequest.ENABLE)) == 0
    assert twin.rx(ID_CMD, c2.cmd(2100, 2200)) == 0
    assert twin.kit.words()["u_l_mv"] == 2200


def test_controller_renewal_is_a_new_session(twin: Twin) -> None:
    """The controller renews its session (S + 1, after a feedback outage its counters cannot
    size): the drive learns it by rule 1 (folded with the drive's session), counts it as a
    new controller session, FAULT with CONTROLLER_REBOOT while RUNNING, every stream from n 0."""
    c = Controller()
    enable(twin, c)
    for _ in range(5):
        assert twin.rx(ID_CMD, c.cmd(1500, 1500)) == 0
    before = c.cmd(1500, 1500)
    c.e2e.renew(c.session + 1)
    assert twin.rx(ID_CSESS, c.session_frame()) == 0
    w = twin.kit.words()
    assert w["state"] == DriveState.FAULT and w["fault_flags"] == 0x200
    assert twin.node.rx.peer_s == c.session and twin.kit.stats()["controller_reboots"] == 1
    assert twin.rx(ID_CMD, before) == -4  # recorded under the old pair
    assert twin.rx(ID_CTRL, c.control(DriveRequest.CLEAR_FAULT)) == 0
    assert twin.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0
    assert twin.rx(ID_CMD, c.cmd(1600, 1700)) == 0 and twin.kit.words()["u_l_mv"] == 1700


def test_enable_resyncs_the_command_stream_to_cmd_next(twin: Twin) -> None:
    """After a command outage longer than the window the drive's reference is too old for
    the counter bits to say where the stream is: the ENABLE's cmd_next moves it there, never
    backwards (an ENABLE naming an older n changes nothing)."""
    c = Controller()
    enable(twin, c)
    assert twin.rx(ID_CMD, c.cmd(100, 100)) == 0
    twin.wait(60)  # the watchdog trips
    assert twin.kit.words()["state"] == DriveState.FAULT
    for _ in range(5000):  # sent, never arrived
        c.cmd(0, 0)
    late = c.cmd(1, 1)
    assert twin.rx(ID_CMD, late) == -4  # 5001 ahead: not in the window
    assert twin.rx(ID_CTRL, c.control(DriveRequest.CLEAR_FAULT)) == 0
    assert twin.rx(ID_CTRL, c.control(DriveRequest.ENABLE, cmd_next=3)) == 0  # backwards: no resync
    assert twin.kit.words()["state"] == DriveState.RUNNING
    assert twin.rx(ID_CMD, c.cmd(200, 300, n=c.cmd_next)) == -4
    assert twin.rx(ID_CTRL, c.control(DriveRequest.DISABLE)) == 0
    assert twin.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0  # names the next n
    assert twin.rx(ID_CMD, c.cmd(200, 300)) == 0 and twin.kit.words()["u_l_mv"] == 300
    assert twin.rx(ID_CMD, late) == -3  # now behind the reference: a late frame of the pair


def test_drive_reboot(kit_lib: Any) -> None:
    """A rebooted drive (a greater session, its hello): the controller drops the old one,
    answers, the frames of the old pair fail the CRC; every stream and the sample count
    restart at n 0."""
    t = Twin(kit_lib)
    try:
        c = Controller()
        enable(t, c)
        for _ in range(10):
            t.rx(ID_CMD, c.cmd(5000, 5000))
        recorded = [c.control(DriveRequest.ENABLE), c.cmd(5000, 5000)]
    finally:
        t.close()
    t2 = Twin(kit_lib, session=SESSION + 1)
    try:
        t2.listener = c
        t2.boot()  # its hello: the controller drops the old drive session and answers
        assert c.e2e.peer_s == 0 and c.reply_due
        assert t2.rx(ID_CTRL, recorded[0]) == -9  # no controller session known yet
        c.handshake(t2)
        assert t2.rx(ID_CTRL, recorded[0]) == -4 and t2.rx(ID_CMD, recorded[1]) == -4
        assert t2.kit.words()["state"] == DriveState.READY
        assert t2.rx(ID_HB, c.heartbeat()) == 0
        assert t2.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0
        assert t2.rx(ID_CMD, c.cmd(700, 800)) == 0
        assert t2.kit.words()["sample_count"] == 1 and t2.kit.words()["u_l_mv"] == 800
    finally:
        t2.close()


def test_wrong_version_and_no_session(twin: Twin) -> None:
    c = Controller()
    twin.listener = c
    twin.boot()
    # nothing from the controller can be checked before its session is known
    assert twin.rx(ID_CMD, c.cmd(1, 1)) == -9 and twin.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == -9
    # except an older protocol's heartbeat, told by its old CRC
    assert twin.rx(ID_HB, old_heartbeat(2)) == -8 and twin.rx(ID_HB, old_heartbeat(1)) == -8
    # a session frame of another version: the v3 CRC with byte 3 != 3, or the Profile 5 CRC
    bad = bytearray(c.session_frame(reply=False))
    bad[3] = 2
    crc = e2e_crc16(ID_CSESS, bad)
    bad[0], bad[1] = crc & 0xFF, crc >> 8
    assert twin.rx(ID_CSESS, bytes(bad)) == -8
    c.handshake(twin)
    for v in (0, 1, 2, 255):
        assert twin.rx(ID_HB, c.heartbeat(version=v)) == -8
    assert twin.kit.words()["state"] == DriveState.READY
    assert twin.kit.rx_counters()["wrong_version"] == 7 and twin.kit.rx_counters()["wrong_session"] == 2


def test_session_frames_replayed_and_stale(twin: Twin) -> None:
    """Old session frames teach the drive nothing: a hello of the known session is taken and
    changes nothing (as a refresh: no reply), a folded frame of a smaller one is STALE; a frame
    folded with an old drive session fails the CRC."""
    c = Controller(session=0x2000)
    recorded_hello = c.session_frame(reply=False)
    enable(twin, c)
    assert twin.rx(ID_CSESS, recorded_hello) == 0  # its hello again: nothing changes
    assert twin.node.rx.peer_s == c.session and twin.node.rx.hello_from == 0
    assert twin.rx(ID_CSESS, c.session_frame(reply=False)) == 0  # a refresh
    assert twin.node.rx.peer_s == c.session
    c_old = Controller(session=0x1FFF)
    c_old.e2e.sessions["Drive"] = SESSION
    assert twin.rx(ID_CSESS, c_old.session_frame(reply=False)) == -3  # folded, smaller
    c_old.e2e.sessions["Drive"] = SESSION - 1
    assert twin.rx(ID_CSESS, c_old.session_frame(reply=False)) == -4  # folded with another drive session
    assert twin.kit.words()["state"] == DriveState.RUNNING


def test_session_is_checked(kit_lib: Any) -> None:
    """cfg.session 0 is refused by the kit itself; out of 32 bits by the binding, naming it."""
    from common.errors import ConfigError

    for bad in (0, -1, 1 << 32):
        with pytest.raises(ConfigError, match=r"drive_kit\.session"):
            c_drive.CDrive(kit_lib, c_drive.DriveKitConfig(session=bad))
    h = ctypes.create_string_buffer(int(kit_lib.ddmr_host_drive_size()))
    rc = kit_lib.ddmr_host_drive_init(ctypes.cast(h, ctypes.c_void_p), 1, 0, 1, 1000, 50, 1, 500, 100, 25200,
                                      c_drive.ReadCb(), c_drive.AdvanceCb())
    assert rc == c_drive.E_ARG  # ddmr_drive_init: session 0 is an init error
    k = c_drive.CDrive(kit_lib, c_drive.DriveKitConfig(session=0xFFFFFFFF))
    k.boot(0)
    (f,) = k.take()  # a cold boot sends its DriveSession only, the full 32-bit session in it
    assert f.arbitration_id == ID_DSESS and f.data[4:8] == b"\xff\xff\xff\xff" and f.data[3] == PROTOCOL_VERSION


def test_send_errors_and_bus_off_on_send(kit_lib: Any) -> None:
    """Kit only (the emulator's send errors come from python-can): a failed send is counted,
    a bus-off send faults at once."""
    k = c_drive.CDrive(kit_lib, c_drive.DriveKitConfig())
    k.boot(0)
    k.take()
    k.set_send_rc(c_drive.SEND_FAILED)
    k.poll(200)  # the status period: only the DriveSession goes out before a handshake
    assert k.stats()["send_errors"] == 1 and k.words()["state"] == DriveState.READY
    k.set_send_rc(c_drive.SEND_BUS_OFF)
    k.poll(400)
    assert k.words()["state"] == DriveState.FAULT and k.words()["fault_flags"] == 0x100
    assert k.words()["bus_off"] == 1 and k.stats()["bus_off_events"] >= 1


def test_realtime_period_watchdog(kit_lib: Any) -> None:
    """A board: one ddmr_drive_period per 1 ms tick; commands between ticks, kit only
    (the emulator's side of the boundary: test_watchdog_trips_after_exactly_the_documented_
    periods_as_the_emulator); trip exactly at 51 ticks after the last command with
    watchdog_ticks = 50, across the tick wrap."""
    k = c_drive.CDrive(kit_lib, c_drive.DriveKitConfig(lockstep=False, session=9))
    c = Controller()
    now = 0xFFFFFFFF - 20
    k.boot(now)
    fb_id = frame_id(1, CmdId.ENCODER_FEEDBACK)
    c.kit_handshake(k, now)
    assert k.rx(ID_HB, c.heartbeat(), now) == 0
    assert k.rx(ID_CTRL, c.control(DriveRequest.ENABLE), now) == 0
    k.take()
    for _ in range(30):
        now = (now + 1) & 0xFFFFFFFF
        k.period(now)
        assert k.rx(ID_CMD, c.cmd(1200, 1300), now) == 0
    feedback = [f for f in k.take() if f.arbitration_id == fb_id]
    # the pair's first feedback (the first period after the handshake) carries n 0
    assert [int.from_bytes(f.data[2:4], "little") & 0xFFF for f in feedback] == list(range(30))
    assert k.words()["u_r_mv"] == 1200 and k.words()["n_advance"] == 0
    last = now
    while k.words()["state"] == DriveState.RUNNING:
        now = (now + 1) & 0xFFFFFFFF
        k.period(now)
    assert (now - last) & 0xFFFFFFFF == 51 and k.words()["u_r_mv"] == 0


def test_the_port_clock_holds_host_stalls_and_never_runs_backwards(kit_lib: Any) -> None:
    """Realtime on the host port's CLOCK_MONOTONIC with the stall hold of the C drive node
    (3 ms): between any two reads the clock advances by 0 to 3 ms whatever the host did in
    between (sleeps of up to 60 ms here, any preemption on a loaded machine), and a gap over
    3 ms is held and counted. A hold measured outside the port, around the calls, set the
    clock back behind an accepted command under a CPU hog (the watchdog tripped at once)."""
    import time

    k = c_drive.CDrive(kit_lib, c_drive.DriveKitConfig(lockstep=False, session=9, tick_hz=1_000_000))
    k.use_monotonic()
    k.set_stall_hold(3000)
    prev = k.now()
    steps = []
    for pause_s in (0.0, 0.001, 0.0, 0.01, 0.06, 0.0, 0.002, 0.03, 0.0):
        time.sleep(pause_s)
        now = k.now()
        steps.append((now - prev) & 0xFFFFFFFF)
        prev = now
    assert all(0 <= d <= 3000 for d in steps), steps
    holds, held = k.holds()
    assert holds >= 3 and held >= (0.01 + 0.06 + 0.03 - 3 * 0.003) * 1e6, (holds, held)


def test_watchdog_trips_after_exactly_the_documented_periods_as_the_emulator(kit_lib: Any) -> None:
    """The kit's half of tests/hil/test_plant_node.py's boundary test, on the same rule
    (docs/PROTOCOL.md: no command accepted for *more than* the timeout, in whole ticks) at
    the 1 kHz period tick of a board: never after N = 50 periods without a command, always
    at the N + 1-th, cmd_age N + 1 ms in the FAULT status, 0 V; across the tick wrap."""
    p = ProtocolParams()
    n = p.watchdog_timeout_ms * p.inner_hz // 1000
    cfg = c_drive.kit_config_for(
        watchdog_timeout_s=p.watchdog_timeout_ms / 1000, controller_lost_timeout_s=None, status_period_s=0.1,
        max_cmd_mv=25200, tick_hz=p.inner_hz, node_id=NODE, session=9, lockstep=False,
    )
    assert cfg.watchdog_ticks == n
    k = c_drive.CDrive(kit_lib, cfg)
    c = Controller()
    now = 0xFFFFFFFF - 300  # wraps during the trials
    status_id = frame_id(NODE, CmdId.DRIVE_STATUS)
    k.boot(now)
    c.kit_handshake(k, now)
    assert k.rx(ID_HB, c.heartbeat(), now) == 0
    assert k.rx(ID_CTRL, c.control(DriveRequest.ENABLE), now) == 0
    for trial in range(12):
        for _ in range(trial % 5 + 1):
            now = (now + 1) & 0xFFFFFFFF
            k.period(now)
            assert k.rx(ID_CMD, c.cmd(1000, 1000), now) == 0
        k.take()
        for i in range(1, n + 1):
            now = (now + 1) & 0xFFFFFFFF
            k.poll(now)
            k.period(now)
            assert k.words()["state"] == DriveState.RUNNING, (trial, i)
        now = (now + 1) & 0xFFFFFFFF
        k.poll(now)  # the N + 1-th period without a command: housekeeping first, as a board
        k.period(now)
        w = k.words()
        assert w["state"] == DriveState.FAULT and w["fault_flags"] == 0x001 and (w["u_r_mv"], w["u_l_mv"]) == (0, 0)
        faults = [decode_drive_status(f.data) for f in k.take() if f.arbitration_id == status_id]
        assert [st.cmd_age_ms for st in faults if st.state == DriveState.FAULT] == [n + 1], faults
        assert k.stats()["watchdog_trips"] == trial + 1
        assert k.rx(ID_CTRL, c.control(DriveRequest.CLEAR_FAULT), now) == 0
        assert k.rx(ID_CTRL, c.control(DriveRequest.ENABLE), now) == 0
        assert k.words()["state"] == DriveState.RUNNING
    assert now < 0x1000  # the trials crossed the wrap


def test_freshness_time_bound_realtime(kit_lib: Any) -> None:
    """Both implementations bound a command's counter delta by the drive periods since the
    last accepted one + 3: a replay whose 12-bit counter wraps round to look 1,096 ahead one
    period after the last command is taken for the older n it is and STALE; a genuine gap of
    e periods (an outage shorter than the watchdog) is accepted; one period after a command
    delta 4 is, 5 is not (its candidate is the older n with those bits: BAD_CRC)."""
    t = Twin(kit_lib, mode="realtime")
    try:
        c = Controller()
        t.listener = c
        t.boot()
        c.handshake(t)
        t.rx(ID_HB, c.heartbeat())
        assert t.rx(ID_CTRL, c.control(DriveRequest.ENABLE)) == 0
        sent: list[bytes] = []
        for k in range(3100):  # commands 0..3099, one per period: beyond the counter's half range
            t.period()
            sent.append(c.cmd(k % 500, -(k % 700)))
            assert t.rx(ID_CMD, sent[-1]) == 0
            if k % 90 == 0:
                t.rx(ID_HB, c.heartbeat())
        assert t.kit.rx_counters()["counter_stale"] == 0
        t.period()
        # sent[-1 - a] is a frames old; a in [2049, 4095] wraps to look 4096 - a ahead
        for age in (3000, 2100):  # counter 99: 1,096 ahead; counter 999: 1,996 ahead
            old = sent[-1 - age]
            delta = (int.from_bytes(old[2:4], "little") - (c.cmd_next - 1)) & 0xFFF
            assert delta == 4096 - age  # inside the plain window: only the time bound rejects it
            assert t.rx(ID_CMD, old) == -3
        assert t.kit.rx_counters()["counter_stale"] == 2
        # a genuine outage of 20 periods: the next command is 21 ahead, allowed 21 + 3
        for _ in range(20):
            t.period()
            c.cmd(0, 0)  # sent, lost
        t.period()
        assert t.rx(ID_CMD, c.cmd(10, 10)) == 0
        assert t.kit.rx_counters()["counter_skip"] == 1 and t.kit.rx_counters()["lost_frames"] == 20
        # elapsed 1 period: delta 4 accepted (1 + 3), delta 5 not
        t.period()
        c.cmd(0, 0)
        c.cmd(0, 0)
        c.cmd(0, 0)
        assert t.rx(ID_CMD, c.cmd(20, 20)) == 0
        t.period()
        for _ in range(4):
            c.cmd(0, 0)
        assert t.rx(ID_CMD, c.cmd(30, 30)) == -4
    finally:
        t.close()


def test_freshness_time_bound_lockstep(twin: Twin) -> None:
    """Lockstep emulation: one drive period per accepted command, so a wrapped replay right
    after a command (1 period) is STALE, a gap of 4 (3 lost commands) is not."""
    c = Controller()
    enable(twin, c)
    sent = []
    for k in range(2100):
        twin.wait(1)
        sent.append(c.cmd(k % 300, 0))
        assert twin.rx(ID_CMD, sent[-1]) == 0
        if k % 90 == 0:
            assert twin.rx(ID_HB, c.heartbeat()) == 0
    assert twin.rx(ID_CMD, sent[-2053]) == -3  # 2053 old: looks 2043 ahead
    assert twin.rx(ID_CMD, sent[-4]) == -3  # 4 old: behind (not newer)
    for _ in range(3):
        c.cmd(0, 0)
    assert twin.rx(ID_CMD, c.cmd(5, 5)) == 0
    assert twin.kit.rx_counters()["lost_frames"] == 3


def test_realtime_board_path_matches_the_emulator(kit_lib: Any) -> None:
    """The board's path (ddmr_drive_period once per drive period, commands in between)
    against the emulator's realtime tick loop: sample 0 at boot, t = 0 at the first period
    after ENABLE, the sample count advancing in every state, the watchdog on the tick clock."""
    t = Twin(kit_lib, mode="realtime")
    try:
        c = Controller()
        t.listener = c
        t.boot()
        for _ in range(3):
            t.period()
        c.handshake(t)
        t.rx(ID_HB, c.heartbeat())
        t.rx(ID_CTRL, c.control(DriveRequest.ENABLE))
        for k in range(200):  # wraps the kit's tick
            t.period()
            t.rx(ID_CMD, c.cmd(100 * k - 9000, 50 * k))
            if k % 100 == 0:
                t.rx(ID_HB, c.heartbeat())
        w = t.kit.words()
        assert w["state"] == DriveState.RUNNING and w["sample_count"] == 203 and w["n_advance"] == 0
        assert t.kit.stats()["samples"] == 200
        start = t.tick
        while t.kit.words()["state"] == DriveState.RUNNING:
            t.period()
            assert t.tick - start < 200
        assert t.tick - start == 52 and t.kit.words()["fault_flags"] == 0x001
        t.rx(ID_CTRL, c.control(DriveRequest.CLEAR_FAULT))
        t.rx(ID_CTRL, c.control(DriveRequest.ENABLE))
        t.period()
        t.rx(ID_CMD, c.cmd(1234, -1234))
        assert t.kit.words()["u_r_mv"] == 1234
    finally:
        t.close()


# --- hypothesis: random frame sequences ----------------------------------------------

_ids = st.sampled_from([ID_CMD, ID_CTRL, ID_HB, ID_CSESS, frame_id(NODE, CmdId.DRIVE_STATUS),
                        frame_id(2, CmdId.WHEEL_VOLTAGE_CMD)])
# n of a command relative to the controller's next one: None the next (consumed), <= 0 an
# earlier n (a late frame or a replay of its n), > 0 a jump ahead (the frames between lost)
_n_offsets = st.sampled_from([None, None, None, None, 0, -1, -3, -2049, 2, 7, 2046, 2048, 4095, 4096])


@st.composite
def _op(draw: Any) -> tuple[Any, ...]:
    kind = draw(st.sampled_from(["cmd", "cmd", "cmd", "control", "control", "hb", "session", "replay", "corrupt",
                                 "raw", "error", "causes", "wait"]))
    if kind == "causes":  # the board's fault monitor: hardware causes come and go
        return ("causes", draw(st.sampled_from([0, 0, 0x010, 0x020, 0x030, 0x008])))
    if kind == "cmd":
        return ("cmd", draw(st.integers(-32768, 32767)), draw(st.integers(-32768, 32767)), draw(st.booleans()),
                draw(st.sampled_from([0, 0, 0, 5])), draw(_n_offsets))
    if kind == "control":
        return ("control", draw(st.integers(0, 15)), draw(st.sampled_from([0, 0, 0, -5, 3, 5000])))
    if kind == "hb":
        return ("hb", draw(st.sampled_from([PROTOCOL_VERSION] * 4 + [0, 2, -1, -2])))
    if kind == "session":
        return ("session", draw(st.sampled_from(["periodic", "periodic", "handshake", "reboot", "renew", "hello"])))
    if kind == "replay":
        return ("replay", draw(st.integers(0, 10_000)))
    if kind == "corrupt":
        return ("corrupt", draw(st.integers(0, 63)))
    if kind == "raw":
        return ("raw", draw(_ids), draw(st.binary(min_size=0, max_size=8)),
                draw(st.sampled_from([0, 0, 0, c_drive.FLAG_EXT, c_drive.FLAG_RTR, c_drive.FLAG_FD])))
    if kind == "error":
        return ("error", draw(st.sampled_from([CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED, 0x001])),
                draw(st.binary(min_size=0, max_size=8)))
    return ("wait", draw(st.integers(0, 80)))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=st.lists(_op(), min_size=1, max_size=60), enable_first=st.booleans(), realtime=st.booleans())
def test_random_sequences_match_the_emulator(
    kit_lib: Any, ops: list[tuple[Any, ...]], enable_first: bool, realtime: bool
) -> None:
    """Random traffic to both drives, every step compared (Twin): commands with any n, requests
    with any cmd_next, heartbeats of any version, session frames (periodic, a handshake, a
    rebooted controller's hello, a renewal, an old hello), replays of any earlier frame,
    corruption, raw frames, error frames, hardware fault causes coming and going, time passing."""
    t = Twin(kit_lib, mode="realtime" if realtime else "lockstep")
    sent: list[tuple[int, bytes]] = []

    def time_passes(ticks: int) -> None:
        for _ in range(ticks):
            if realtime:
                t.period()  # the drive clock is its period count
            else:
                t.wait(1)

    def to_drive(arb: int, data: bytes, flags: int = 0) -> None:
        sent.append((arb, data))
        t.rx(arb, data, flags=flags)

    try:
        c = Controller()
        first_hello = c.session_frame(reply=False)
        if enable_first:
            enable(t, c)
        else:
            t.listener = c
            t.boot()
        last = c.cmd(0, 0)
        for op in ops:
            time_passes(1)
            if op[0] == "cmd":
                _, u_r, u_l, en, mode, off = op
                n = None
                if off is not None:
                    n = max(0, c.cmd_next + off)
                    if off > 0:  # the frames between were sent and lost
                        c.e2e.tx_n[CmdId.WHEEL_VOLTAGE_CMD] = n + 1
                last = c.cmd(u_r, u_l, enable=en, mode=mode, n=n)
                to_drive(ID_CMD, last)
            elif op[0] == "control":
                _, req, off = op
                to_drive(ID_CTRL, c.control(req, cmd_next=max(0, c.cmd_next + off)))
            elif op[0] == "hb":
                version = op[1]
                to_drive(ID_HB, old_heartbeat(-version) if version < 0 else c.heartbeat(version=version))
            elif op[0] == "session":
                what = op[1]
                if what == "reboot":
                    c = Controller(session=c.session + 1 + len(sent))
                    t.listener = c
                elif what == "renew":
                    c.e2e.renew(c.session + 1)
                if what == "handshake":
                    c.handshake(t, strict=False)
                elif what == "hello":
                    to_drive(ID_CSESS, first_hello)
                else:
                    to_drive(ID_CSESS, c.session_frame())
            elif op[0] == "replay":
                if sent:
                    to_drive(*sent[op[1] % len(sent)])
            elif op[0] == "corrupt":
                bad = bytearray(last)
                bad[op[1] // 8] ^= 1 << (op[1] % 8)
                to_drive(ID_CMD, bytes(bad))
            elif op[0] == "raw":
                _, arb, data, flags = op
                t.rx(arb, data, flags=flags)
            elif op[0] == "error":
                _, cls, data = op
                t.rx(cls, data, flags=c_drive.FLAG_ERR)
            elif op[0] == "causes":
                t.node.board_faults(op[1], t.now_s)
                assert t.kit.board_faults(op[1], t.tick) == 0
                t._compare(f"causes {op[1]:#x}")
            else:
                time_passes(op[1])
    finally:
        t.close()


def test_m4_objects_have_no_float_or_heap_symbols() -> None:
    """The kit and the exported E2E C compiled for the Cortex-M4 (soft-float ABI): a float
    or double operation would appear as an undefined __aeabi_f*/__aeabi_d* helper."""
    art = c_drive.ensure_built()
    undefined: set[str] = set()
    for name in ("ddmr_drive.o", "ddmr_e2e.o"):
        out = subprocess.run(
            ["arm-none-eabi-nm", "-u", str(art.build_dir / "m4" / name)], capture_output=True, text=True, check=True
        ).stdout
        undefined |= {line.split()[-1] for line in out.splitlines() if line.strip()}
    bad = {s for s in undefined if s.startswith(("__aeabi_f", "__aeabi_d", "__aeabi_l", "malloc", "free", "calloc"))}
    assert not bad
    assert undefined <= {"memcpy", "memset", "ddmr_e2e_check", "ddmr_e2e_check_fresh", "ddmr_e2e_seal",
                         "ddmr_e2e_rx_reset", "ddmr_e2e_rx_resync_to", "ddmr_e2e_session_init", "ddmr_e2e_session_rx",
                         "ddmr_e2e_session_frame"}


def test_the_docs_quote_the_kits_m4_size() -> None:
    """README and docs/FIRMWARE.md quote `arm-none-eabi-size` of the kit's and the E2E C's
    Cortex-M4 objects: a change that moves them must move the figures too."""
    art = c_drive.ensure_built()
    text = {}
    for name in ("ddmr_drive.o", "ddmr_e2e.o"):
        out = subprocess.run(["arm-none-eabi-size", str(art.build_dir / "m4" / name)],
                             capture_output=True, text=True, check=True).stdout
        text[name] = f"{int(out.splitlines()[1].split()[0]):,}"
    root = Path(__file__).resolve().parents[2]
    readme = (root / "README.md").read_text(encoding="utf-8")
    firmware_md = (root / "docs" / "FIRMWARE.md").read_text(encoding="utf-8")
    assert f"{text['ddmr_drive.o']} bytes of Cortex-M4 text plus {text['ddmr_e2e.o']} for the E2E C" in readme, text
    assert f"is {text['ddmr_drive.o']} bytes of text and the E2E C {text['ddmr_e2e.o']}" in " ".join(firmware_md.split()), text
