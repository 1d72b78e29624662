"""The plant emulator behaves like a drive board: state machine, E2E rejection, lockstep
physics, watchdog (trip time asserted on the drive's own tick clock), the protocol-v3 session
rules (no data frame before the handshake, a new controller session faults a RUNNING drive, a
frame recorded before a reboot of either node is never applied after it, ENABLE resyncs the
command stream to cmd_next and never backwards). The test plays the controller with raw
python-can frames through its own v3 node state (tests/hil/v3peer.py) on a real bus; the same
class runs on the in-process virtual bus and (subclass) on SocketCAN vcan0."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field

import can
import pytest
from v3peer import Sent, V3Peer, frames_for, v2_sealed

from hil.bus import open_bus, vcan_is_up
from hil.plant_node import PlantNode, PlantNodeConfig, drive_voltage_from_mv
from protocol.codec import (
    PROTOCOL_VERSION,
    CmdId,
    ControllerHeartbeat,
    ControllerSession,
    DriveControl,
    DriveRequest,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    FaultFlag,
    WheelVoltageCmd,
    decode_drive_diagnostics,
    decode_drive_status,
    decode_encoder_feedback,
    encode,
    frame_id,
)
from protocol.crc16 import e2e_crc_v3
from protocol.params import ProtocolParams
from sim.plant import Plant
from sim.scenario import Scenario, load_scenario

ID_STATUS = frame_id(1, CmdId.DRIVE_STATUS)
ID_FB = frame_id(1, CmdId.ENCODER_FEEDBACK)
ID_CMD = frame_id(1, CmdId.WHEEL_VOLTAGE_CMD)
ID_CTL = frame_id(1, CmdId.DRIVE_CONTROL)
ID_HB = frame_id(1, CmdId.CONTROLLER_HEARTBEAT)
ID_DIAG = frame_id(1, CmdId.DRIVE_DIAGNOSTICS)
ID_DSESSION = frame_id(1, CmdId.DRIVE_SESSION)
ID_CSESSION = frame_id(1, CmdId.CONTROLLER_SESSION)
CONTROLLER_SESSION = 7_000
DRIVE_SESSION = 50_000


@dataclass
class Drive:
    """A running PlantNode and the test's own bus to it, the test playing its controller."""

    node: PlantNode
    bus: can.BusABC  # the test's side
    scenario: Scenario
    peer: V3Peer
    vch: str = ""
    stop: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None
    sent: list[Sent] = field(default_factory=list)  # every data frame the test sealed and sent

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def request(self, req: DriveRequest, *, cmd_next: int | None = None) -> Sent:
        """DriveControl naming the next command's n (or `cmd_next`)."""
        nxt = self.peer.rx.next_n(CmdId.WHEEL_VOLTAGE_CMD) if cmd_next is None else cmd_next
        s = self.peer.send(DriveControl(0, int(req), nxt))
        self.sent.append(s)
        return s

    def command(self, u_r_mv: int, u_l_mv: int, *, enable: bool = True) -> int:
        """One WheelVoltageCmd; returns its n (the wire counter is n's low 12 bits)."""
        s = self.peer.send(WheelVoltageCmd(0, enable, 0, u_r_mv, u_l_mv))
        self.sent.append(s)
        return s.n

    def skip_commands(self, k: int) -> None:
        """k commands the controller counted but the drive never got (lost on the way)."""
        self.peer.rx.tx_n[CmdId.WHEEL_VOLTAGE_CMD] = self.peer.rx.next_n(CmdId.WHEEL_VOLTAGE_CMD) + k

    def heartbeat(self, *, version: int = PROTOCOL_VERSION) -> None:
        self.peer.send(ControllerHeartbeat(0, version, self.peer.session & 0xFF, 1, 0, 0))

    def next_frame(self, arbitration_id: int, timeout_s: float = 2.0) -> can.Message | None:
        """The next frame with that ID that the controller's receiver accepts (others handled
        and skipped: session frames answered), None if none comes in timeout_s."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            got = self.peer.recv(min(left, 0.05))
            if got is not None and got[0].arbitration_id == arbitration_id and got[1].accepted:
                return got[0]
        return None

    def next_raw(self, arbitration_id: int, timeout_s: float = 2.0) -> can.Message | None:
        """The next frame with that ID as it is on the wire (nothing classified or answered)."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=min(left, 0.05))
            if msg is not None and msg.arbitration_id == arbitration_id:
                return msg
        return None

    def feedback(self, timeout_s: float = 2.0) -> EncoderFeedback | None:
        msg = self.next_frame(ID_FB, timeout_s)
        return None if msg is None else decode_encoder_feedback(msg.data)

    def status_until(self, state: DriveState, timeout_s: float = 2.0) -> DriveStatus | None:
        deadline = time.monotonic() + timeout_s
        while deadline > time.monotonic():
            msg = self.next_frame(ID_STATUS, 0.2)
            if msg is not None:
                st = decode_drive_status(msg.data)
                if st.state == state:
                    return st
        return None


class TestPlantNodeVirtual:
    bus_kind = "virtual"
    channel = "vcan0"

    @pytest.fixture
    def make_drive(self) -> Iterator[object]:
        nodes: list[tuple[threading.Thread, threading.Event, can.BusABC]] = []
        test_buses: list[can.BusABC] = []

        def make(mode: str = "lockstep", *, like: Drive | None = None, **cfg: object) -> Drive:
            """A drive booted on a fresh channel, or (`like`) a new boot of that drive on its
            channel, the test's bus and controller state kept (a drive reboot)."""
            vch = like.vch if like is not None else f"ddmr-test-{uuid.uuid4().hex[:10]}"
            sc = like.scenario if like is not None else load_scenario("paper-a")
            if like is None:
                test_bus, _ = open_bus(self.bus_kind, self.channel, virtual_channel=vch)
                test_buses.append(test_bus)
                peer = V3Peer(test_bus, "Controller", CONTROLLER_SESSION)
            else:
                test_bus, peer = like.bus, like.peer
            node_bus, _ = open_bus(self.bus_kind, self.channel, virtual_channel=vch)
            # generous defaults so a loaded machine cannot trip them by accident
            opts: dict[str, object] = {
                "watchdog_timeout_s": 2.0, "controller_lost_timeout_s": None, "session": DRIVE_SESSION, **cfg,
            }
            node = PlantNode(sc, node_bus, PlantNodeConfig(mode=mode, **opts))  # type: ignore[arg-type]
            stop = threading.Event()
            th = threading.Thread(target=node.run, args=(stop,), daemon=True)
            th.start()
            nodes.append((th, stop, node_bus))
            return Drive(node=node, bus=test_bus, scenario=sc, peer=peer, vch=vch, stop=stop, thread=th)

        yield make
        for th, stop, b in nodes:
            stop.set()
            th.join(timeout=5)
            b.shutdown()
        for a in test_buses:
            a.shutdown()

    def enabled(self, make_drive: object, mode: str = "lockstep", *, skip: int = 0, **cfg: object) -> Drive:
        """A drive RUNNING for the test's controller; `skip`: the controller's command stream
        starts `skip` frames into its pair (the ENABLE names it: the drive resyncs there)."""
        d: Drive = make_drive(mode, **cfg)  # type: ignore[operator]
        d.peer.handshake()  # no frame but its session frame comes from the drive before it
        assert d.status_until(DriveState.READY) is not None
        d.heartbeat()
        d.skip_commands(skip)  # after the handshake: the pair change restarted every count
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None
        return d

    def test_boots_to_ready_and_enables(self, make_drive: object) -> None:
        d = self.enabled(make_drive)
        fb = d.feedback()  # lockstep: the t = 0 sample answers the ENABLE
        assert fb is not None
        assert (fb.enc_r, fb.enc_l, fb.cmd_counter_echo) == (0, 0, 0)
        assert fb.sample_count == 0  # the pair's first feedback carries n 0
        assert d.node.rx.peer_s == d.peer.session and d.peer.rx.peer_s == d.node.session == DRIVE_SESSION

    def test_sends_no_data_frame_before_the_handshake(self, make_drive: object) -> None:
        """Until it knows a controller session the drive sends its DriveSession hello (folded
        with 0: it knows no controller) at boot and every status period, nothing else."""
        d: Drive = make_drive()  # type: ignore[operator]
        seen = frames_for(d.bus, 0.35)
        assert len(seen) >= 2, seen  # the boot's and at least one periodic one
        assert {m.arbitration_id for m in seen} == {ID_DSESSION}
        for m in seen:
            assert int.from_bytes(m.data[4:8], "little") == DRIVE_SESSION and m.data[3] == PROTOCOL_VERSION
            assert e2e_crc_v3(ID_DSESSION, m.data, 0, DRIVE_SESSION, 0) == m.data[0] | m.data[1] << 8
        assert d.node.state == DriveState.READY and d.node.rx.peer_s == 0
        d.peer.handshake()
        st = d.status_until(DriveState.READY)
        assert st is not None and st.session_low == DRIVE_SESSION & 0xFF
        assert d.node.rx.peer_s == CONTROLLER_SESSION

    def test_lockstep_advances_one_period_per_command(self, make_drive: object) -> None:
        d = self.enabled(make_drive)
        assert d.feedback() is not None
        ref = Plant(d.scenario)
        dt = d.scenario.rates.inner_dt_s
        supply = d.scenario.drive.supply_v
        for k in range(40):
            mv = (3000 + 37 * k, -1500 + 11 * k)
            c = d.command(*mv)
            fb = d.feedback()
            assert fb is not None, k
            ref.advance(drive_voltage_from_mv(mv[0], supply), drive_voltage_from_mv(mv[1], supply), dt)
            assert (fb.enc_r, fb.enc_l) == tuple(n & 0xFFFF for n in ref.encoder_counts())
            assert fb.cmd_counter_echo == c & 0xF
            assert fb.sample_count == k + 1  # one drive period per command
        assert d.node.stats.commands_applied == 40

    def test_rejected_frames_are_counted_and_never_applied(self, make_drive: object) -> None:
        d = self.enabled(make_drive, skip=2000)  # frames 1000 back are genuine ones of the pair
        assert d.feedback() is not None
        c = d.command(20000, 20000)
        fb1 = d.feedback()
        assert fb1 is not None and fb1.cmd_counter_echo == c & 0xF
        state_before = d.node.plant.state
        nxt = d.peer.rx.next_n(CmdId.WHEEL_VOLTAGE_CMD)
        good = d.peer.seal(WheelVoltageCmd(0, True, 0, -24000, 24000), n=nxt).data
        bad_crc = bytes([good[0] ^ 0x01]) + good[1:]
        d.send_raw(ID_CMD, bad_crc)
        d.send_raw(ID_CMD, good[:7])  # wrong DLC
        d.peer.send(WheelVoltageCmd(0, True, 0, -24000, 24000), n=c)  # repeated n
        for age in (3, 1000):  # old frames arriving late or replayed: not newer, rejected
            stale = d.peer.seal(WheelVoltageCmd(0, True, 0, -24000, 24000), n=c - age).data
            d.send_raw(ID_CMD, stale)
            d.send_raw(ID_CMD, stale)  # twice in sequence: a stale frame never moves the reference
        assert d.feedback(timeout_s=0.5) is None  # nothing was applied, nothing answered
        assert d.node.plant.state == state_before
        rx = d.node.rx.counters
        assert (rx.bad_crc, rx.wrong_dlc, rx.counter_repeat, rx.counter_stale) == (1, 1, 1, 4)
        # the genuine sequence goes on where it was
        c2 = d.command(0, 0)
        assert c2 == nxt
        fb2 = d.feedback()
        assert fb2 is not None and fb2.cmd_counter_echo == c2 & 0xF

    def test_freshness_time_bound_rejects_wrapped_replays(self, make_drive: object) -> None:
        """The drive's own rule: a genuine command older than 2048 frames looks newer to the
        12-bit counter alone (3,000 old: 1,096 ahead; 4,090 old: 6 ahead), but the drive has
        run 1 period since the last accepted command, so at most 1 + 3 ahead is taken as
        newer and the CRC is checked with the older n those bits name: both are STALE (without
        the bound the CRC with the newer n fails: BAD_CRC, and in protocol 2, applied)."""
        d = self.enabled(make_drive, skip=5000)
        assert d.feedback() is not None
        c = d.command(1000, 1000)
        assert d.feedback() is not None
        for age in (3000, 4090):
            d.peer.send(WheelVoltageCmd(0, True, 0, -24000, 24000), n=c - age)
        assert d.feedback(timeout_s=0.5) is None  # neither applied, neither answered
        assert d.node.rx.counters.counter_stale == 2 and d.node.stats.commands_applied == 1
        assert d.node.rx.counters.bad_crc == 0
        d.skip_commands(3)  # 3 genuine commands lost: 4 ahead, inside 1 + 3
        c2 = d.command(0, 0)
        fb = d.feedback()
        assert fb is not None and fb.cmd_counter_echo == c2 & 0xF
        assert d.node.rx.counters.counter_skip == 1 and d.node.rx.counters.lost_frames == 3

    def test_unknown_ids_are_counted_when_unfiltered(self, make_drive: object) -> None:
        d = self.enabled(make_drive, install_filters=False)
        assert d.feedback() is not None
        d.send_raw(0x123, bytes(8))
        d.send_raw(*encode(WheelVoltageCmd(0, True, 0, 1, 1), node_id=2, fv=(0, CONTROLLER_SESSION, DRIVE_SESSION)))
        d.command(100, 100)
        assert d.feedback() is not None
        assert d.node.rx.counters.unknown_id == 2
        assert d.node.stats.commands_applied == 1

    def test_enable_zero_brakes_but_feeds_the_watchdog(self, make_drive: object) -> None:
        d = self.enabled(make_drive)
        assert d.feedback() is not None
        d.command(24000, 24000, enable=False)
        assert d.feedback() is not None
        assert d.node.u_mv == (0, 0)

    def test_watchdog_faults_brakes_and_needs_clear_and_enable(self, make_drive: object) -> None:
        d = self.enabled(make_drive, watchdog_timeout_s=0.05, controller_lost_timeout_s=None)
        assert d.feedback() is not None
        d.command(12000, 12000)
        assert d.feedback() is not None
        st = d.status_until(DriveState.FAULT)  # no more commands: the watchdog trips
        assert st is not None
        assert st.fault_flags & FaultFlag.WATCHDOG
        assert d.node.stats.watchdog_trips == 1
        # in FAULT a command is not applied: the wheels get 0 V (brake), and the echo stays
        # (the drive echoes only commands applied while RUNNING; docs/PROTOCOL.md says so)
        c_before = d.node.echo
        c = d.command(24000, 24000)
        assert c & 0xF != c_before
        fb = d.feedback()
        assert fb is not None and fb.cmd_counter_echo == c_before
        assert d.node.u_mv == (0, 0)
        d.request(DriveRequest.ENABLE)  # ignored in FAULT
        d.request(DriveRequest.CLEAR_FAULT)
        assert d.status_until(DriveState.READY) is not None
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None

    @pytest.mark.realtime
    def test_realtime_watchdog_trips_on_time_while_heartbeats_keep_coming(self, make_drive: object) -> None:
        """Commands stop, heartbeats do not: the watchdog must trip (heartbeats never feed it)
        and at its timeout on the drive's own clock (its period count, which stands still
        with a stalled host): the FAULT status's cmd_age is the drive time since the last
        accepted command, the first period past the timeout (51 ms) under any host load."""
        wd_s = 0.05
        d = self.enabled(make_drive, mode="realtime", watchdog_timeout_s=wd_s, controller_lost_timeout_s=0.5)
        for _ in range(20):
            assert d.feedback() is not None
            d.command(3000, 3000)
        st = None
        t_end = time.monotonic() + 2.0
        next_hb = 0.0
        while st is None and time.monotonic() < t_end:
            if time.monotonic() >= next_hb:
                d.heartbeat()
                next_hb = time.monotonic() + 0.02
            msg = d.next_frame(ID_STATUS, 0.01)
            if msg is not None and decode_drive_status(msg.data).state == DriveState.FAULT:
                st = decode_drive_status(msg.data)
        assert st is not None, "no FAULT although commands stopped"
        assert st.fault_flags & FaultFlag.WATCHDOG and not st.fault_flags & FaultFlag.CONTROLLER_LOST
        assert st.cmd_age_ms == round(wd_s * 1000) + 1, st
        assert d.node.stats.commands_applied == 20  # every command before the stop, nothing after

    def test_lockstep_watchdog_trips_within_its_timeout_plus_polling(self, make_drive: object) -> None:
        d = self.enabled(make_drive, watchdog_timeout_s=0.05, controller_lost_timeout_s=None)
        assert d.feedback() is not None
        d.command(1000, 1000)
        assert d.feedback() is not None
        st = d.status_until(DriveState.FAULT)
        assert st is not None and st.fault_flags & FaultFlag.WATCHDOG
        # lockstep's drive clock is the wall clock (in us, as the C node's): the poll wakes at
        # the watchdog deadline, but how late the host lets it run is not the drive's rule; the
        # trip is never early (more than 50 ms: cmd_age >= 50), the lateness a figure
        assert st.cmd_age_ms >= 50, st
        print("lockstep watchdog: cmd_age at FAULT [ms]:", st.cmd_age_ms)

    def test_requests_are_bound_to_both_sessions(self, make_drive: object) -> None:
        """DriveControl carries no session bytes: its CRC binds it to both. Before the drive
        knows a controller session nothing is checked (WRONG_SESSION); one sealed for another
        drive session (an older boot) or by another controller session fails the CRC."""
        d: Drive = make_drive()  # type: ignore[operator]
        sc, sd = CONTROLLER_SESSION, DRIVE_SESSION
        d.peer.send(DriveControl(0, int(DriveRequest.ENABLE), 0), n=0, fv=(0, sc, sd))  # before the handshake
        d.peer.handshake()
        assert d.status_until(DriveState.READY) is not None
        for fv in ((0, sc, sd - 1), (0, sc + 1, sd), (0, sc - 1, sd)):
            d.peer.send(DriveControl(0, int(DriveRequest.ENABLE), 0), n=0, fv=fv)
        assert d.status_until(DriveState.RUNNING, timeout_s=0.5) is None
        assert (d.node.rx.counters.wrong_session, d.node.rx.counters.bad_crc) == (1, 3)
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None

    @pytest.mark.realtime
    def test_controller_reboot_while_running_faults_and_needs_clear_then_enable(self, make_drive: object) -> None:
        d = self.enabled(make_drive, mode="realtime", watchdog_timeout_s=10.0, controller_lost_timeout_s=None)
        d.command(3000, 3000)
        d.peer.reboot(CONTROLLER_SESSION + 1)  # a new controller: its hello, a greater session
        d.peer.wait_for_peer()  # the drive answers the hello: the new pair's handshake
        st = d.status_until(DriveState.FAULT)
        assert st is not None and st.fault_flags & FaultFlag.CONTROLLER_REBOOT
        assert d.node.stats.controller_reboots == 1 and d.node.rx.peer_s == CONTROLLER_SESSION + 1
        d.command(24000, 24000)  # not applied: FAULT
        d.request(DriveRequest.ENABLE)  # ignored in FAULT
        d.request(DriveRequest.CLEAR_FAULT)
        assert d.status_until(DriveState.READY) is not None
        assert d.node.u_mv == (0, 0)
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None

    def test_a_frame_from_before_a_controller_reboot_is_never_applied_after_it(self, make_drive: object) -> None:
        """Every frame of the old controller boot (its ENABLE, CLEAR_FAULT, a command) replayed
        once the new boot has made its pair with the drive: the CRC binds each to the old
        session, so none is applied (BAD_CRC), whatever its counter says, in every state."""
        d = self.enabled(make_drive)
        assert d.feedback() is not None
        for k in range(5):
            d.command(1000 * k, 1000 * k)
            assert d.feedback() is not None
        d.request(DriveRequest.CLEAR_FAULT)  # (ignored: RUNNING) recorded for the replay
        old = list(d.sent)
        d.peer.reboot(CONTROLLER_SESSION + 1)
        d.peer.wait_for_peer()
        st = d.status_until(DriveState.FAULT)  # a controller reboot while RUNNING
        assert st is not None and st.fault_flags & FaultFlag.CONTROLLER_REBOOT
        bad0, applied = d.node.rx.counters.bad_crc, d.node.stats.commands_applied
        for s in old:  # the old CLEAR_FAULT must not clear, the old ENABLE not enable
            d.send_raw(s.arbitration_id, s.data)
        time.sleep(0.3)
        assert d.node.state == DriveState.FAULT and d.node.rx.counters.bad_crc == bad0 + len(old)
        d.request(DriveRequest.CLEAR_FAULT)
        assert d.status_until(DriveState.READY) is not None
        for s in old:
            d.send_raw(s.arbitration_id, s.data)
        assert d.status_until(DriveState.RUNNING, timeout_s=0.5) is None
        assert d.node.state == DriveState.READY and d.node.rx.counters.bad_crc == bad0 + 2 * len(old)
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None
        for s in old:
            d.send_raw(s.arbitration_id, s.data)
        assert d.feedback(timeout_s=0.3) is None  # lockstep: an applied command is answered
        assert d.node.stats.commands_applied == applied and d.node.rx.counters.bad_crc == bad0 + 3 * len(old)
        c = d.command(500, 500)  # the new boot's own stream: applied
        fb = d.feedback()
        assert fb is not None and fb.cmd_counter_echo == c & 0xF and d.node.stats.commands_applied == applied + 1

    def test_a_frame_from_before_a_drive_reboot_is_never_applied_after_it(self, make_drive: object) -> None:
        """The drive reboots (a new boot, a greater session); the controller learns it from the
        new boot's hello and makes the new pair. Its frames to the old boot (ENABLE, commands)
        replayed to the new one fail the CRC: the new boot stays READY and applies nothing."""
        d = self.enabled(make_drive)
        assert d.feedback() is not None
        for k in range(5):
            d.command(1000 * k, 1000 * k)
            assert d.feedback() is not None
        old = list(d.sent)
        d.stop.set()
        assert d.thread is not None
        d.thread.join(timeout=5)
        d2 = make_drive(like=d, session=DRIVE_SESSION + 1)  # type: ignore[operator]
        d2.peer.wait_for_peer(DRIVE_SESSION + 1)
        assert d2.status_until(DriveState.READY) is not None
        assert d2.peer.rx.counters.peer_reboots == 1
        for s in old:
            d2.send_raw(s.arbitration_id, s.data)
        assert d2.status_until(DriveState.RUNNING, timeout_s=0.5) is None
        assert d2.node.state == DriveState.READY and d2.node.stats.commands_applied == 0
        assert d2.node.rx.counters.bad_crc == len(old) and d2.node.rx.counters.accepted <= 2  # session frames
        d2.request(DriveRequest.ENABLE)
        assert d2.status_until(DriveState.RUNNING) is not None
        assert d2.feedback() is not None  # the new boot's t = 0
        for s in old:
            d2.send_raw(s.arbitration_id, s.data)
        assert d2.feedback(timeout_s=0.3) is None and d2.node.stats.commands_applied == 0
        c = d2.command(500, 500)
        fb = d2.feedback()
        assert fb is not None and fb.cmd_counter_echo == c & 0xF and d2.node.stats.commands_applied == 1

    def test_enable_resyncs_the_command_stream_to_cmd_next_never_backwards(self, make_drive: object) -> None:
        """An ENABLE that takes the drive READY -> RUNNING names the n of the controller's next
        command: after an outage its 12 bits cannot size (3,000 commands lost here), the
        stream continues there; an ENABLE naming an n behind the last accepted one changes
        nothing (a command at that older n stays STALE)."""
        d = self.enabled(make_drive)
        assert d.feedback() is not None
        for _ in range(3):
            d.command(1000, 1000)
            assert d.feedback() is not None
        d.request(DriveRequest.DISABLE)
        assert d.status_until(DriveState.READY) is not None
        d.skip_commands(3000)  # beyond the counter's half range: its bits alone would read it as old
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None
        c = d.command(2000, 2000)
        assert c == 3003
        fb = d.feedback()
        assert fb is not None and fb.cmd_counter_echo == c & 0xF
        rx = d.node.rx.counters
        assert (rx.counter_skip, rx.lost_frames, rx.bad_crc, rx.counter_stale) == (0, 0, 0, 0)
        d.request(DriveRequest.DISABLE)
        assert d.status_until(DriveState.READY) is not None
        d.request(DriveRequest.ENABLE, cmd_next=10)  # backwards: ignored by the stream
        assert d.status_until(DriveState.RUNNING) is not None
        d.peer.send(WheelVoltageCmd(0, True, 0, 3000, 3000), n=10)
        assert d.feedback(timeout_s=0.3) is None
        assert rx.counter_stale == 1 and d.node.stats.commands_applied == 4
        c = d.command(0, 0)  # 3004: the stream went on where it was
        fb = d.feedback()
        assert fb is not None and fb.cmd_counter_echo == c & 0xF and rx.counter_skip == 0

    def test_a_controller_session_renewal_faults_a_running_drive_as_a_reboot(self, make_drive: object) -> None:
        """The controller renews its session (S + 1, folded with the drive's: no hello) after
        an outage its counters cannot size; the drive takes the new session at once (the pair
        is made) and, RUNNING, faults with CONTROLLER_REBOOT; CLEAR_FAULT + ENABLE of the new
        pair run it again, and the old pair's frames are void."""
        d = self.enabled(make_drive)
        assert d.feedback() is not None
        d.command(1000, 1000)
        assert d.feedback() is not None
        old = list(d.sent)
        d.peer.renew(CONTROLLER_SESSION + 1)
        st = d.status_until(DriveState.FAULT)
        assert st is not None and st.fault_flags == FaultFlag.CONTROLLER_REBOOT
        assert d.node.stats.controller_reboots == 1 and d.node.rx.peer_s == CONTROLLER_SESSION + 1
        assert d.node.rx.counters.peer_reboots == 1
        d.request(DriveRequest.CLEAR_FAULT)
        assert d.status_until(DriveState.READY) is not None
        for s in old:
            d.send_raw(s.arbitration_id, s.data)
        assert d.status_until(DriveState.RUNNING, timeout_s=0.5) is None
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None

    def test_other_protocol_version_is_never_obeyed(self, make_drive: object) -> None:
        """A controller on another version (its session frame's byte 3, the CRC right) is not
        learnt: its ENABLE finds no controller session and is never obeyed."""
        d: Drive = make_drive()  # type: ignore[operator]
        hello = d.next_raw(ID_DSESSION)
        assert hello is not None
        sd, sc = int.from_bytes(hello.data[4:8], "little"), CONTROLLER_SESSION
        d.send_raw(*encode(ControllerSession(0, PROTOCOL_VERSION + 1, sc), fv=(0, sc, sd)))
        d.peer.send(DriveControl(0, int(DriveRequest.ENABLE), 0), n=0, fv=(0, sc, sd))
        time.sleep(0.3)
        c = d.node.rx.counters
        assert d.node.state == DriveState.READY and d.node.rx.peer_s == 0
        assert c.wrong_version == 1 and c.wrong_session == 1
        assert d.node.rx.peer_version == {"Controller": PROTOCOL_VERSION + 1}

    def test_older_protocol_version_is_refused(self, make_drive: object) -> None:
        """A controller one version behind (protocol 2: no session frames, its heartbeat and
        DriveControl sealed with protocol 2's CRC, boot IDs in their bytes) is refused: its
        heartbeat is WRONG_VERSION, its ENABLE finds no controller session (WRONG_SESSION) and
        the drive stays READY; the same controller on the current version is then obeyed."""
        old = PROTOCOL_VERSION - 1
        d: Drive = make_drive()  # type: ignore[operator]
        hb = encode(ControllerHeartbeat(0, old, 7, 1, 0, 0))
        d.send_raw(hb[0], v2_sealed(*hb))
        ctl = encode(DriveControl(0, int(DriveRequest.ENABLE), 7 | (DRIVE_SESSION & 0xFF) << 8))
        d.send_raw(ctl[0], v2_sealed(*ctl))
        time.sleep(0.3)
        c = d.node.rx.counters
        assert (c.wrong_version, c.wrong_session) == (1, 1)
        assert d.node.rx.peer_version == {"Controller": old}
        assert d.node.state == DriveState.READY
        d.peer.handshake()
        d.heartbeat()
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None
        assert d.node.rx.counters.wrong_version == 1

    def test_clear_fault_leaves_the_drive_ready_not_running(self, make_drive: object) -> None:
        """CLEAR_FAULT takes FAULT to READY only: a command after it (the drive handles
        frames in order, and its feedback comes after) gets 0 V and no echo, and only an
        ENABLE makes the drive run again."""
        d = self.enabled(make_drive, watchdog_timeout_s=0.05, controller_lost_timeout_s=None)
        assert d.feedback() is not None
        d.command(6000, 6000)
        assert d.feedback() is not None
        assert d.status_until(DriveState.FAULT) is not None  # no more commands: watchdog
        applied = d.node.stats.commands_applied
        echo = d.node.echo
        d.request(DriveRequest.CLEAR_FAULT)
        assert d.status_until(DriveState.READY) is not None
        c = d.command(24000, 24000)
        fb = d.feedback()
        assert fb is not None and fb.cmd_counter_echo == echo != c & 0xF
        assert d.node.u_mv == (0, 0) and d.node.stats.commands_applied == applied
        assert d.node.state == DriveState.READY
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None

    @pytest.mark.realtime
    def test_bus_off_error_frame_stops_at_once_and_recovers_after_restart(self, make_drive: object) -> None:
        d = self.enabled(make_drive, mode="realtime", watchdog_timeout_s=10.0, controller_lost_timeout_s=None,
                         install_filters=False)
        d.command(6000, 6000)
        # what SocketCAN delivers on the node's own socket: CAN_ERR_BUSOFF, later CAN_ERR_RESTARTED
        d.bus.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
        st = d.status_until(DriveState.FAULT)
        assert st is not None and st.fault_flags & FaultFlag.BUS_OFF
        # 0 V from the instant of the bus-off (realtime: the held voltage changes at the next
        # period boundary, where the period is integrated piecewise; a slow guest can show the
        # FAULT status first), long before the 10 s watchdog could have done it
        deadline = time.monotonic() + 1.0
        while d.node.u_mv != (0, 0) and time.monotonic() < deadline:
            time.sleep(0.002)
        assert d.node.bus_off and d.node.u_mv == (0, 0)
        d.bus.send(can.Message(arbitration_id=0x100, is_error_frame=True, data=bytes(8)))
        time.sleep(0.05)
        assert not d.node.bus_off and d.node.state == DriveState.FAULT  # back, still latched
        d.request(DriveRequest.CLEAR_FAULT)
        assert d.status_until(DriveState.READY) is not None
        c = d.node.rx.counters
        assert (c.error_frames, c.bus_off, c.bus_restarted) == (2, 1, 1)

    @pytest.mark.realtime
    def test_controller_lost_faults_without_heartbeat(self, make_drive: object) -> None:
        d = self.enabled(make_drive, mode="realtime", watchdog_timeout_s=10.0, controller_lost_timeout_s=0.1)
        st = d.status_until(DriveState.FAULT)
        assert st is not None and st.fault_flags & FaultFlag.CONTROLLER_LOST

    @pytest.mark.realtime
    def test_realtime_streams_feedback_and_applies_commands(self, make_drive: object) -> None:
        d = self.enabled(make_drive, mode="realtime", watchdog_timeout_s=10.0, controller_lost_timeout_s=None)
        echoes = set()
        for _ in range(30):
            fb = d.feedback()
            assert fb is not None
            echoes.add(fb.cmd_counter_echo)
            d.command(6000, 6000)
        # the drive applies commands on its own thread: give it the periods it needs (a
        # slow guest) to take the last ones before counting; a command superseded within one
        # drive period is the one allowed miss
        deadline = time.monotonic() + 2.0
        while d.node.stats.commands_applied < 29 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert d.node.stats.commands_applied >= 29
        assert len(echoes) > 1  # the echo follows the commands
        assert d.node.plant.state.phi_r_rad > 0.0  # 6 V forward moved the wheel

    @pytest.mark.realtime
    def test_realtime_watchdog_trips_without_commands(self, make_drive: object) -> None:
        d = self.enabled(make_drive, mode="realtime", watchdog_timeout_s=0.03, controller_lost_timeout_s=None)
        st = d.status_until(DriveState.FAULT)
        assert st is not None and st.fault_flags & FaultFlag.WATCHDOG

    def test_diagnostics_count_rx_errors(self, make_drive: object) -> None:
        d = self.enabled(make_drive)
        good = d.peer.seal(WheelVoltageCmd(0, True, 0, 0, 0), n=d.peer.rx.next_n(CmdId.WHEEL_VOLTAGE_CMD)).data
        for _ in range(3):
            d.send_raw(ID_CMD, bytes([good[0] ^ 0xFF]) + good[1:])
        for _ in range(50):
            msg = d.next_frame(ID_DIAG, 0.5)
            assert msg is not None
            diag = decode_drive_diagnostics(msg.data)
            if diag.rx_crc_errors == 3:
                break
        else:
            pytest.fail("DriveDiagnostics never reported the 3 CRC errors")
        # every frame the drive sent is well formed for the controller's receiver
        st = d.next_frame(ID_STATUS, 0.5)
        assert st is not None and decode_drive_status(st.data).session_low == DRIVE_SESSION & 0xFF
        c = d.peer.rx.counters
        assert c.bad_crc == c.wrong_session == c.wrong_version == c.wrong_dlc == 0, c
        assert sum(1 for aid, r in d.peer.results if aid in (ID_STATUS, ID_DIAG) and r.accepted) >= 2


def _float_clock_tripped_at_n(k: int, n: int, dt_s: float) -> bool:
    """Whether the float drive clock this emulator had (ticks x T, compared in seconds)
    counted n periods after tick k as more than n x T."""
    return (k + n) * dt_s - k * dt_s > n * dt_s


def test_watchdog_trips_after_exactly_the_documented_periods_at_any_tick() -> None:
    """docs/PROTOCOL.md: the drive faults when no command was accepted for *more than* the
    watchdog timeout, counted in whole ticks of its clock (the C kit's elapsed > ticks;
    tests/firmware/test_drive_kit.py pins the kit to the same boundary). At the 1 kHz
    period tick: never after N = 50 periods without a command, always at the N + 1-th, with
    cmd_age N + 1 ms, whatever tick the silence starts at. The float clock this replaced
    tripped after N periods at ~40 % of the start ticks; the trials cover both kinds."""
    p = ProtocolParams()
    sc = load_scenario("paper-a")
    assert sc.rates.inner_hz == p.inner_hz
    n = p.watchdog_timeout_ms * p.inner_hz // 1000
    dt = sc.rates.inner_dt_s
    vch = f"ddmr-wd-{uuid.uuid4().hex[:10]}"
    bus, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    tap, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    try:
        cfg = PlantNodeConfig(mode="realtime", watchdog_timeout_s=p.watchdog_timeout_ms / 1000,
                              controller_lost_timeout_s=None, install_filters=False, record=False, session=9)
        node = PlantNode(sc, bus, cfg)
        d = Drive(node=node, bus=tap, scenario=sc, peer=V3Peer(tap, "Controller", CONTROLLER_SESSION))

        def deliver() -> None:  # what the test sent, handed to the node at its drive time
            while (m := bus.recv(timeout=0.0)) is not None:
                node.handle(m, node.ticks * dt)

        def period() -> None:  # PlantNode._run_realtime's tick body, without the host clock
            node.ticks += 1
            node._period_elapsed(node.ticks * dt, node.ticks * dt)

        node.boot(0.0)  # its hello
        d.peer.send_session()
        for _ in range(3):  # the handshake: hello, answer, answer
            deliver()
            d.peer.pump()
        assert node.rx.peer_s == CONTROLLER_SESSION and d.peer.rx.peer_s == 9
        d.heartbeat()
        d.request(DriveRequest.ENABLE)
        deliver()
        assert node.state == DriveState.RUNNING
        kinds = set()
        for trial in range(40):
            for _ in range(trial % 13 + 1):  # commands every period: the silence starts at varied ticks
                period()
                d.command(1000, 1000)
                deliver()
            k = node.ticks
            kinds.add(_float_clock_tripped_at_n(k, n, dt))
            for i in range(1, n + 1):
                period()
                assert node.state == DriveState.RUNNING, (k, i)
            while tap.recv(timeout=0.0) is not None:
                pass
            period()  # the N + 1-th period without a command
            assert node.state == DriveState.FAULT and node.fault_flags == FaultFlag.WATCHDOG, k
            # 0 V from the trip's instant on (realtime: the held voltage changes inside the period)
            held = node._segments[-1][1] if node._segments else node.u_mv
            assert held == (0, 0) and node.stats.watchdog_trips == trial + 1
            sent = [decode_drive_status(m.data) for m in iter(lambda: tap.recv(timeout=0.0), None)
                    if m.arbitration_id == ID_STATUS]
            assert [st.cmd_age_ms for st in sent if st.state == DriveState.FAULT] == [n + 1], (k, sent)
            d.request(DriveRequest.CLEAR_FAULT)
            d.request(DriveRequest.ENABLE)
            deliver()
            assert node.state == DriveState.RUNNING
        assert kinds == {True, False}  # start ticks where the float clock tripped early, and not
    finally:
        bus.shutdown()
        tap.shutdown()


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
class TestPlantNodeVcan(TestPlantNodeVirtual):
    bus_kind = "socketcan"
    channel = "vcan0"
