"""The controller node against a drive the test plays with raw frames: start-up handshake,
one sealed command per fresh feedback (bit-identical to the controller run in-process),
stale and corrupt feedback rejected, HOLD then SAFE_STOP on feedback loss (on a clock the
test advances: deterministic), re-enable after a drive FAULT, a drive reboot, a drive on
another protocol version refused. Virtual bus here; the vcan subclass runs the same on
SocketCAN."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import can
import pytest
from v3peer import Sent, V3Peer, frames_for, v2_sealed

from hil.bus import open_bus, vcan_is_up
from hil.controller_node import (
    ControllerNode,
    ControllerNodeConfig,
    DriveUnavailableError,
    ProtocolVersionError,
    make_node_controller,
)
from hil.faults.stall import StallingBus, StallPlan
from protocol.codec import (
    PROTOCOL_VERSION,
    CmdId,
    ControllerState,
    DriveControl,
    DriveRequest,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    WheelVoltageCmd,
    decode_controller_heartbeat,
    encode,
    frame_id,
    mv_from_volts,
)
from protocol.crc8 import e2e_crc as v1_crc8
from protocol.crc16 import e2e_crc_v3
from sim.reference import build_reference
from sim.scenario import Scenario, load_scenario

ID_STATUS = frame_id(1, CmdId.DRIVE_STATUS)
ID_FB = frame_id(1, CmdId.ENCODER_FEEDBACK)
ID_HB = frame_id(1, CmdId.CONTROLLER_HEARTBEAT)
ID_CMD = frame_id(1, CmdId.WHEEL_VOLTAGE_CMD)
ID_CTL = frame_id(1, CmdId.DRIVE_CONTROL)
ID_DSESSION = frame_id(1, CmdId.DRIVE_SESSION)
ID_CSESSION = frame_id(1, CmdId.CONTROLLER_SESSION)
DRIVE_SESSION = 11_000
CONTROLLER_SESSION = 900_000


def _constants(sc: Scenario) -> tuple[int, int]:
    """The DriveConstants a drive built for this robot announces."""
    return int(sc.drive.encoder_cpr), round(sc.drive.supply_v * 1000.0)


class FakeClock:
    """A clock only the test moves: the node's timeouts fire exactly when it says."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt_s: float) -> None:
        self.t += dt_s


@dataclass
class FakeDrive:
    """The test's side of the bus, pretending to be the drive board (its v3 node state in
    `peer`: tests/hil/v3peer.py)."""

    bus: can.BusABC
    node: ControllerNode
    thread: threading.Thread
    peer: V3Peer
    heartbeats: list[int] = field(default_factory=list)
    errors: list[BaseException] = field(default_factory=list)
    sent: list[Sent] = field(default_factory=list)  # every feedback the test sealed and sent
    vch: str = ""  # the virtual channel (a second node on the same bus)
    stop: threading.Event = field(default_factory=threading.Event)

    def status(self, state: DriveState, flags: int = 0) -> None:
        self.peer.send(DriveStatus(0, PROTOCOL_VERSION, self.peer.session & 0xFF, int(state), flags, 0))

    def feedback(self, enc_r: int, enc_l: int, echo: int = 0, *, n: int | None = None) -> Sent:
        """EncoderFeedback at the drive's next sample n (or at `n`, not counted)."""
        s = self.peer.send(EncoderFeedback(0, echo, enc_r % 65536, enc_l % 65536), n=n)
        self.sent.append(s)
        return s

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def next_message(self, timeout_s: float = 2.0) -> object | None:
        """Next accepted controller data frame (decoded); heartbeats are collected, session
        frames answered, neither returned."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            got = self.peer.recv(min(left, 0.05))
            if got is None:
                continue
            msg, res = got
            if msg.arbitration_id == ID_CSESSION:
                continue
            assert res.accepted, f"controller sent a frame the drive rejects: {res.status.name}"
            if msg.arbitration_id == ID_HB:
                self.heartbeats.append(decode_controller_heartbeat(msg.data).state)
                continue
            return res.message
        return None

    def expect_request(self, req: DriveRequest) -> DriveControl:
        m = self.next_message()
        assert isinstance(m, DriveControl) and m.request == req, m
        return m

    def expect_command(self, timeout_s: float = 2.0) -> WheelVoltageCmd:
        m = self.next_message(timeout_s)
        assert isinstance(m, WheelVoltageCmd), m
        return m


class TestControllerNodeVirtual:
    bus_kind = "virtual"
    channel = "vcan0"

    @pytest.fixture
    def start(self) -> Iterator[object]:
        made: list[tuple[FakeDrive, threading.Event, can.BusABC, can.BusABC]] = []

        def start(mode: str = "lockstep", n_steps: int = 50, clock: object = time.perf_counter,
                  wrap: Callable[[can.BusABC], can.BusABC] | None = None, **cfg: object) -> FakeDrive:
            vch = f"ddmr-test-{uuid.uuid4().hex[:10]}"
            sc = load_scenario("paper-a")
            drive_bus, _ = open_bus(self.bus_kind, self.channel, virtual_channel=vch)
            node_bus, _ = open_bus(self.bus_kind, self.channel, virtual_channel=vch)
            used = node_bus if wrap is None else wrap(node_bus)  # a wrapper does not own node_bus
            node = ControllerNode(
                sc, used, make_node_controller("fixed", sc),
                ControllerNodeConfig(mode=mode, n_steps=n_steps, **{"session": CONTROLLER_SESSION, **cfg}),  # type: ignore[arg-type]
                clock=clock,  # type: ignore[arg-type]
            )
            stop = threading.Event()
            errors: list[BaseException] = []

            def body() -> None:
                try:
                    node.run(stop)
                except Exception as exc:  # asserted by the test that expects it
                    errors.append(exc)

            th = threading.Thread(target=body, daemon=True)
            d = FakeDrive(bus=drive_bus, node=node, thread=th, errors=errors,
                          peer=V3Peer(drive_bus, "Drive", DRIVE_SESSION, constants=_constants(sc)), vch=vch, stop=stop)
            th.start()
            made.append((d, stop, node_bus, used))
            return d

        yield start
        for d, stop, node_bus, used in made:
            stop.set()
            d.thread.join(timeout=5)
            if not all(isinstance(e, DriveUnavailableError) for e in d.errors):
                assert not d.errors, d.errors
            d.bus.shutdown()
            if used is not node_bus:
                used.shutdown()
            node_bus.shutdown()

    def running(self, start: object, **kw: object) -> FakeDrive:
        d: FakeDrive = start(**kw)  # type: ignore[operator]
        d.peer.handshake()
        d.status(DriveState.READY)
        d.expect_request(DriveRequest.ENABLE)
        d.status(DriveState.RUNNING)
        return d

    def test_enables_only_a_drive_whose_identity_agrees(self, start: object) -> None:
        """A drive announcing other robot constants (counts per revolution) or another watchdog
        than the controller expects is refused before any ENABLE, naming the field and both
        values; one that announces nothing is never enabled (the start-up error says so)."""
        from hil.controller_node import DriveMismatchError

        d: FakeDrive = start(startup_timeout_s=5.0)  # type: ignore[operator]
        cpr, mv = _constants(d.node.scenario)
        d.peer.constants = (155_648, mv)  # the trial's board: another encoder
        d.peer.handshake()
        d.status(DriveState.READY)
        d.thread.join(timeout=5)
        assert [type(e) for e in d.errors] == [DriveMismatchError], d.errors
        assert f"counts_per_rev 155648 (this controller's robot: {cpr})" in str(d.errors[0])
        assert d.node.stats.end_reason == "drive_mismatch"
        assert d.node.stats.drive_constants == {"counter": 0, "counts_per_rev": 155_648, "supply_mv": mv}

    def test_a_watchdog_other_than_expected_is_refused(self, start: object) -> None:
        from hil.controller_node import DriveMismatchError

        d: FakeDrive = start(startup_timeout_s=5.0, drive_watchdog_ms=50)  # type: ignore[operator]
        d.peer.constants = None
        d.peer.handshake()
        d.peer.send_identity(watchdog_ms=200, constants=_constants(d.node.scenario))
        d.status(DriveState.READY)
        d.thread.join(timeout=5)
        assert [type(e) for e in d.errors] == [DriveMismatchError]
        assert "watchdog_ms 200 (this controller expects 50)" in str(d.errors[0])

    def test_a_drive_without_identity_is_never_enabled(self, start: object) -> None:
        from hil.controller_node import DriveUnavailableError

        d: FakeDrive = start(startup_timeout_s=0.5)  # type: ignore[operator]
        d.peer.constants = None  # a drive on an older protocol sends no DriveIdentity
        d.peer.handshake()
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            d.status(DriveState.READY)
            m = d.next_message(0.05)
            assert not isinstance(m, DriveControl), m  # no ENABLE
        d.thread.join(timeout=5)
        assert [type(e) for e in d.errors] == [DriveUnavailableError]
        assert "it sent no DriveIdentity and no DriveConstants" in str(d.errors[0])

    def test_clears_a_fault_before_enabling(self, start: object) -> None:
        d: FakeDrive = start()  # type: ignore[operator]
        d.peer.handshake()
        d.status(DriveState.FAULT, flags=1)
        d.expect_request(DriveRequest.CLEAR_FAULT)
        d.status(DriveState.READY)
        d.expect_request(DriveRequest.ENABLE)

    def test_one_command_per_feedback_matches_inprocess(self, start: object) -> None:
        d = self.running(start, n_steps=30)
        sc: Scenario = d.node.scenario
        ref_ctrl = make_node_controller("fixed", sc)
        refs = build_reference(sc, 30).samples()
        ini = sc.initial
        ref_ctrl.reset(pose0=(ini.x_m, ini.y_m, ini.theta_rad), enc_r0=0, enc_l0=0)
        enc = [0, 0]
        for k in range(30):
            d.feedback(enc[0], enc[1], echo=(k - 1) % 16 if k else 0)
            cmd = d.expect_command()
            u = ref_ctrl.step(enc[0], enc[1], refs[k])
            assert (cmd.u_r_mv, cmd.u_l_mv) == (mv_from_volts(u[0]), mv_from_volts(u[1])), k
            assert cmd.counter == k % 4096 and cmd.enable
            enc = [(enc[0] + 40 + k) % (1 << 24), (enc[1] + 35) % (1 << 24)]
        d.expect_request(DriveRequest.DISABLE)  # n_steps done: the drive is disabled
        d.thread.join(timeout=5)
        assert d.node.stats.end_reason == "completed"
        assert d.node.stats.steps == 30

    def test_stale_and_corrupt_feedback_is_rejected(self, start: object) -> None:
        d = self.running(start)
        for k in range(6):
            d.feedback(k, k)
            d.expect_command()
        d.feedback(10, 10, n=5)  # repeat of sample 5
        d.feedback(10, 10, n=0)  # a sample from before it (replayed): stale
        good = d.peer.seal(EncoderFeedback(0, 0, 20, 20), n=6).data
        d.send_raw(ID_FB, bytes([good[0] ^ 0x80]) + good[1:])  # bad CRC
        d.send_raw(ID_FB, good[:6])  # wrong DLC
        assert d.next_message(timeout_s=0.3) is None  # none of them is answered
        rx = d.node.rx.counters
        assert (rx.counter_repeat, rx.counter_stale, rx.bad_crc, rx.wrong_dlc) == (1, 1, 1, 1)
        assert d.node.stats.steps == 6
        d.feedback(30, 30)
        d.expect_command()
        assert d.node.stats.steps == 7

    def test_feedback_loss_holds_then_stops_safely(self, start: object) -> None:
        clock = FakeClock()
        d = self.running(start, mode="realtime", feedback_timeout_s=0.02, safe_stop_after_s=0.4, clock=clock)
        for k in range(3):  # the clock stands still: no timeout can fire in between
            d.feedback(100 * k, 90 * k)
            last = d.expect_command()
        held = (last.u_r_mv, last.u_l_mv)
        volts: list[tuple[int, int]] = []
        for _ in range(16):  # 16 x 25 ms: one timeout each; the 16th reaches 0.4 s
            clock.advance(0.025)
            c = d.expect_command()  # no feedback any more
            volts.append((c.u_r_mv, c.u_l_mv))
        assert volts[:15] == [held] * 15  # holding ...
        assert volts[15] == (0, 0)  # ... then a safe stop exactly at safe_stop_after_s
        assert d.node.stats.fb_timeouts == 16 and d.node.stats.holds == 15
        assert d.node.stats.safe_stops == 1
        assert d.node.stats.steps == 3  # no controller step without fresh feedback
        # the drive's watchdog was fed every 25 ms by the HOLDs, though no step came
        assert d.node.stats.command_gap_max_us == pytest.approx(25_000.0)
        # the heartbeat says so
        clock.advance(0.1)
        deadline = time.monotonic() + 1.0
        while ControllerState.SAFE_STOP not in d.heartbeats and time.monotonic() < deadline:
            d.next_message(timeout_s=0.1)
        assert ControllerState.SAFE_STOP in d.heartbeats

    def test_a_stall_of_its_own_loop_counts_its_late_periods_as_deadline_misses(self, start: object) -> None:
        """docs/HIL.md: a step that started more than a period after its feedback was due is
        a deadline miss. The node's loop blocks right after its 5th command (a stall in the
        loop, as hil/faults/stall.py injects one) while the drive goes on sending one feedback
        per period for M = 50 periods (on a clock the test advances: deterministic); woken, the
        node steps through the queued feedback at once (the documented catch-up: one command
        each). Feedback j of the stall was due j periods in and its step starts at M: late by
        M - j periods, so at least M - 2 misses (M - 1 if float rounding puts the j = M - 1
        step a hair past one period) and none before. A feedback the drive sends late while
        the node waits for it is not the node's miss."""
        clock = FakeClock()
        stalled, go = threading.Event(), threading.Event()
        errors: list[str] = []

        def hold(frame: int, stall_s: float) -> None:  # the node's own thread, before its sleep
            stalled.set()
            if not go.wait(10.0):
                errors.append("the test never ended the stall")

        plan = StallPlan(ident=ID_CMD, at_frames=(5,), stall_s=(0.001,))
        d = self.running(start, mode="realtime", n_steps=200, feedback_timeout_s=0.5, safe_stop_after_s=1.0,
                         clock=clock, wrap=lambda b: StallingBus(b, plan, on_stall=hold))
        dt = d.node.dt_s
        for k in range(5):
            clock.advance(dt)
            d.feedback(10 * k, 10 * k)
            d.expect_command()
        assert stalled.wait(5.0)
        assert d.node.stats.deadline_misses == 0  # on time so far
        m = 50
        for j in range(m):  # the drive runs on while the node's loop stands still
            clock.advance(dt)
            d.feedback(10 * (5 + j), 10 * (5 + j))
        go.set()
        for _ in range(m):
            d.expect_command()
        assert not errors, errors
        assert d.node.stats.steps == 5 + m  # one step and one command per queued feedback
        assert m - 2 <= d.node.stats.deadline_misses <= m - 1, d.node.stats.deadline_misses
        misses = d.node.stats.deadline_misses
        # the node has drained the queue and waits on the empty bus (it saw it empty at this fake
        # time); only then is the next feedback one it waits for (a slow VM once sent it while the
        # node was still finishing its last step: queued, so counted late)
        t_wait = time.monotonic() + 10.0
        while d.node._idle_s < clock() and time.monotonic() < t_wait:
            time.sleep(0.001)
        assert d.node._idle_s == clock()
        clock.advance(0.0025)  # the drive sends 1.5 periods late while the node waits for it
        d.feedback(10 * (5 + m), 10 * (5 + m))
        d.expect_command()
        assert d.node.stats.deadline_misses == misses and d.node.stats.fb_timeouts == 0

    def test_freshness_time_bound_on_feedback(self, start: object) -> None:
        """The feedback counter (the drive's sample count) is taken as at most the
        controller's periods since the last accepted feedback + 3 ahead: a frame at n 1,096
        ahead 1 ms later (the drive cannot have sent it yet) is read as the older n those bits
        name, whose CRC it fails (BAD_CRC; without the bound it would be accepted, and a
        replay 3,000 frames old that shows the same bits: STALE, test_plant_node's rule);
        after a 100 ms outage, 100 ahead is accepted (exact re-sync: the reference advances
        100 periods), 60 ahead 50 ms after that is not."""
        clock = FakeClock()
        d = self.running(start, mode="realtime", feedback_timeout_s=0.5, safe_stop_after_s=1.0, clock=clock)
        for k in range(3):
            clock.advance(0.001)
            d.feedback(10 * k, 10 * k)
            d.expect_command()
        clock.advance(0.001)
        d.feedback(30, 30, n=2 + 1096)  # inside the plain window (<= 2047)
        assert d.next_message(timeout_s=0.3) is None
        assert d.node.rx.counters.bad_crc == 1 and d.node.stats.steps == 3
        clock.advance(0.1)  # no feedback for 100 ms (below the 0.5 s timeout: no HOLD)
        d.feedback(40, 40, n=2 + 100)
        d.expect_command()
        assert d.node.stats.steps == 4 and d.node.stats.max_gap_periods == 100
        assert d.node._k_ref == 2 + 100  # the reference advanced by the drive's 100 periods
        clock.advance(0.05)
        d.feedback(50, 50, n=102 + 60)
        assert d.next_message(timeout_s=0.3) is None
        assert d.node.rx.counters.bad_crc == 2 and d.node.stats.steps == 4

    def test_lockstep_freshness_bound_counts_commands_not_time(self, start: object) -> None:
        """Lockstep, the drive advances one period per command it accepts, so the time bound
        counts the commands this node sent: a frame 6 ahead after 1 command (one the drive
        cannot have sent yet; a replay 4,091 frames old shows the same counter bits) is not
        taken however much time passed: read as the older n, it fails the CRC (a slow host:
        the bound on the wall clock, as it was, accepted such a frame and it moved the
        reference); 4 ahead, the drive's own 4th period after 3 lost frames, is accepted."""
        clock = FakeClock()
        d = self.running(start, mode="lockstep", clock=clock)
        for k in range(3):
            d.feedback(10 * k, 10 * k)
            d.expect_command()
        clock.advance(0.2)  # the host stalled 200 periods (below the lockstep 0.5 s timeout)
        d.feedback(30, 30, n=2 + 6)
        assert d.next_message(timeout_s=0.3) is None
        assert d.node.rx.counters.bad_crc == 1 and d.node.stats.steps == 3
        d.feedback(30, 30, n=2 + 4)  # 1 command since the last accepted one, + 3: accepted
        d.expect_command()
        assert d.node.stats.steps == 4 and d.node.rx.counters.counter_skip == 1

    def test_drive_fault_is_counted_and_reenabled(self, start: object) -> None:
        d = self.running(start)
        d.feedback(0, 0)
        d.expect_command()
        d.status(DriveState.FAULT, flags=1)
        d.expect_request(DriveRequest.CLEAR_FAULT)
        d.status(DriveState.READY)
        d.expect_request(DriveRequest.ENABLE)
        assert d.node.stats.drive_faults == 1
        assert d.node.stats.reenables == 1

    def test_drive_reboot_rebases_counts_and_reenables_the_new_boot(self, start: object) -> None:
        d = self.running(start)
        for k in range(3):
            d.feedback(30000 + 40 * k, 20000 + 40 * k)
            d.expect_command()
        old = list(d.sent)
        d.peer.reboot(DRIVE_SESSION + 1)  # the drive rebooted: its hello, a greater session
        # the controller answers the hello at once (its ControllerSession folded with the new
        # session: the handshake), and the new boot answers that
        d.peer.wait_for_peer(CONTROLLER_SESSION)
        d.status(DriveState.READY)
        ctl = d.expect_request(DriveRequest.ENABLE)  # bound to the new pair (the drive's rx checked it)
        assert ctl.cmd_next == 0  # the new pair's commands start at n 0
        assert d.node.stats.drive_reboots == 1 and d.node.rx.peer_s == DRIVE_SESSION + 1
        d.status(DriveState.RUNNING)
        for s in old:  # the old boot's feedback, replayed: bound to its session, never used
            d.send_raw(s.arbitration_id, s.data)
        assert d.next_message(timeout_s=0.3) is None and d.node.rx.counters.bad_crc == len(old)
        d.feedback(5, 7)  # sample 0 of the new boot, counts from 0: not a count jump
        d.expect_command()
        s = d.node.stats
        assert (s.drive_reboots, s.implausible_feedback, s.steps) == (1, 0, 4)
        d.feedback(45, 47)
        d.expect_command()
        assert d.node._last_fb is not None and d.node._last_fb.enc_r == 30000 + 80 + 40  # continued

    def test_feedback_from_before_a_controller_reboot_is_never_used_after_it(self, start: object) -> None:
        """The controller reboots (a new node, a greater session) on the same bus; the drive
        learns it from the new boot's hello. The feedback the drive sent to the old boot,
        replayed to the new one, fails its CRC (bound to the old controller session): no step
        is made from it; the drive's own feedback of the new pair is used."""
        d = self.running(start)
        for k in range(3):
            d.feedback(10 * k, 10 * k)
            d.expect_command()
        old = list(d.sent)
        d.stop.set()  # the old controller boot ends (its DISABLE and heartbeat go out)
        d.thread.join(timeout=5)
        sc = d.node.scenario
        bus2, _ = open_bus(self.bus_kind, self.channel, virtual_channel=d.vch)
        node2 = ControllerNode(sc, bus2, make_node_controller("fixed", sc), ControllerNodeConfig(
            n_steps=50, session=CONTROLLER_SESSION + 1,
        ))
        stop2 = threading.Event()
        th2 = threading.Thread(target=node2.run, args=(stop2,), daemon=True)
        th2.start()
        try:
            d.peer.wait_for_peer(CONTROLLER_SESSION + 1)  # its hello, greater: a controller reboot
            assert d.peer.rx.counters.peer_reboots == 1
            d.status(DriveState.READY)
            t_end = time.monotonic() + 2.0
            while not (isinstance(m := d.next_message(0.1), DriveControl) and m.request == DriveRequest.ENABLE):
                assert time.monotonic() < t_end, "the new controller boot never sent ENABLE"
            d.status(DriveState.RUNNING)
            for f in old:
                d.send_raw(f.arbitration_id, f.data)
            time.sleep(0.3)
            assert node2.stats.steps == 0 and node2.rx.counters.bad_crc == len(old)
            d.feedback(40, 40)  # the new pair's first feedback: n 0
            t_end = time.monotonic() + 2.0
            while not isinstance(d.next_message(0.1), WheelVoltageCmd):
                assert time.monotonic() < t_end, "the new controller boot never stepped"
            assert node2.stats.steps == 1
        finally:
            stop2.set()
            th2.join(timeout=5)
            bus2.shutdown()

    @pytest.mark.parametrize("version", [1, 2, PROTOCOL_VERSION - 1, PROTOCOL_VERSION + 1])
    def test_refuses_a_drive_on_another_protocol_version(self, start: object, version: int) -> None:
        """Protocol 1 (CRC-8) and 2 (Profile 5 CRC, boot IDs) drives announce their version
        in DriveStatus; protocol 3 (this CRC, no fault classes) and a newer one in its session
        frame (hello, CRC right): refused after 3 such frames with no valid DriveStatus,
        naming both versions."""
        d: FakeDrive = start(startup_timeout_s=5.0)  # type: ignore[operator]
        for k in range(3):
            if version == 1:  # a protocol-1 DriveStatus: CRC-8 in byte 0, 4-bit counter, state READY
                data = bytearray([0, k | 0x10, 0, 0, 0, 0, 0, 255])
                data[0] = v1_crc8(ID_STATUS, data)
                d.send_raw(ID_STATUS, bytes(data))
            elif version == 2:
                aid, data = encode(DriveStatus(k, version, 11, int(DriveState.READY), 0, 0))
                d.send_raw(aid, v2_sealed(aid, data))
            else:
                d.send_raw(ID_DSESSION, d.peer.session_frame(version=version))
        d.thread.join(timeout=5)
        assert [type(e) for e in d.errors] == [ProtocolVersionError]
        assert f"version {version}" in str(d.errors[0]) and f"version {PROTOCOL_VERSION}" in str(d.errors[0])
        assert d.node.stats.steps == 0 and d.node.rx.counters.accepted == 0
        assert d.node.rx.counters.wrong_version == 3 and d.node.rx.peer_s == 0

    def test_sends_no_data_frame_before_the_handshake(self, start: object) -> None:
        """Until it knows a drive session the controller sends its ControllerSession hello
        (folded with 0) with every heartbeat period and nothing else: no heartbeat, no request,
        no command; the handshake made, its heartbeats (and, for a READY drive, ENABLE) follow."""
        d: FakeDrive = start()  # type: ignore[operator]
        seen = frames_for(d.bus, 0.35)
        assert len(seen) >= 2, seen
        # nothing on the host link either: no host said hello
        assert {m.arbitration_id for m in seen} == {ID_CSESSION}
        for m in seen:
            assert int.from_bytes(m.data[4:8], "little") == CONTROLLER_SESSION and m.data[3] == PROTOCOL_VERSION
            assert e2e_crc_v3(ID_CSESSION, m.data, 0, CONTROLLER_SESSION, 0) == m.data[0] | m.data[1] << 8
        assert d.node.rx.peer_s == 0 and d.node.stats.frames_received == 0
        d.peer.handshake()
        d.status(DriveState.READY)
        d.expect_request(DriveRequest.ENABLE)
        deadline = time.monotonic() + 1.0
        while not d.heartbeats and time.monotonic() < deadline:
            d.next_message(timeout_s=0.1)
        assert d.heartbeats  # accepted by the drive's receiver (next_message asserts it)
        assert d.node.rx.peer_s == DRIVE_SESSION

    def test_renews_its_session_after_an_outage_beyond_ambiguous_outage_s(self, start: object) -> None:
        """Realtime, feedback missing for longer than `ambiguous_outage_s` (the sample count
        could not size the gap): the controller renews its session once (S + 1, announced at
        once, folded with the drive's: the drive learns it as a new controller session), every
        stream restarts at n 0 (its next command is n 0 of the new pair), the old pair's
        feedback is void, and the gap to the new pair's first feedback is sized by time."""
        clock = FakeClock()
        d = self.running(start, mode="realtime", feedback_timeout_s=0.02, safe_stop_after_s=0.05,
                         ambiguous_outage_s=0.1, clock=clock)
        dt = d.node.dt_s
        for k in range(3):
            clock.advance(dt)
            d.feedback(100 * k, 90 * k)
            d.expect_command()
        t_last = clock.t
        old = list(d.sent)
        first_new: WheelVoltageCmd | None = None
        for _ in range(6):  # 6 x 25 ms: one timeout each, past 0.1 s from the 4th/5th on
            clock.advance(0.025)
            c = d.expect_command()
            if first_new is None and d.peer.rx.peer_s != CONTROLLER_SESSION:
                first_new = c
        assert first_new is not None, "no session renewal after the outage"
        assert first_new.counter == 0  # the new pair's first command (accepted: next_message)
        s = d.node.stats
        assert s.session_renewals == 1 and d.node.session == s.session == CONTROLLER_SESSION + 1
        assert d.peer.rx.peer_s == CONTROLLER_SESSION + 1 and d.peer.rx.counters.peer_reboots == 1
        for f in old:  # the old pair's feedback: bound to the old session
            d.send_raw(f.arbitration_id, f.data)
        assert d.next_message(timeout_s=0.3) is None
        assert d.node.rx.counters.bad_crc == len(old) and s.steps == 3
        clock.advance(dt)
        fb = d.feedback(500, 450)  # the drive's first feedback of the new pair
        assert fb.n == 0
        d.expect_command()
        assert s.steps == 4 and s.long_gaps == 1
        assert s.last_long_gap_periods == round((clock.t - t_last) / dt)

    def test_gives_up_when_no_drive_answers(self, start: object) -> None:
        d: FakeDrive = start(startup_timeout_s=0.2)  # type: ignore[operator]
        d.thread.join(timeout=5)
        assert [type(e) for e in d.errors] == [DriveUnavailableError]
        assert "no DriveStatus" in str(d.errors[0])
        assert d.node.stats.steps == 0


class FeedbackGap(can.BusABC):
    """The controller's bus with every EncoderFeedback dropped on receive while `dropping` is
    set (an outage of the drive -> controller direction; the other frames get through)."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.dropping = threading.Event()
        self.dropped = 0
        super().__init__(channel="feedback-gap", can_filters=None)

    def _apply_filters(self, filters: object) -> None:
        self.inner.set_filters(filters)  # type: ignore[arg-type]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.inner.recv(timeout)
        if msg is not None and msg.arbitration_id == ID_FB and self.dropping.is_set():
            self.dropped += 1
            return None  # the node's loop looks again until its own deadline
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def shutdown(self) -> None:
        super().shutdown()  # the inner bus is the test's to close


@pytest.mark.realtime
def test_a_long_feedback_outage_renews_the_session_and_the_drive_takes_it_as_a_controller_reboot() -> None:
    """Both nodes, realtime: the controller hears no feedback for 0.4 s (longer than its
    `ambiguous_outage_s`, 0.15 s here) while its commands and heartbeats keep reaching the
    drive. It renews its session once; the RUNNING drive takes the new controller session as
    a reboot (FAULT with CONTROLLER_REBOOT), the controller clears and re-enables it, sizes the
    gap by time (one long gap) and completes its run. The drive's own watchdogs are set wide
    here, so that nothing but the renewal can fault it on a loaded host."""
    from hil.plant_node import PlantNode, PlantNodeConfig
    from protocol.codec import FaultFlag

    vch = f"ddmr-renew-{uuid.uuid4().hex[:10]}"
    sc = load_scenario("paper-a")
    drive_bus, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    ctrl_bus, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    gap = FeedbackGap(ctrl_bus)
    stop = threading.Event()
    try:
        plant = PlantNode(sc, drive_bus, PlantNodeConfig(
            mode="realtime", watchdog_timeout_s=1.0, controller_lost_timeout_s=None, record=False, session=DRIVE_SESSION,
        ))
        ctrl = ControllerNode(sc, gap, make_node_controller("fixed", sc), ControllerNodeConfig(
            mode="realtime", n_steps=1200, ambiguous_outage_s=0.15, record=False, session=CONTROLLER_SESSION,
        ))
        errors: list[BaseException] = []

        def run_ctrl() -> None:
            try:
                ctrl.run(stop)
            except Exception as exc:
                errors.append(exc)

        th_p = threading.Thread(target=plant.run, args=(stop,), daemon=True)
        th_c = threading.Thread(target=run_ctrl, daemon=True)
        th_p.start()
        th_c.start()
        deadline = time.monotonic() + 20.0
        while ctrl.stats.steps < 300 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert ctrl.stats.steps >= 300, (ctrl.stats.steps, errors)
        gap.dropping.set()
        time.sleep(0.4)
        gap.dropping.clear()
        th_c.join(timeout=30.0)
        assert not th_c.is_alive() and not errors, errors
    finally:
        stop.set()
        for th in (th_p, th_c):
            th.join(timeout=5.0)
        gap.shutdown()
        ctrl_bus.shutdown()
        drive_bus.shutdown()
    cs, ps = ctrl.stats, plant.stats
    assert gap.dropped > 0 and cs.end_reason == "completed"
    assert cs.session_renewals == 1 and ctrl.session == cs.session == CONTROLLER_SESSION + 1
    assert ps.controller_reboots == 1 and plant.rx.peer_s == CONTROLLER_SESSION + 1
    assert [f for _, f in ps.fault_log] == [int(FaultFlag.CONTROLLER_REBOOT)], ps.fault_log
    assert cs.drive_faults == 1 and cs.reenables >= 1 and cs.drive_reboots == 0
    assert cs.long_gaps == 1 and cs.last_long_gap_periods >= 0.35 / sc.rates.inner_dt_s, cs.last_long_gap_periods


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
class TestControllerNodeVcan(TestControllerNodeVirtual):
    bus_kind = "socketcan"
    channel = "vcan0"


def test_error_passive_is_counted_and_bus_off_safe_stops(virtual_channel: str) -> None:
    """What SocketCAN delivers on the node's socket: error-passive (CAN_ERR_CRTL, data[1]
    TX/RX passive) is not bus-off, the node still sends: counted, the loop goes on; bus-off
    commands 0 V (SAFE_STOP) until CAN_ERR_RESTARTED."""
    sc = load_scenario("paper-a")
    bus, _ = open_bus("virtual", "vcan0", virtual_channel=virtual_channel)
    try:
        node = ControllerNode(sc, bus, make_node_controller("fixed", sc), ControllerNodeConfig(n_steps=10))
        node.state = ControllerState.RUNNING
        for passive in (0x10, 0x20):
            msg = can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes((0, passive, 0, 0, 0, 0, 0, 0)))
            node.rx.classify(msg.arbitration_id, msg.data, is_error_frame=True)
            node._on_error_frame(msg)
            assert node.state == ControllerState.RUNNING and not node.bus_off
        assert node.rx.counters.error_passive == 2 and node.stats.safe_stops == 0
        node._on_error_frame(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
        assert node.state == ControllerState.SAFE_STOP and node.bus_off and node.last_mv == (0, 0)
        node._on_error_frame(can.Message(arbitration_id=0x100, is_error_frame=True, data=bytes(8)))
        assert not node.bus_off and node.stats.bus_restarts == 1
    finally:
        bus.shutdown()
