"""Plausibility checks above E2E: a frame that passes the CRC but is physically impossible
is rejected, counted `implausible`, and leaves the counter state as if it had never
arrived; and the controller's outage sizing by the drive's sample count (exact below 2048
periods, by the watched time beyond), and its re-base after a drive reboot. The nodes'
handlers are driven directly with chosen arrival times (no threads, no sleeps): what is
asserted is the decision, not the timing."""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator

import can
import pytest

from common.errors import ConfigError
from hil.bus import open_bus
from hil.controller_node import (
    ControllerNode,
    ControllerNodeConfig,
    make_node_controller,
    max_feedback_counts_per_period,
)
from hil.faults.tracking import TrackingReceiver
from hil.plant_node import PlantNode, PlantNodeConfig
from protocol.codec import (
    PROTOCOL_VERSION,
    CmdId,
    DriveRequest,
    DriveSession,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    VoltageMode,
    WheelVoltageCmd,
    encode_drive_control,
    encode_drive_session,
    encode_encoder_feedback,
    encode_wheel_voltage_cmd,
    frame_id,
)
from protocol.codec import DriveControl as DriveControlMsg
from protocol.e2e import E2EReceiver, RxStatus
from sim.scenario import Scenario, load_scenario

ID_FB = frame_id(1, CmdId.ENCODER_FEEDBACK)
ID_CMD = frame_id(1, CmdId.WHEEL_VOLTAGE_CMD)
ID_CONTROL = frame_id(1, CmdId.DRIVE_CONTROL)
ID_STATUS = frame_id(1, CmdId.DRIVE_STATUS)
ID_DRIVE_SESSION = frame_id(1, CmdId.DRIVE_SESSION)
S_DRIVE, S_CONTROLLER = 5, 7  # the sessions of the pair these frames are sealed for


def _fb(counter: int, enc_r: int, enc_l: int, *, s_drive: int = S_DRIVE, s_controller: int = S_CONTROLLER) -> bytes:
    """EncoderFeedback with n = counter (the first 4096 of a pair) of the pair given."""
    return encode_encoder_feedback(
        EncoderFeedback(counter % 4096, 0, enc_r % (1 << 16), enc_l % (1 << 16)), fv=(counter, s_drive, s_controller)
    )


def _cmd(counter: int, u_r_mv: int, u_l_mv: int) -> bytes:
    return encode_wheel_voltage_cmd(
        WheelVoltageCmd(counter, True, int(VoltageMode.VOLTAGE), u_r_mv, u_l_mv), fv=(counter, S_CONTROLLER, S_DRIVE)
    )


def _drive_hello(session: int) -> bytes:
    """A rebooted drive's first DriveSession: its new session, folded with 0."""
    return encode_drive_session(DriveSession(0, PROTOCOL_VERSION, session))


def _controller_rx() -> E2EReceiver:
    rx = E2EReceiver.for_controller(session=S_CONTROLLER)
    rx.sessions["Drive"] = S_DRIVE  # as learnt in the handshake
    return rx


# --- E2E receiver: taking an accepted frame back ---------------------------------------------


def test_reject_implausible_restores_the_counter_state() -> None:
    rx = _controller_rx()
    assert rx.classify(ID_FB, _fb(0, 0, 0)).status is RxStatus.OK
    # a corrupted copy with counter 2 (SKIP) is taken back: the genuine 1 is then OK, not stale
    assert rx.classify(ID_FB, _fb(2, 30_000, 1)).status is RxStatus.SKIP
    assert rx.reject_implausible(ID_FB)
    assert rx.classify(ID_FB, _fb(1, 10, 10)).status is RxStatus.OK
    # and a copy with the genuine counter (delta 1) taken back: the genuine one is not a repeat
    assert rx.classify(ID_FB, _fb(2, 20_000, 1)).status is RxStatus.OK
    assert rx.reject_implausible(ID_FB)
    assert rx.classify(ID_FB, _fb(2, 20, 20)).status is RxStatus.OK
    d = rx.counters.as_dict()
    assert (d["ok"], d["counter_skip"], d["lost_frames"], d["implausible"]) == (3, 0, 0, 2)
    assert d["received"] == 5 and d["rejected"] == 2 and d["accepted"] == 3


def test_only_the_frame_classified_last_can_be_taken_back() -> None:
    rx = _controller_rx()
    assert not rx.reject_implausible(ID_FB)  # nothing accepted yet
    rx.classify(ID_FB, _fb(0, 0, 0))
    rx.classify(ID_FB, _fb(0, 0, 0))  # REPEAT in between
    assert not rx.reject_implausible(ID_FB)
    assert rx.counters.implausible == 0 and rx.counters.ok == 1


def test_tracking_receiver_moves_a_caught_suspect_out_of_applied_bad() -> None:
    bad = _fb(1, 25_000, 3)
    suspects = {(ID_FB, bad)}
    tr = TrackingReceiver(node_id=1, cmd_ids=[CmdId.ENCODER_FEEDBACK], suspects=suspects, role="Controller")
    tr.sessions.update(Drive=S_DRIVE, Controller=S_CONTROLLER)
    tr.classify(ID_FB, _fb(0, 0, 0))
    tr.classify(ID_FB, bad)
    assert tr.applied_bad == 1
    assert tr.reject_implausible(ID_FB)
    assert (tr.applied_bad, tr.implausible_bad, tr.implausible_genuine) == (0, 1, 0)
    assert tr.applied_bad_by_id[ID_FB] == 0
    tr.classify(ID_FB, _fb(1, 10, 10))
    assert tr.reject_implausible(ID_FB)  # a genuine frame taken back is a false alarm, counted as such
    assert tr.implausible_genuine == 1


# --- the bound ---------------------------------------------------------------------------------


def test_feedback_bound_is_twice_the_no_load_speed_per_period() -> None:
    sc = load_scenario("paper-a")
    omega = sc.drive.supply_v * sc.robot.M1_nm_per_v / sc.robot.M2_nms_per_rad
    assert omega == pytest.approx(16.0)
    b = max_feedback_counts_per_period(sc, 2.0)
    assert b == pytest.approx(2 * 16.0 * 65536 / (2 * math.pi) / 1000.0)
    assert b == pytest.approx(333.77, abs=0.01)
    assert max_feedback_counts_per_period(sc, None) is None


def test_bad_margins_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="plausibility_margin"):
        ControllerNodeConfig(plausibility_margin=0.5).validate()
    with pytest.raises(ConfigError, match="cmd_margin_frac"):
        PlantNodeConfig(cmd_margin_frac=-0.1).validate()


# --- the nodes ---------------------------------------------------------------------------------


@pytest.fixture
def wire() -> Iterator[tuple[Scenario, can.BusABC, can.BusABC]]:
    vch = f"ddmr-test-{uuid.uuid4().hex[:10]}"
    node_bus, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    peer, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    try:
        yield load_scenario("paper-a"), node_bus, peer
    finally:
        node_bus.shutdown()
        peer.shutdown()


def _controller(sc: Scenario, bus: can.BusABC, mode: str) -> ControllerNode:
    node = ControllerNode(
        sc, bus, make_node_controller("fixed", sc), ControllerNodeConfig(mode=mode, n_steps=500, session=S_CONTROLLER)
    )
    node.rx.sessions["Drive"] = S_DRIVE  # as learnt in the handshake
    node.state = node.state.RUNNING
    return node


def _deliver(node: ControllerNode, data: bytes, t_s: float) -> bool:
    """What the node's receive path does with one frame: E2E, then the feedback handler.
    True when the controller stepped on it."""
    res = node.rx.classify(ID_FB, data)
    if not isinstance(res.message, EncoderFeedback):
        return False
    before = node.stats.steps
    node._on_feedback(res.message, t_s)
    return node.stats.steps == before + 1


def test_controller_rejects_a_count_jump_and_takes_the_next_good_frame(wire: tuple[Scenario, can.BusABC, can.BusABC]) -> None:
    sc, bus, _ = wire
    node = _controller(sc, bus, "lockstep")
    assert _deliver(node, _fb(0, 1000, 1000), 0.0)
    assert not _deliver(node, _fb(1, 1000 + 334, 1000), 0.001)  # 334 > 333.8 counts in one period
    assert node.stats.implausible_feedback == 1 and node.rx.counters.implausible == 1
    assert _deliver(node, _fb(1, 1000 + 333, 1000 - 333), 0.001)  # the genuine frame: OK, not a repeat
    # over a gap of 2 periods (one feedback lost) twice the change is plausible
    assert _deliver(node, _fb(3, 1333 + 660, 667 - 660), 0.003)
    assert node._k_ref == 3 and node.stats.steps == 3
    # wrap-safe: 2^16 - 1 -> 2 on the wire is +3 counts, unwrapped for the controller
    node2 = _controller(sc, bus, "lockstep")
    assert _deliver(node2, _fb(0, (1 << 16) - 1, 5), 0.0)
    assert _deliver(node2, _fb(1, 2, 5), 0.001)
    assert node2.stats.implausible_feedback == 0
    assert node2._last_fb is not None and node2._last_fb.enc_r == (1 << 16) + 2


def test_drive_rejects_a_command_beyond_the_supply_margin(wire: tuple[Scenario, can.BusABC, can.BusABC]) -> None:
    sc, bus, peer = wire
    node = PlantNode(sc, bus, PlantNodeConfig(mode="lockstep", controller_lost_timeout_s=None, session=S_DRIVE))
    node.boot(0.0)
    node.rx.sessions["Controller"] = S_CONTROLLER  # as learnt in the handshake
    enable = encode_drive_control(DriveControlMsg(0, int(DriveRequest.ENABLE), 0), fv=(0, S_CONTROLLER, S_DRIVE))
    node.handle(can.Message(arbitration_id=ID_CONTROL, data=enable, is_extended_id=False), 0.0)
    assert node.state == DriveState.RUNNING
    assert node.max_cmd_mv == 25200
    t_before = node.plant.t_s
    node.handle(can.Message(arbitration_id=ID_CMD, data=_cmd(0, 25201, 0), is_extended_id=False), 0.001)
    assert node.stats.implausible_cmds == 1 and node.rx.counters.implausible == 1
    assert node.stats.commands_applied == 0 and node.plant.t_s == t_before  # not applied, no period
    assert node.last_cmd_tick == 0  # and it did not feed the watchdog
    # the genuine frame with the same counter is applied; within the margin it is clamped
    node.handle(can.Message(arbitration_id=ID_CMD, data=_cmd(0, 25200, -24500), is_extended_id=False), 0.002)
    assert node.stats.commands_applied == 1 and node.echo == 0 and node.rx.counters.counter_repeat == 0
    assert node.u_mv == (25200, -24500)
    while peer.recv(timeout=0.0) is not None:  # the frames the drive sent (status, feedback)
        pass


def _realtime_outage(node: ControllerNode, outage_periods: int, *, look_every_s: float = 0.003) -> int:
    """Tick 0 at t = 0, then no feedback for `outage_periods` periods while the node looks
    every `look_every_s` (its feedback timeouts), then the drive's next sample arrives.
    Returns the reference index after it."""
    assert _deliver(node, _fb(0, 0, 0), 0.0)
    t = look_every_s
    while t < outage_periods * 0.001:
        node._on_timeout(t)
        t += look_every_s
    counts = 3 * outage_periods  # 3 counts per period: plausible over any gap, wrap-safe below 10,900
    t_s = outage_periods * 0.001 + 0.0001
    if node.stats.session_renewals:
        # the controller renewed its session: the drive's streams restart at n 0 for the new pair,
        # and a frame of the old pair fails the CRC
        assert node.rx.classify(ID_FB, _fb(outage_periods, counts, counts)).status is RxStatus.BAD_CRC
        assert _deliver(node, _fb(0, counts, counts, s_controller=node.rx.own_s), t_s)
    else:
        assert _deliver(node, _fb(outage_periods, counts, counts), t_s)
    return node._k_ref


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_an_outage_is_sized_exactly_by_the_sample_count(wire: tuple[Scenario, can.BusABC, can.BusABC], mode: str) -> None:
    sc, bus, _ = wire
    for n in (5, 16, 17, 100, 500, 1800):
        node = _controller(sc, bus, mode)
        assert _realtime_outage(node, n) == n, n
        assert node.stats.long_gaps == 0 and node.stats.max_gap_periods == n
        assert node.stats.session_renewals == 0


def test_an_outage_beyond_the_sample_count_is_sized_by_the_watched_time(wire: tuple[Scenario, can.BusABC, can.BusABC]) -> None:
    sc, bus, _ = wire
    for n in (2500, 3000, 5000):
        node = _controller(sc, bus, "realtime")
        assert node.ambiguous_outage_s == pytest.approx(0.9 * 2048 * 0.001)
        assert _realtime_outage(node, n) == n, n
        assert node.stats.long_gaps == 1 and node.stats.last_long_gap_periods == n
        assert node.stats.session_renewals == 1 and node.rx.own_s == S_CONTROLLER + 1


def test_after_a_long_outage_the_bound_follows_the_wall_clock(wire: tuple[Scenario, can.BusABC, can.BusABC]) -> None:
    sc, bus, _ = wire
    node = _controller(sc, bus, "realtime")
    assert _deliver(node, _fb(0, 0, 0), 0.0)
    for i in range(1, 34):
        node._on_timeout(0.003 * i)
    assert _deliver(node, _fb(100, 200 * 100, 200 * 100), 0.1)  # 200 counts/period over 100 periods
    assert node.stats.implausible_feedback == 0
    # but not 400 counts per period of the 101 that can have elapsed
    assert not _deliver(node, _fb(101, 200 * 100 + 400 * 103, 0), 0.101)


def test_a_stall_of_the_node_itself_is_not_counted_as_drive_time(wire: tuple[Scenario, can.BusABC, can.BusABC]) -> None:
    sc, bus, _ = wire
    node = _controller(sc, bus, "realtime")
    assert _deliver(node, _fb(0, 0, 0), 0.0)
    node._on_timeout(0.030)  # woke 30 ms late: the emulator in the same process slipped too
    assert _deliver(node, _fb(1, 20, 20), 0.031)
    assert node._k_ref == 1 and node.stats.long_gaps == 0


def test_after_a_drive_reboot_the_counts_are_rebased_without_a_false_trip(wire: tuple[Scenario, can.BusABC, can.BusABC]) -> None:
    sc, bus, _ = wire
    node = _controller(sc, bus, "realtime")
    node.drive_state = DriveState.RUNNING
    assert _deliver(node, _fb(0, 30_000, 20_000), 0.0)
    assert _deliver(node, _fb(1, 30_010, 20_010), 0.001)
    for i in range(1, 34):
        node._on_timeout(0.001 + 0.003 * i)
    res = node.rx.classify(ID_DRIVE_SESSION, _drive_hello(S_DRIVE + 1))
    assert res.accepted and res.new_session and res.reply and node.rx.peer_s == 0
    node._on_drive_reboot()
    # the handshake's end: the new drive's answer to the controller's reply, folded with it
    answer = encode_drive_session(DriveSession(1, PROTOCOL_VERSION, S_DRIVE + 1), fv=(0, S_DRIVE + 1, S_CONTROLLER))
    assert node.rx.classify(ID_DRIVE_SESSION, answer).pair_changed and node.rx.peer_s == S_DRIVE + 1
    assert node.rx.classify(ID_FB, _fb(2, 30_020, 20_020)).status is RxStatus.BAD_CRC  # the old boot's
    node._on_status(DriveStatus(0, PROTOCOL_VERSION, S_DRIVE + 1, int(DriveState.READY), 0, 0))
    # a fresh board's first sample: sample count 0, counts from 0 -- a 30,000-count "jump"
    assert _deliver(node, _fb(0, 0, 0, s_drive=S_DRIVE + 1), 0.101)
    s = node.stats
    assert (s.drive_reboots, s.implausible_feedback) == (1, 0)
    assert node._k_ref == 1 + 100  # the reference advanced by the wall time since the last feedback
    assert node._last_fb is not None and (node._last_fb.enc_r, node._last_fb.enc_l) == (30_010, 20_010)
    assert _deliver(node, _fb(1, 12, 13, s_drive=S_DRIVE + 1), 0.102)  # and the next frame continues from there
    assert (node._last_fb.enc_r, node._last_fb.enc_l) == (30_022, 20_023)


def test_lockstep_never_sizes_a_gap_by_the_wall_clock(wire: tuple[Scenario, can.BusABC, can.BusABC]) -> None:
    """A lockstep drive advances one period per command: a 3 s stall of the host is not
    3000 drive periods (the matrix's babble case at load 15 hit exactly this)."""
    sc, bus, _ = wire
    node = _controller(sc, bus, "lockstep")
    assert _deliver(node, _fb(0, 0, 0), 0.0)
    for i in range(1, 7):
        node._on_timeout(0.5 * i)
    assert _deliver(node, _fb(6, 30, 30), 3.0)
    assert node._k_ref == 6 and node.stats.long_gaps == 0
