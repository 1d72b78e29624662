"""The plant emulator behaves like a drive board: state machine, E2E rejection, lockstep
physics, watchdog (trip time asserted on the drive's own tick clock), boot/session rules. The test plays the controller with raw python-can frames on a real
bus; the same class runs on the in-process virtual bus and (subclass) on SocketCAN vcan0."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest

from hil.bus import open_bus, vcan_is_up
from hil.plant_node import PlantNode, PlantNodeConfig, drive_voltage_from_mv
from hil.protocol.codec import (
    PROTOCOL_VERSION,
    CmdId,
    ControllerHeartbeat,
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
    encode_controller_heartbeat,
    encode_drive_control,
    encode_wheel_voltage_cmd,
    frame_id,
)
from hil.protocol.e2e import E2EReceiver
from hil.protocol.params import ProtocolParams
from sim.plant import Plant
from sim.scenario import Scenario, load_scenario

ID_STATUS = frame_id(1, CmdId.DRIVE_STATUS)
ID_FB = frame_id(1, CmdId.ENCODER_FEEDBACK)
ID_CMD = frame_id(1, CmdId.WHEEL_VOLTAGE_CMD)
ID_CTL = frame_id(1, CmdId.DRIVE_CONTROL)
ID_HB = frame_id(1, CmdId.CONTROLLER_HEARTBEAT)
ID_DIAG = frame_id(1, CmdId.DRIVE_DIAGNOSTICS)
CONTROLLER_BOOT = 7


@dataclass
class Drive:
    """A running PlantNode and the test's own bus to it."""

    node: PlantNode
    bus: can.BusABC  # the test's side
    scenario: Scenario
    ctl_counter: int = 0
    cmd_counter: int = 0
    hb_counter: int = 0
    boot: int = CONTROLLER_BOOT

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def request(self, req: DriveRequest, *, drive_boot: int | None = None) -> None:
        b = self.node.boot_id if drive_boot is None else drive_boot
        self.send_raw(ID_CTL, encode_drive_control(DriveControl(self.ctl_counter, int(req), self.boot, b)))
        self.ctl_counter = (self.ctl_counter + 1) % 4096

    def command(self, u_r_mv: int, u_l_mv: int, *, enable: bool = True) -> int:
        c = self.cmd_counter
        self.send_raw(ID_CMD, encode_wheel_voltage_cmd(WheelVoltageCmd(c, enable, 0, u_r_mv, u_l_mv)))
        self.cmd_counter = (c + 1) % 4096
        return c

    def heartbeat(self, *, version: int = PROTOCOL_VERSION) -> None:
        hb = ControllerHeartbeat(self.hb_counter, version, self.boot, 1, 0, 0)
        self.send_raw(ID_HB, encode_controller_heartbeat(hb))
        self.hb_counter = (self.hb_counter + 1) % 256

    def next_frame(self, arbitration_id: int, timeout_s: float = 2.0) -> can.Message | None:
        """The next frame with that ID (others skipped), None if none comes in timeout_s."""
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
        started: list[tuple[threading.Thread, threading.Event, can.BusABC, can.BusABC]] = []

        def make(mode: str = "lockstep", **cfg: object) -> Drive:
            vch = f"ddmr-test-{uuid.uuid4().hex[:10]}"
            sc = load_scenario("paper-a")
            test_bus, _ = open_bus(self.bus_kind, self.channel, virtual_channel=vch)
            node_bus, _ = open_bus(self.bus_kind, self.channel, virtual_channel=vch)
            # generous defaults so a loaded machine cannot trip them by accident
            opts: dict[str, object] = {"watchdog_timeout_s": 2.0, "controller_lost_timeout_s": None, **cfg}
            node = PlantNode(sc, node_bus, PlantNodeConfig(mode=mode, **opts))  # type: ignore[arg-type]
            stop = threading.Event()
            th = threading.Thread(target=node.run, args=(stop,), daemon=True)
            th.start()
            started.append((th, stop, test_bus, node_bus))
            return Drive(node=node, bus=test_bus, scenario=sc)

        yield make
        for th, stop, a, b in started:
            stop.set()
            th.join(timeout=5)
            a.shutdown()
            b.shutdown()

    def enabled(self, make_drive: object, mode: str = "lockstep", **cfg: object) -> Drive:
        d: Drive = make_drive(mode, **cfg)  # type: ignore[operator]
        assert d.status_until(DriveState.READY) is not None
        d.heartbeat()  # the drive learns this controller's boot ID: requests must name it
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None
        return d

    def test_boots_to_ready_and_enables(self, make_drive: object) -> None:
        d = self.enabled(make_drive)
        fb = d.feedback()  # lockstep: the t = 0 sample answers the ENABLE
        assert fb is not None
        assert (fb.enc_r, fb.enc_l, fb.cmd_counter_echo) == (0, 0, 0)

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
        d = self.enabled(make_drive)
        assert d.feedback() is not None
        c = d.command(20000, 20000)
        fb1 = d.feedback()
        assert fb1 is not None and fb1.cmd_counter_echo == c & 0xF
        state_before = d.node.plant.state
        good = encode_wheel_voltage_cmd(WheelVoltageCmd(d.cmd_counter, True, 0, -24000, 24000))
        bad_crc = bytes([good[0] ^ 0x01]) + good[1:]
        d.send_raw(ID_CMD, bad_crc)
        d.send_raw(ID_CMD, good[:7])  # wrong DLC
        repeat = encode_wheel_voltage_cmd(WheelVoltageCmd(c, True, 0, -24000, 24000))
        d.send_raw(ID_CMD, repeat)  # repeated counter
        for age in (3, 1000):  # old frames arriving late or replayed: not newer, rejected
            stale = encode_wheel_voltage_cmd(WheelVoltageCmd((c - age) % 4096, True, 0, -24000, 24000))
            d.send_raw(ID_CMD, stale)
            d.send_raw(ID_CMD, stale)  # twice in sequence: v2 never resyncs on stale frames
        assert d.feedback(timeout_s=0.5) is None  # nothing was applied, nothing answered
        assert d.node.plant.state == state_before
        rx = d.node.rx.counters
        assert (rx.bad_crc, rx.wrong_dlc, rx.counter_repeat, rx.counter_stale) == (1, 1, 1, 4)
        # the genuine sequence goes on where it was
        c2 = d.command(0, 0)
        fb2 = d.feedback()
        assert fb2 is not None and fb2.cmd_counter_echo == c2 & 0xF

    def test_freshness_time_bound_rejects_wrapped_replays(self, make_drive: object) -> None:
        """The drive's own rule, with no C twin needed: a command older than 2048 frames
        looks newer to the 12-bit counter alone (3,000 old: 1,096 ahead; 4,090 old: 6
        ahead), but the drive has run 1 period since the last accepted command, so at most
        1 + 3 ahead is accepted. Without the time bound both would be applied."""
        d = self.enabled(make_drive)
        assert d.feedback() is not None
        c = d.command(1000, 1000)
        assert d.feedback() is not None
        for age in (3000, 4090):
            d.send_raw(ID_CMD, encode_wheel_voltage_cmd(WheelVoltageCmd((c - age) % 4096, True, 0, -24000, 24000)))
        assert d.feedback(timeout_s=0.5) is None  # neither applied, neither answered
        assert d.node.rx.counters.counter_stale == 2 and d.node.stats.commands_applied == 1
        d.cmd_counter = (c + 4) % 4096  # 3 genuine commands lost: 4 ahead, inside 1 + 3
        c2 = d.command(0, 0)
        fb = d.feedback()
        assert fb is not None and fb.cmd_counter_echo == c2 & 0xF
        assert d.node.rx.counters.counter_skip == 1 and d.node.rx.counters.lost_frames == 3

    def test_unknown_ids_are_counted_when_unfiltered(self, make_drive: object) -> None:
        d = self.enabled(make_drive, install_filters=False)
        assert d.feedback() is not None
        d.send_raw(0x123, bytes(8))
        d.send_raw(frame_id(2, CmdId.WHEEL_VOLTAGE_CMD), encode_wheel_voltage_cmd(WheelVoltageCmd(0, True, 0, 1, 1), node_id=2))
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

    def test_requests_must_name_both_boots(self, make_drive: object) -> None:
        d: Drive = make_drive()  # type: ignore[operator]
        assert d.status_until(DriveState.READY) is not None
        d.request(DriveRequest.ENABLE)  # no heartbeat yet: this controller's boot is unknown
        d.heartbeat()
        d.request(DriveRequest.ENABLE, drive_boot=(d.node.boot_id % 255) + 1)  # for another drive boot
        assert d.status_until(DriveState.RUNNING, timeout_s=0.5) is None
        assert d.node.rx.counters.wrong_session == 2
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None

    @pytest.mark.realtime
    def test_controller_reboot_while_running_faults_and_needs_clear_then_enable(self, make_drive: object) -> None:
        d = self.enabled(make_drive, mode="realtime", watchdog_timeout_s=10.0, controller_lost_timeout_s=None)
        d.command(3000, 3000)
        d.boot, d.hb_counter, d.ctl_counter, d.cmd_counter = CONTROLLER_BOOT + 1, 0, 0, 0  # a new controller
        d.heartbeat()
        st = d.status_until(DriveState.FAULT)
        assert st is not None and st.fault_flags & FaultFlag.CONTROLLER_REBOOT
        assert d.node.stats.controller_reboots == 1
        d.command(24000, 24000)  # not applied: FAULT
        d.request(DriveRequest.ENABLE)  # ignored in FAULT
        d.request(DriveRequest.CLEAR_FAULT)
        assert d.status_until(DriveState.READY) is not None
        assert d.node.u_mv == (0, 0)
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None

    def test_other_protocol_version_is_never_obeyed(self, make_drive: object) -> None:
        d: Drive = make_drive()  # type: ignore[operator]
        assert d.status_until(DriveState.READY) is not None
        d.heartbeat(version=3)
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING, timeout_s=0.5) is None
        c = d.node.rx.counters
        assert c.wrong_version == 1 and c.wrong_session == 1 and d.node.rx.peer_version == {"Controller": 3}

    def test_older_protocol_version_is_refused(self, make_drive: object) -> None:
        """A controller one version behind (a v2-format heartbeat whose version byte is
        PROTOCOL_VERSION - 1) is refused like a newer one: its boot ID is not learnt, so its
        ENABLE names an unknown controller and the drive stays READY; the same controller on
        the current version is then obeyed (the refusal was the version, nothing else)."""
        old = PROTOCOL_VERSION - 1
        d: Drive = make_drive()  # type: ignore[operator]
        assert d.status_until(DriveState.READY) is not None
        d.heartbeat(version=old)
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING, timeout_s=0.5) is None
        c = d.node.rx.counters
        assert (c.wrong_version, c.wrong_session) == (1, 1)
        assert d.node.rx.peer_version == {"Controller": old}
        assert d.node.state == DriveState.READY
        d.heartbeat()
        d.request(DriveRequest.ENABLE)
        assert d.status_until(DriveState.RUNNING) is not None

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
        assert d.node.bus_off and d.node.u_mv == (0, 0)  # at once: the watchdog is 10 s here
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
        good = encode_wheel_voltage_cmd(WheelVoltageCmd(0, True, 0, 0, 0))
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
        rx = E2EReceiver.for_controller()
        st = d.next_frame(ID_STATUS, 0.5)
        assert st is not None and rx.classify(st.arbitration_id, st.data).accepted
        assert rx.classify(msg.arbitration_id, msg.data).accepted
        assert decode_drive_status(st.data).drive_boot == d.node.boot_id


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
                              controller_lost_timeout_s=None, install_filters=False, record=False, boot_id=9)
        node = PlantNode(sc, bus, cfg)
        d = Drive(node=node, bus=tap, scenario=sc)

        def deliver() -> None:  # what the test sent, handed to the node at its drive time
            while (m := bus.recv(timeout=0.0)) is not None:
                node.handle(m, node.ticks * dt)

        def period() -> None:  # PlantNode._run_realtime's tick body, without the host clock
            node.ticks += 1
            node._period_elapsed(node.ticks * dt, node.ticks * dt)

        node.boot(0.0)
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
