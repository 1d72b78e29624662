"""The receiver's classification (protocol v3): sessions and their handshake, the candidate n
and the CRC over the freshness value, the counter and time policy, replays of any age and
across reboots, resync and renewal, version rules, error frames, the bus monitor, and
fuzzing every decoder."""

from __future__ import annotations

import random
from collections import Counter
from collections.abc import Callable

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.errors import ConfigError
from protocol.codec import (
    COUNTER_BITS,
    PROTOCOL_VERSION,
    CmdId,
    ControllerHeartbeat,
    ControllerSession,
    DriveControl,
    DriveStatus,
    EncoderFeedback,
    Message,
    WheelVoltageCmd,
    encode,
    encode_controller_heartbeat,
    encode_wheel_voltage_cmd,
)
from protocol.crc8 import e2e_crc as v1_crc8
from protocol.crc16 import e2e_crc16, e2e_crc_v3
from protocol.e2e import (
    ACCEPTED_STATUSES,
    FRESHNESS_SLACK_PERIODS,
    E2EReceiver,
    RxCounters,
    RxResult,
    RxStatus,
    counter_name,
    freshness_window,
)

FB_ID = 0x029
CMD_ID = 0x02C
ST_ID = 0x021
HB_ID = 0x023
CTL_ID = 0x022
DIAG_ID = 0x024
DS_ID = 0x025  # DriveSession
CS_ID = 0x026  # ControllerSession

S_DRIVE, S_CTRL = 1000, 2000


# --- helpers: two nodes' receivers as the nodes use them -----------------------------


def _session_frame(node: E2EReceiver, *, reply: bool = False, counter: int = 0) -> tuple[int, bytes]:
    msg, fv = node.session_message(counter, reply=reply)
    return encode(msg, fv=fv)


def _handshake(a: E2EReceiver, b: E2EReceiver, *, log: list[tuple[int, bytes]] | None = None) -> int:
    """Session frames exchanged as the nodes do (a starts; a node answers at once every
    frame that returned `reply`) until both know each other; the number of frames sent."""
    queue = [(a, b, _session_frame(a))]
    sent = 1
    while queue and sent < 20:
        src, dst, (arb, data) = queue.pop(0)
        if log is not None:
            log.append((arb, data))
        res = dst.classify(arb, data)
        if res.reply:
            queue.append((dst, src, _session_frame(dst, reply=True)))
            sent += 1
    assert a.peer_s == b.own_s and b.peer_s == a.own_s, "handshake did not complete"
    return sent


def _pair(s_drive: int = S_DRIVE, s_ctrl: int = S_CTRL) -> tuple[E2EReceiver, E2EReceiver]:
    d = E2EReceiver.for_drive(session=s_drive)
    c = E2EReceiver.for_controller(session=s_ctrl)
    _handshake(d, c)
    return d, c


def _msg(cmd: int, counter: int, i: int = 0) -> Message:
    """A genuine message of `cmd` with these counter bits; the rest varies with i."""
    if cmd == CmdId.WHEEL_VOLTAGE_CMD:
        return WheelVoltageCmd(counter, True, 0, (i * 7) % 20000 - 10000, -((i * 13) % 20000) + 10000)
    if cmd == CmdId.ENCODER_FEEDBACK:
        return EncoderFeedback(counter, i % 16, (i * 100) % 65536, (i * 90) % 65536)
    if cmd == CmdId.DRIVE_STATUS:
        return DriveStatus(counter, PROTOCOL_VERSION, S_DRIVE & 0xFF, 2, 0, i % 256)
    if cmd == CmdId.CONTROLLER_HEARTBEAT:
        return ControllerHeartbeat(counter, PROTOCOL_VERSION, S_CTRL & 0xFF, 1, 0, i % 256)
    if cmd == CmdId.DRIVE_CONTROL:
        return DriveControl(counter, 1, i)
    raise AssertionError(cmd)


def _send(tx: E2EReceiver, cmd: int, i: int = 0) -> tuple[int, bytes]:
    """The next frame of `cmd` from node `tx` (its n counted), sealed as the node seals it."""
    n = tx.take_n(cmd)
    assert n is not None, "no peer session: the node sends no data"
    return encode(_msg(cmd, n & ((1 << COUNTER_BITS[cmd]) - 1), i), fv=tx.fv(n))


def _frame_n(cmd: int, n: int, s_tx: int, s_rx: int, i: int = 0) -> bytes:
    """A frame of `cmd` with count n under the pair (s_tx, s_rx): what a sender sent or will send."""
    return encode(_msg(cmd, n & ((1 << COUNTER_BITS[cmd]) - 1), i), fv=(n, s_tx, s_rx))[1]


def _fb(n: int, i: int = 0) -> bytes:
    return _frame_n(CmdId.ENCODER_FEEDBACK, n, S_DRIVE, S_CTRL, i)


def _ctrl() -> E2EReceiver:
    return _pair()[1]


def _statuses(rx: E2EReceiver, ns: list[int]) -> list[RxStatus]:
    return [rx.classify(FB_ID, _fb(n)).status for n in ns]


# --- sessions: the handshake ---------------------------------------------------------


def test_handshake_from_cold_and_data_only_after_it() -> None:
    d = E2EReceiver.for_drive(session=S_DRIVE)
    c = E2EReceiver.for_controller(session=S_CTRL)
    assert d.take_n(CmdId.ENCODER_FEEDBACK) is None and c.take_n(CmdId.WHEEL_VOLTAGE_CMD) is None
    # a data frame before the handshake: nothing to check it against
    early = _frame_n(CmdId.ENCODER_FEEDBACK, 0, S_DRIVE, S_CTRL)
    assert c.classify(FB_ID, early).status is RxStatus.WRONG_SESSION
    log: list[tuple[int, bytes]] = []
    assert _handshake(d, c, log=log) == 4  # hello, its answer, the learnt answer, a refresh
    assert [a for a, _ in log] == [DS_ID, CS_ID, DS_ID, CS_ID]
    assert (d.peer_s, c.peer_s) == (S_CTRL, S_DRIVE) and d.hello_from == c.hello_from == 0
    arb, data = _send(d, CmdId.ENCODER_FEEDBACK)
    res = c.classify(arb, data)
    assert res.status is RxStatus.OK and res.n == 0
    # periodic session frames after the handshake are refreshes: nothing changes
    res = c.classify(*_session_frame(d, counter=7))
    assert res.status is RxStatus.OK and not (res.reply or res.new_session or res.pair_changed)
    assert c.classify(*_send(d, CmdId.ENCODER_FEEDBACK)).n == 1  # the stream went on


def test_the_handshake_completes_whichever_node_starts_and_when_both_hello_at_once() -> None:
    for first in ("drive", "controller"):
        d = E2EReceiver.for_drive(session=5)
        c = E2EReceiver.for_controller(session=6)
        _handshake(d, c) if first == "drive" else _handshake(c, d)
    d = E2EReceiver.for_drive(session=5)
    c = E2EReceiver.for_controller(session=6)
    hd, hc = _session_frame(d), _session_frame(c)  # both boot and hello, crossing on the bus
    rd, rc = c.classify(*hd), d.classify(*hc)
    assert rd.reply and rc.reply and d.peer_s == c.peer_s == 0
    ad, ac = _session_frame(c, reply=True), _session_frame(d, reply=True)
    assert d.classify(*ad).reply and c.classify(*ac).reply  # each learns from the other's answer
    assert (d.peer_s, c.peer_s) == (6, 5)


def test_session_frame_rules_refresh_stale_hello_and_version() -> None:
    d, c = _pair()
    old = _session_frame(d)  # folded with S_CTRL, session S_DRIVE
    # the drive reboots with a greater session: its hello drops the known one at the controller
    d2 = E2EReceiver.for_drive(session=S_DRIVE + 1)
    res = c.classify(*_session_frame(d2))
    assert res.accepted and res.new_session and res.reply and res.pair_changed
    assert c.peer_s == 0 and c.hello_from == S_DRIVE + 1 and c.counters.peer_reboots == 1
    assert c.take_n(CmdId.WHEEL_VOLTAGE_CMD) is None  # the controller sends no data now
    _handshake(d2, c)
    assert c.peer_s == S_DRIVE + 1
    assert c.classify(*old).status is RxStatus.STALE  # an older session of the drive
    assert c.peer_s == S_DRIVE + 1
    # a hello of the known session (sent before the drive learnt the controller, crossing its
    # answer; or replayed): taken, nothing changes, no answer; one of an older session: stale
    res = c.classify(*_session_frame(E2EReceiver.for_drive(session=S_DRIVE + 1)))
    assert res.status is RxStatus.OK and not (res.reply or res.pair_changed or res.new_session)
    assert c.peer_s == S_DRIVE + 1 and c.hello_from == 0
    assert c.classify(*_session_frame(E2EReceiver.for_drive(session=S_DRIVE))).status is RxStatus.STALE
    # another protocol version with a passing CRC
    bad = bytearray(_session_frame(d2)[1])
    bad[3] = 2
    crc = e2e_crc_v3(DS_ID, bad, 0, S_DRIVE + 1, S_CTRL)
    bad[0], bad[1] = crc & 0xFF, crc >> 8
    assert c.classify(DS_ID, bytes(bad)).status is RxStatus.WRONG_VERSION and c.peer_version == {"Drive": 2}
    # a corrupted session frame
    bad = bytearray(_session_frame(d2)[1])
    bad[5] ^= 4
    assert c.classify(DS_ID, bytes(bad)).status is RxStatus.BAD_CRC
    assert c.peer_s == S_DRIVE + 1 and c.counters.peer_reboots == 1


def test_old_session_frames_replayed_to_a_freshly_booted_node_teach_it_nothing() -> None:
    d, c = _pair(50, 60)
    old_folded = _session_frame(c, counter=3)  # folded with the drive's session 50
    c = E2EReceiver.for_controller(session=61)  # the controller reboots
    old_hello = _session_frame(c)  # a hello of session 61
    _handshake(c, d)
    c = E2EReceiver.for_controller(session=62)  # the controller boots again
    d = E2EReceiver.for_drive(session=51)  # ... and so does the drive: both fresh
    assert d.classify(*old_folded).status is RxStatus.BAD_CRC  # folded with the drive's old session
    res = d.classify(*old_hello)  # answered once, nothing learnt
    assert res.accepted and res.reply and d.peer_s == 0 and d.hello_from == 61
    assert d.take_n(CmdId.ENCODER_FEEDBACK) is None
    answer = _session_frame(d, reply=True)  # folded with the dead session 61
    assert d.hello_from == 0
    assert c.classify(*answer).status is RxStatus.BAD_CRC  # the real controller (62) ignores it
    _handshake(d, c)  # the real peers still find each other
    assert (d.peer_s, c.peer_s) == (62, 51)


def test_a_known_peer_session_wins_over_a_pending_hello_when_folding() -> None:
    """A replayed old hello to a node that knows its peer must not poison the node's answer."""
    d, c = _pair(7, 9)
    hello = _session_frame(E2EReceiver.for_controller(session=8))  # older than 9
    assert d.classify(*hello).status is RxStatus.STALE and d.hello_from == 0
    d.hello_from = 8  # even with a hello pending, the answer folds the known session
    res = c.classify(*_session_frame(d, reply=True))
    assert res.status is RxStatus.OK and c.peer_s == 7


# --- data frames: the candidate n and the counter policy ----------------------------


def test_accepts_a_clean_stream_across_the_wraps_and_reports_full_n() -> None:
    d, c = _pair()
    for k in range(9000):  # across two 12-bit wraps
        arb, data = _send(d, CmdId.ENCODER_FEEDBACK, k)
        res = c.classify(arb, data)
        assert res.status is RxStatus.OK and res.n == k
        assert res.message == _msg(CmdId.ENCODER_FEEDBACK, k % 4096, k)
    assert c.counters.ok == 9000 + 2 and c.counters.rejected == 0  # + the two session frames


@pytest.mark.parametrize(
    ("ns", "expected", "lost"),
    [
        ([4, 5], [RxStatus.OK, RxStatus.OK], 0),
        ([3], [RxStatus.REPEAT], 0),
        ([5], [RxStatus.SKIP], 1),
        ([503], [RxStatus.SKIP], 499),  # a 500-period outage, sized exactly
        ([2050], [RxStatus.SKIP], 2046),  # delta 2047: the window's edge
        ([2051], [RxStatus.BAD_CRC], 0),  # delta 2048: taken as an older n (negative): not this frame
        ([2], [RxStatus.STALE], 0),  # one frame back: reordered/late
        ([2000, 4000, 4095, 4096], [RxStatus.SKIP] * 3 + [RxStatus.OK], 4089),  # the wrap: n goes on past 4095
        ([3, 4], [RxStatus.REPEAT, RxStatus.OK], 0),  # a repeat keeps the reference
        ([5, 7, 6, 8], [RxStatus.SKIP, RxStatus.SKIP, RxStatus.STALE, RxStatus.OK], 2),  # 6 is late: dropped
        ([100, 50, 51, 52, 101], [RxStatus.SKIP] + [RxStatus.STALE] * 3 + [RxStatus.OK], 96),  # no resync
    ],
)
def test_counter_policy(ns: list[int], expected: list[RxStatus], lost: int) -> None:
    c = _ctrl()
    assert _statuses(c, [0, 1, 2, 3]) == [RxStatus.OK] * 4
    assert _statuses(c, ns) == expected
    assert c.counters.lost_frames == lost


def test_a_late_frame_is_stale_but_one_from_beyond_the_half_range_fails_its_crc() -> None:
    """Same session: a frame up to 2047 back is told by its CRC (n' = the older n) and STALE;
    one older than that lands in the window with n' = L + delta, which is not its n: BAD_CRC,
    as is a frame from further ahead than the window (its n' is an older n)."""
    c = _ctrl()
    for n in range(5001):
        assert c.classify(FB_ID, _fb(n)).accepted
    assert c.classify(FB_ID, _fb(5000 - 1000)).status is RxStatus.STALE
    assert c.classify(FB_ID, _fb(5000 - 2048)).status is RxStatus.STALE
    assert c.classify(FB_ID, _fb(5000 - 3000)).status is RxStatus.BAD_CRC  # looks 1096 ahead
    assert c.classify(FB_ID, _fb(5000 - 4096)).status is RxStatus.BAD_CRC  # same wire bits: a repeat?
    assert c.classify(FB_ID, _fb(5000 + 2048)).status is RxStatus.BAD_CRC
    res = c.classify(FB_ID, _fb(5001))
    assert res.status is RxStatus.OK and res.n == 5001
    assert (c.counters.counter_stale, c.counters.bad_crc) == (2, 3)


def test_a_node_window_narrows_the_accepted_delta() -> None:
    c = _ctrl()
    assert c.classify(FB_ID, _fb(0)).status is RxStatus.OK
    assert c.classify(FB_ID, _fb(200), window=100).status is RxStatus.BAD_CRC  # n' would be older
    assert c.classify(FB_ID, _fb(100), window=100).status is RxStatus.SKIP
    assert c.classify(FB_ID, _fb(3000), window=4000).status is RxStatus.BAD_CRC  # clipped to 2047


def test_eight_bit_counters_of_the_heartbeats() -> None:
    d, c = _pair()
    ns = [d.take_n(CmdId.DRIVE_STATUS) for _ in range(400)]
    frames = [_frame_n(CmdId.DRIVE_STATUS, n, S_DRIVE, S_CTRL) for n in ns if n is not None]
    for f in frames[:250]:
        assert c.classify(ST_ID, f).status is RxStatus.OK
    assert c.classify(ST_ID, frames[260]).status is RxStatus.SKIP  # across the 8-bit wrap
    res = c.classify(ST_ID, frames[200])
    assert res.status is RxStatus.STALE


def test_each_rejection_reason() -> None:
    _d, c = _pair()
    good = _fb(0)
    bad_crc = bytes([good[0] ^ 1]) + good[1:]
    cases = [
        ((FB_ID, good[:7]), {}, RxStatus.WRONG_DLC),
        ((FB_ID, good + b"\0"), {}, RxStatus.WRONG_DLC),
        ((FB_ID, bad_crc), {}, RxStatus.BAD_CRC),
        ((FB_ID, good), {"is_extended_id": True}, RxStatus.UNKNOWN_ID),
        ((FB_ID + 0x20, good), {}, RxStatus.UNKNOWN_ID),  # node 2 feedback
        ((CMD_ID, encode_wheel_voltage_cmd(WheelVoltageCmd(0, True, 0, 0, 0))), {}, RxStatus.UNKNOWN_ID),
        ((FB_ID, good), {"is_remote_frame": True}, RxStatus.NOT_DATA),
        ((FB_ID, good), {"is_fd": True}, RxStatus.NOT_DATA),
        ((FB_ID, None), {}, RxStatus.NOT_DATA),
        ((ST_ID, encode(DriveStatus(0, PROTOCOL_VERSION - 1, 0, 1, 0, 0), fv=(0, S_DRIVE, S_CTRL))[1]), {}, RxStatus.WRONG_VERSION),
        ((0x040, bytes(8)), {"is_error_frame": True}, RxStatus.ERROR_FRAME),
    ]
    c.counters.reset()
    for (arb, data), kw, expected in cases:
        res = c.classify(arb, data, **kw)
        assert res.status is expected and res.message is None and not res.accepted
    k = c.counters
    assert k.accepted == 0 and k.received == len(cases)
    assert (k.wrong_dlc, k.bad_crc, k.unknown_id, k.not_data, k.wrong_version, k.error_frames) == (2, 1, 3, 3, 1, 1)
    assert c.peer_version == {"Drive": PROTOCOL_VERSION - 1}


def test_error_frame_classes_are_decoded() -> None:
    rx = E2EReceiver.for_drive()
    rx.classify(0x040, bytes(8), is_error_frame=True)  # CAN_ERR_BUSOFF
    rx.classify(0x004, bytes([0, 0x20, 0, 0, 0, 0, 0, 0]), is_error_frame=True)  # CAN_ERR_CRTL, TX passive
    rx.classify(0x004, bytes([0, 0x04, 0, 0, 0, 0, 0, 0]), is_error_frame=True)  # CRTL, TX warning only
    rx.classify(0x100, bytes(8), is_error_frame=True)  # CAN_ERR_RESTARTED
    c = rx.counters
    assert (c.error_frames, c.bus_off, c.error_passive, c.bus_restarted) == (4, 1, 1, 1)


def test_protocol_1_and_2_heartbeats_are_a_wrong_version_not_noise() -> None:
    for paired in (False, True):
        rx = _pair()[0] if paired else E2EReceiver.for_drive(session=S_DRIVE)
        v1 = bytearray([0, 0x13, 0, 0, 0, 0, 0, 0])  # counter 3, state RUNNING, CRC-8 in byte 0
        v1[0] = v1_crc8(HB_ID, v1)
        assert rx.classify(HB_ID, bytes(v1)).status is RxStatus.WRONG_VERSION
        assert rx.peer_version == {"Controller": 1}
        v2 = bytearray(encode_controller_heartbeat(ControllerHeartbeat(0, 2, 7, 1, 0, 0)))
        c16 = e2e_crc16(HB_ID, v2)  # the protocol-2 CRC: Profile 5, no freshness value
        v2[0], v2[1] = c16 & 0xFF, c16 >> 8
        assert rx.classify(HB_ID, bytes(v2)).status is RxStatus.WRONG_VERSION
        assert rx.peer_version == {"Controller": 2}
        # on a message without a version field, an old frame is just a bad CRC (or no session)
        v1c = bytearray([0, 0x13, 0, 0, 0, 0, 0, 0])
        v1c[0] = v1_crc8(CMD_ID, v1c)
        assert rx.classify(CMD_ID, bytes(v1c)).status is (RxStatus.BAD_CRC if paired else RxStatus.WRONG_SESSION)


def test_a_frame_sealed_for_another_id_or_pair_fails_the_crc() -> None:
    c = _ctrl()
    assert c.classify(ST_ID, _fb(0)).status is RxStatus.BAD_CRC
    status = _frame_n(CmdId.DRIVE_STATUS, 0, S_DRIVE, S_CTRL)
    for s_tx, s_rx in ((S_DRIVE + 1, S_CTRL), (S_DRIVE, S_CTRL + 1), (S_CTRL, S_DRIVE), (0, 0)):
        assert c.classify(ST_ID, _frame_n(CmdId.DRIVE_STATUS, 0, s_tx, s_rx)).status is RxStatus.BAD_CRC
    assert c.classify(ST_ID, status).status is RxStatus.OK


def test_drive_control_is_bound_to_both_sessions_by_its_crc() -> None:
    d, c = _pair()
    for s_tx, s_rx in ((S_CTRL - 1, S_DRIVE), (S_CTRL, S_DRIVE - 1)):
        assert d.classify(CTL_ID, _frame_n(CmdId.DRIVE_CONTROL, 0, s_tx, s_rx)).status is RxStatus.BAD_CRC
    arb, data = _send(c, CmdId.DRIVE_CONTROL, 42)
    res = d.classify(arb, data)
    assert res.status is RxStatus.OK and res.message == DriveControl(0, 1, 42)
    assert d.classify(arb, data).status is RxStatus.REPEAT


def test_role_receivers_accept_their_direction_only() -> None:
    assert E2EReceiver.for_controller().arbitration_ids == (0x021, 0x024, 0x025, 0x027, 0x028, 0x029)
    assert E2EReceiver.for_drive().arbitration_ids == (0x022, 0x023, 0x026, 0x02C)
    assert E2EReceiver.for_monitor(node_id=2).arbitration_ids == (0x041, 0x042, 0x043, 0x044, 0x045, 0x046, 0x047, 0x048, 0x049,
                                                                  0x04C, 0x04D, 0x04E, 0x04F, 0x050, 0x051, 0x052,
                                                                  0x053, 0x054, 0x055, 0x056, 0x057)
    assert E2EReceiver.for_controller_host().arbitration_ids == (0x02D, 0x02F, 0x032, 0x033)
    assert E2EReceiver.for_host().arbitration_ids == (0x02E, 0x030, 0x031, 0x034, 0x035, 0x036, 0x037)
    with pytest.raises(ConfigError):
        E2EReceiver(cmd_ids=[0])
    with pytest.raises(ConfigError):
        E2EReceiver(cmd_ids=[1], role="Plant")
    with pytest.raises(ConfigError) as exc:
        E2EReceiver(cmd_ids=[1], role="Drive", peer="Host")  # no drive-host link
    assert exc.value.field == "peer"


@pytest.mark.parametrize("bad", [0, -1, 1 << 32, True, 1.5])
def test_a_session_out_of_range_names_the_field(bad: object) -> None:
    rx = E2EReceiver.for_drive()
    with pytest.raises(ConfigError) as exc:
        rx.set_own_session(bad)  # type: ignore[arg-type]
    assert exc.value.field == "session"
    with pytest.raises(ConfigError):
        E2EReceiver.for_monitor().set_own_session(5)


def test_counters_as_dict_totals_and_reset() -> None:
    c = _ctrl()
    c.counters.reset()
    _statuses(c, [0, 2, 2])
    k = c.counters.as_dict()
    assert k["ok"] == 1 and k["counter_skip"] == 1 and k["counter_repeat"] == 1
    assert k["accepted"] == 2 and k["rejected"] == 1 and k["received"] == 3
    assert c.counters.counter_errors == 2
    c.reset()
    assert c.counters == RxCounters() and c.sessions == {"Drive": 0, "Controller": 0, "Host": 0} and c.own_s == 0


def test_reject_implausible_restores_the_counter_state() -> None:
    c = _ctrl()
    _statuses(c, [0])
    assert c.classify(FB_ID, _fb(5)).status is RxStatus.SKIP
    assert c.reject_implausible(FB_ID)
    assert not c.reject_implausible(FB_ID)  # only once: the state before 5 is not undone again
    assert c.classify(FB_ID, _fb(1)).status is RxStatus.OK  # as if 5 never arrived
    k = c.counters
    assert (k.ok - 2, k.counter_skip, k.lost_frames, k.implausible) == (2, 0, 0, 1)
    assert not c.reject_implausible(ST_ID)  # only the frame classified last, and of its ID


# --- replays: any age, across reboots ------------------------------------------------


def _replay_ages_refused(rx: E2EReceiver, tx: E2EReceiver, cmd: int, count: int, ages: list[int]) -> int:
    """`count` genuine frames of `cmd` from tx to rx; after each, the frames `ages` back are
    replayed (none may be accepted, the genuine stream is never disturbed). Returns how many
    replays landed in the window (delta 1..half: only the CRC over n can tell them)."""
    bits = COUNTER_BITS[cmd]
    mask, half = (1 << bits) - 1, (1 << (bits - 1)) - 1
    log: list[bytes] = []
    in_window = 0
    for i in range(count):
        arb, f = _send(tx, cmd, i)
        res = rx.classify(arb, f)
        assert res.status is RxStatus.OK and res.n == i, (i, res)
        log.append(f)
        for age in ages:
            if age <= i:
                old = log[i - age]
                delta = ((old[2] | old[3] << 8) - (f[2] | f[3] << 8)) & mask
                in_window += 1 <= delta <= half
                st_ = rx.classify(arb, old).status
                assert st_ not in ACCEPTED_STATUSES, (i, age, st_)
    return in_window


def test_replays_of_every_age_including_multiples_of_the_counter_range_are_refused() -> None:
    d, c = _pair(7, 9)
    ages = sorted({1, 2, 3, 4, 5, 127, 128, 129, 200, 255, 256, 257, 2047, 2048, 2049, 4091, 4092, 4093, 4094,
                   4095, 4096, 4097, 8188, 8191, 8192, 12288})
    in_window = _replay_ages_refused(d, c, CmdId.WHEEL_VOLTAGE_CMD, 13000, ages)
    # ages 2049..4095 and the multiples of 4096 land in the window: refused by the CRC over n
    assert in_window > 50_000
    k = d.counters
    assert k.bad_crc > 50_000 and k.counter_stale > 0 and k.counter_repeat == 0  # age 4096: same bits, not a repeat


def test_8bit_streams_refuse_replays_129_to_255_and_multiples_of_256() -> None:
    d, c = _pair(3, 4)
    in_window = _replay_ages_refused(c, d, CmdId.DRIVE_STATUS, 1500, [1, 128, 129, 200, 255, 256, 512, 1024])
    assert in_window == (1500 - 129) + (1500 - 200) + (1500 - 255)  # 129..255 back look 1..127 ahead
    assert c.counters.bad_crc >= in_window + 3 * (1500 - 1024)  # + the multiples of 256 (same bits)


def _stream(tx: E2EReceiver, rx: E2EReceiver, cmd: int, count: int, log: list[tuple[int, bytes]]) -> None:
    for i in range(count):
        arb, f = _send(tx, cmd, i)
        assert rx.classify(arb, f).status is RxStatus.OK, (cmd, i)
        log.append((arb, f))


def test_frames_recorded_before_a_reboot_of_either_node_are_refused_after_it() -> None:
    d, c = _pair(10, 20)
    old_cmd: list[tuple[int, bytes]] = []
    old_fb: list[tuple[int, bytes]] = []
    _stream(c, d, CmdId.WHEEL_VOLTAGE_CMD, 5000, old_cmd)
    _stream(d, c, CmdId.ENCODER_FEEDBACK, 5000, old_fb)
    old_sessions = [_session_frame(d, counter=1), _session_frame(c, counter=1)]
    # the drive reboots: a new, greater session; the controller keeps its state
    d = E2EReceiver.for_drive(session=11)
    _handshake(d, c)
    new_cmd: list[tuple[int, bytes]] = []
    new_fb: list[tuple[int, bytes]] = []
    _stream(c, d, CmdId.WHEEL_VOLTAGE_CMD, 100, new_cmd)
    _stream(d, c, CmdId.ENCODER_FEEDBACK, 100, new_fb)
    for arb, f in old_cmd:
        assert d.classify(arb, f).status not in ACCEPTED_STATUSES
    for arb, f in old_fb:
        assert c.classify(arb, f).status not in ACCEPTED_STATUSES
    # the old session frames teach nothing: the known sessions stay
    for rx, frame in ((c, old_sessions[0]), (d, old_sessions[1])):
        res = rx.classify(*frame)
        assert not (res.accepted or res.reply or res.new_session)
    assert d.peer_s == 20 and c.peer_s == 11
    # the controller reboots too: the frames of both earlier sessions are refused
    c = E2EReceiver.for_controller(session=21)
    _handshake(c, d)
    _stream(c, d, CmdId.WHEEL_VOLTAGE_CMD, 10, [])
    for arb, f in old_cmd + new_cmd:
        assert d.classify(arb, f).status not in ACCEPTED_STATUSES
    for arb, f in old_fb + new_fb:
        assert c.classify(arb, f).status not in ACCEPTED_STATUSES
    assert d.counters.accepted > 0 and c.counters.accepted > 0


# --- outages the counter cannot size: resync_to and renew ---------------------------


def test_drive_resyncs_to_cmd_next_never_backwards() -> None:
    d, c = _pair(70, 80)
    _stream(c, d, CmdId.WHEEL_VOLTAGE_CMD, 10, [])
    # 5000 commands lost (more than the 12-bit counter sizes): the next one is refused,
    # whatever its counter bits say, until an accepted ENABLE names the next n
    for _ in range(5000):
        c.take_n(CmdId.WHEEL_VOLTAGE_CMD)
    arb, f = _send(c, CmdId.WHEEL_VOLTAGE_CMD)
    assert d.classify(arb, f).status is RxStatus.BAD_CRC
    ctl_arb, ctl = encode(DriveControl(0, 1, c.next_n(CmdId.WHEEL_VOLTAGE_CMD)), fv=c.fv(c.take_n(CmdId.DRIVE_CONTROL) or 0))
    res = d.classify(ctl_arb, ctl)
    assert res.accepted and isinstance(res.message, DriveControl)
    assert d.resync_to(CMD_ID, res.message.cmd_next)
    assert not d.resync_to(CMD_ID, 3)  # never backwards
    assert not d.resync_to(CMD_ID, res.message.cmd_next)  # nor to where it is
    assert not d.resync_to(0x7FF, 10**6) and not d.resync_to(CMD_ID, 1 << 32)
    res = d.classify(*_send(c, CmdId.WHEEL_VOLTAGE_CMD))
    assert res.status is RxStatus.OK and res.n == 5011
    # an older ENABLE replayed cannot move the stream back either
    assert not d.resync_to(CMD_ID, 11)


def test_resync_to_forgets_the_time_bound_of_the_stream() -> None:
    d, _c = _pair()
    for k in range(10):
        assert d.classify(CMD_ID, _frame_n(CmdId.WHEEL_VOLTAGE_CMD, k, S_CTRL, S_DRIVE), now_ticks=k).accepted
    # 1000 ahead at the next tick: beyond the time bound (e + 3) ...
    assert d.classify(CMD_ID, _frame_n(CmdId.WHEEL_VOLTAGE_CMD, 1009, S_CTRL, S_DRIVE), now_ticks=10).status \
        is not RxStatus.SKIP
    # ... but after a resync to it, the next frame is the first of the stream's time bound
    assert d.resync_to(CMD_ID, 1009)
    res = d.classify(CMD_ID, _frame_n(CmdId.WHEEL_VOLTAGE_CMD, 1009, S_CTRL, S_DRIVE), now_ticks=11)
    assert res.status is RxStatus.OK and res.n == 1009


def test_renew_restarts_every_stream_and_the_drive_sees_a_new_controller_session() -> None:
    d, c = _pair(70, 80)
    _stream(c, d, CmdId.WHEEL_VOLTAGE_CMD, 10, [])
    _stream(d, c, CmdId.ENCODER_FEEDBACK, 10, [])
    old_fb = [_send(d, CmdId.ENCODER_FEEDBACK) for _ in range(5000)]  # lost: the counter cannot size it
    with pytest.raises(ConfigError):
        c.renew(80)  # strictly greater only
    c.renew(81)
    assert c.own_s == 81 and c.peer_s == 70 and c.next_n(CmdId.WHEEL_VOLTAGE_CMD) == 0
    res = d.classify(*_session_frame(c))  # folded with the drive's session
    assert res.accepted and res.new_session and res.reply and res.pair_changed and d.peer_s == 81
    assert d.next_n(CmdId.ENCODER_FEEDBACK) == 0
    res = c.classify(*_session_frame(d, reply=True))
    assert res.status is RxStatus.OK and not res.new_session  # a refresh for the controller
    res = c.classify(*_send(d, CmdId.ENCODER_FEEDBACK))
    assert (res.status, res.n) == (RxStatus.OK, 0)
    for arb, f in old_fb:  # the frames of the old pair, replayed
        assert c.classify(arb, f).status not in ACCEPTED_STATUSES


# --- the bus monitor -----------------------------------------------------------------


def _bus(d: E2EReceiver, c: E2EReceiver, log: list[tuple[int, bytes]], periods: int) -> None:
    for i in range(periods):
        log.append(_send(c, CmdId.WHEEL_VOLTAGE_CMD, i))
        log.append(_send(d, CmdId.ENCODER_FEEDBACK, i))
        if i % 100 == 0:
            log += [_send(d, CmdId.DRIVE_STATUS, i), _send(c, CmdId.CONTROLLER_HEARTBEAT, i)]
            log += [_session_frame(d, counter=i), _session_frame(c, counter=i)]


def test_a_monitor_that_saw_the_handshake_checks_every_frame_across_a_reboot_and_a_renewal() -> None:
    log: list[tuple[int, bytes]] = []
    d = E2EReceiver.for_drive(session=30)
    c = E2EReceiver.for_controller(session=40)
    _handshake(d, c, log=log)
    _bus(d, c, log, 5000)
    d = E2EReceiver.for_drive(session=31)  # the drive reboots
    _handshake(d, c, log=log)
    _bus(d, c, log, 300)
    c.renew(41)  # the controller renews its session
    _handshake(c, d, log=log)
    _bus(d, c, log, 300)
    mon = E2EReceiver.for_monitor()
    results = [mon.classify(arb, f) for arb, f in log]
    assert all(r.accepted for r in results), Counter(r.status.name for r in results)
    assert mon.sessions == {"Drive": 31, "Controller": 41, "Host": 0} and mon.counters.peer_reboots == 2
    # a command the controller sent under the old pair after the drive's hello went out (it
    # had not read it yet) fails its CRC at the monitor; the new drive knows no controller yet
    d3 = E2EReceiver.for_drive(session=32)
    hello = _session_frame(d3)
    late = _send(c, CmdId.WHEEL_VOLTAGE_CMD)
    assert mon.classify(*hello).new_session and mon.classify(*late).status is RxStatus.BAD_CRC
    assert d3.classify(*late).status is RxStatus.WRONG_SESSION
    # a log that starts mid-pair cannot be checked: its session frames fold a session the
    # monitor never saw (BAD_CRC), so it learns none and no data frame can be checked
    # (WRONG_SESSION; a heartbeat whose CRC-8 matches by chance, 1 in 256: WRONG_VERSION)
    mid = E2EReceiver.for_monitor()
    late = [(arb, mid.classify(arb, f).status) for arb, f in log[20:10000]]
    assert not any(s in ACCEPTED_STATUSES for _, s in late) and mid.sessions == {"Drive": 0, "Controller": 0, "Host": 0}
    assert {s for arb, s in late if arb in (DS_ID, CS_ID)} == {RxStatus.BAD_CRC}
    assert {s for arb, s in late if arb in (CMD_ID, FB_ID)} == {RxStatus.WRONG_SESSION}
    assert {s for arb, s in late if arb in (ST_ID, HB_ID)} <= {RxStatus.WRONG_SESSION, RxStatus.WRONG_VERSION}


# --- fuzzing: random bytes, DLC 0-8, all 2048 standard IDs -------------------------------

RECEIVERS: dict[str, Callable[[], E2EReceiver]] = {
    "controller": lambda: _pair()[1],
    "drive": lambda: _pair()[0],
    "monitor": E2EReceiver.for_monitor,
    "cold controller": lambda: E2EReceiver.for_controller(session=S_CTRL),
}

_frame = st.tuples(
    st.integers(0, 0x7FF),
    st.binary(min_size=0, max_size=8),
    st.booleans(),  # extended
    st.sampled_from([False, False, False, True]),  # remote
    st.sampled_from([False, False, False, True]),  # error frame
)


def _check_one(rx: E2EReceiver, arb: int, data: bytes, ext: bool, rtr: bool, err: bool) -> RxResult:
    before = rx.counters.as_dict()
    res = rx.classify(arb, data, is_extended_id=ext, is_remote_frame=rtr, is_error_frame=err)
    after = rx.counters.as_dict()
    assert isinstance(res.status, RxStatus)
    assert after[counter_name(res.status)] == before[counter_name(res.status)] + 1
    assert after["received"] == before["received"] + 1
    assert res.accepted == (res.status in (RxStatus.OK, RxStatus.SKIP))
    if res.accepted:
        assert len(data) == 8 and not (ext or rtr or err) and arb in rx.arbitration_ids
        assert res.message is not None
    return res


@pytest.mark.parametrize("role", sorted(RECEIVERS))
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frame=_frame)
def test_fuzz_every_frame_is_classified_exactly_once(role: str, frame: tuple[int, bytes, bool, bool, bool]) -> None:
    _check_one(RECEIVERS[role](), *frame)


@pytest.mark.parametrize("role", sorted(RECEIVERS))
def test_fuzz_bulk_random_traffic(role: str) -> None:
    """30,000 random frames per receiver (all 2048 IDs, DLC 0-8; 1 in 4 on the receiver's own
    IDs sealed with the freshness value of the pair the receiver knows, at an n near the sender's, a fifth of those
    with a flipped bit; session frames with random sessions), one receiver state across
    all of them: every frame gets one status and one count, and the CRC, session, version
    and counter paths all run."""
    rng = random.Random(f"ddmr-fuzz-{role}")
    rx = RECEIVERS[role]()
    rx.counters.reset()
    ids = rx.arbitration_ids
    n_tx: dict[int, int] = dict.fromkeys(ids, -1)
    n = 30_000
    statuses: Counter[RxStatus] = Counter()
    for _ in range(n):
        err = ext = rtr = False
        if rng.random() < 0.25:
            arb = rng.choice(ids)
            cmd = arb & 0x1F
            data = bytearray(rng.randbytes(8))
            data[3] = PROTOCOL_VERSION if rng.random() < 0.9 else rng.randrange(256)
            sender = "Drive" if cmd in (1, 4, 5, 9) else "Controller"
            other = "Controller" if sender == "Drive" else "Drive"
            if cmd in (5, 6):
                s = rng.choice([rx.sessions[sender], rx.sessions[sender] + 1, rng.randrange(1 << 32)])
                data[4:8] = s.to_bytes(4, "little")
                fv = (0, s, rng.choice([rx.sessions[other], 0]))
            else:
                n_tx[arb] = max(0, n_tx[arb] + rng.choice([1, 1, 1, 1, 1, 2, 0, -1, -3, 5, 3000, -3000]))
                bits = COUNTER_BITS[cmd]
                word = (data[2] | data[3] << 8) & ~((1 << bits) - 1) | (n_tx[arb] & ((1 << bits) - 1))
                data[2], data[3] = word & 0xFF, word >> 8
                fv = (n_tx[arb], rx.sessions[sender], rx.sessions[other])
            crc = e2e_crc_v3(arb, data, *fv)
            data[0], data[1] = crc & 0xFF, crc >> 8
            if rng.random() < 0.2:  # a flipped bit on the wire
                data[rng.randrange(8)] ^= 1 << rng.randrange(8)
        else:
            arb = rng.randrange(0x800)
            data = bytearray(rng.randbytes(rng.randrange(9)))
            ext = rng.random() < 0.05
            rtr = rng.random() < 0.05
            err = rng.random() < 0.01
        res = _check_one(rx, arb, bytes(data), ext, rtr, err)
        statuses[res.status] += 1
        if res.pair_changed:  # every stream of the new pair starts from n 0
            n_tx = dict.fromkeys(ids, -1)
    assert rx.counters.received == n == sum(statuses.values())
    for status, count in statuses.items():
        assert getattr(rx.counters, counter_name(status)) == count
    assert set(statuses) >= {RxStatus.OK, RxStatus.BAD_CRC, RxStatus.WRONG_DLC, RxStatus.UNKNOWN_ID, RxStatus.NOT_DATA,
                             RxStatus.ERROR_FRAME, RxStatus.STALE}
    print(f"{role}: {dict(sorted((s.name, c) for s, c in statuses.items()))}")


@settings(max_examples=3000, deadline=None)
@given(arb=st.integers(0, 0x7FF), data=st.binary(min_size=8, max_size=8))
def test_fuzz_random_8_byte_frames_on_every_id(arb: int, data: bytes) -> None:
    """Full-length random payloads reach the CRC check on the receiver's own IDs."""
    rx = E2EReceiver.for_monitor(node_id=arb >> 5)
    res = rx.classify(arb, data)
    if (arb & 0x1F) in (c.value for c in CmdId):
        assert res.status in (RxStatus.OK, RxStatus.BAD_CRC, RxStatus.WRONG_VERSION, RxStatus.WRONG_SESSION,
                              RxStatus.STALE)
        assert res.accepted == (res.status is RxStatus.OK)
    else:
        assert res.status is RxStatus.UNKNOWN_ID


@settings(max_examples=500, deadline=None)
@given(st.lists(st.integers(0, 12000), min_size=2, max_size=60))
def test_accepted_frames_always_advance_n(ns: list[int]) -> None:
    """Whatever order frames of one pair arrive in, an accepted frame always has the n it was
    sent with, newer (by 1..2047) than the frame accepted before it."""
    c = _ctrl()
    last: int | None = None
    for n in ns:
        res = c.classify(FB_ID, _fb(n))
        if res.accepted:
            assert res.n == n
            if last is not None:
                assert 1 <= n - last <= 2047 and res.lost == n - last - 1
            last = n


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 63), st.integers(0, 63), st.integers(0, 63)), min_size=1, max_size=20))
def test_corrupted_frames_are_never_accepted_up_to_three_bits(flips: list[tuple[int, int, int]]) -> None:
    """CRC-16/CCITT has Hamming distance 4 over the 64-bit frame: 1, 2 and 3 flipped bits
    are always caught (the export counts it exhaustively too)."""
    d, _ = _pair()
    for k, bits in enumerate(flips):
        good = bytearray(_frame_n(CmdId.WHEEL_VOLTAGE_CMD, k, S_CTRL, S_DRIVE, k))
        for b in set(bits):
            good[b // 8] ^= 1 << (b % 8)
        assert d.classify(CMD_ID, bytes(good)).status is RxStatus.BAD_CRC


# --- check 9: the freshness time bound --------------------------------------------------


def test_freshness_window_is_elapsed_plus_slack_up_to_half_the_range() -> None:
    assert FRESHNESS_SLACK_PERIODS == 3
    assert [freshness_window(e, 12) for e in (-5, 0, 1, 100, 2044, 2045, 10**6)] == [3, 3, 4, 103, 2047, 2047, 2047]
    assert freshness_window(200, 8) == 127


def test_time_bound_rejects_a_frame_too_far_ahead_and_passes_any_sizable_outage() -> None:
    c = _ctrl()
    for k in range(3100):  # one frame per tick: the clock and the counter advance together
        assert c.classify(FB_ID, _fb(k), now_ticks=10_000 + k).status is RxStatus.OK
    now, last = 10_000 + 3099, 3099
    # one tick later, a genuine frame 1,096 ahead (a sender cannot be that far ahead): with
    # the time bound its n' is taken as an older n, so its CRC fails
    assert c.classify(FB_ID, _fb(last + 1096), now_ticks=now + 1).status is RxStatus.BAD_CRC
    # an outage of e ticks: e ahead is accepted (exact re-sync), as is e + 3, not e + 4
    for e in (20, 100, 500, 2000):
        assert c.classify(FB_ID, _fb(last + e + 4), now_ticks=now + e).status is RxStatus.BAD_CRC
        res = c.classify(FB_ID, _fb(last + e), now_ticks=now + e)
        assert res.status is RxStatus.SKIP and res.lost == e - 1 and res.n == last + e
        now += e
        last += e
    assert c.classify(FB_ID, _fb(last + 4), now_ticks=now + 1).status is RxStatus.SKIP


def test_time_bound_state_follows_implausible_resync_and_pair_change() -> None:
    _d, c = _pair()
    assert c.classify(FB_ID, _fb(0), now_ticks=0).accepted
    assert c.classify(FB_ID, _fb(3), now_ticks=50).accepted  # elapsed 50: 3 ahead is fine
    assert c.reject_implausible(FB_ID)  # back to (n 0, tick 0)
    assert c.classify(FB_ID, _fb(50), now_ticks=50).status is RxStatus.SKIP  # 50 <= 50 + 3
    assert c.classify(FB_ID, _fb(60), now_ticks=51).status is RxStatus.BAD_CRC  # 10 > 1 + 3
    assert c.resync_to(FB_ID, 2000)  # forgets the tick: the named frame is the next
    assert c.classify(FB_ID, _fb(2000), now_ticks=52).status is RxStatus.OK
    d2 = E2EReceiver.for_drive(session=S_DRIVE + 1)  # the drive reboots: a new pair, n from 0
    _handshake(d2, c)
    res = c.classify(FB_ID, _frame_n(CmdId.ENCODER_FEEDBACK, 0, S_DRIVE + 1, S_CTRL), now_ticks=53)
    assert (res.status, res.n) == (RxStatus.OK, 0)
    # DriveStatus has no time bound (8 bit, 10 Hz): 100 ahead at the same tick is a skip
    st0 = _frame_n(CmdId.DRIVE_STATUS, 0, S_DRIVE + 1, S_CTRL)
    assert c.classify(ST_ID, st0, now_ticks=53).status is RxStatus.OK
    st100 = _frame_n(CmdId.DRIVE_STATUS, 100, S_DRIVE + 1, S_CTRL)
    assert c.classify(ST_ID, st100, now_ticks=53).status is RxStatus.SKIP


def test_residual_a_corrupted_greater_session_that_passes_the_crc_is_learnt() -> None:
    """The residual docs/PROTOCOL.md states: a session frame whose corruption still passes the
    CRC-16 (2^-16) and names a greater session is taken as a peer reboot, and the real peer,
    whose sessions are smaller (a refresh, a renewal, even a reboot), is refused after it."""
    d, c = _pair(1000, 2000)
    bogus = encode(ControllerSession(0, PROTOCOL_VERSION, 0x7FFF_0000), fv=(0, 0x7FFF_0000, 1000))
    res = d.classify(*bogus)
    assert res.accepted and res.new_session and d.peer_s == 0x7FFF_0000
    assert d.classify(*_session_frame(c)).status is RxStatus.STALE
    c.renew(2001)
    assert d.classify(*_session_frame(c)).status is RxStatus.STALE
    assert d.classify(*_session_frame(E2EReceiver.for_controller(session=2002))).status is RxStatus.STALE


def test_residual_a_corrupted_enable_far_ahead_blocks_the_commands_until_the_pair_changes() -> None:
    """The other residual docs/PROTOCOL.md states: resync_to never goes back, so an ENABLE that
    passed the CRC by chance with a cmd_next far ahead leaves the real commands failing their
    CRC; a real ENABLE does not undo it, a pair change does."""
    d, c = _pair(1000, 2000)
    _stream(c, d, CmdId.WHEEL_VOLTAGE_CMD, 10, [])
    assert d.resync_to(CMD_ID, 3_000_000_000)  # what such a corrupted ENABLE names
    assert d.classify(*_send(c, CmdId.WHEEL_VOLTAGE_CMD)).status is RxStatus.BAD_CRC
    assert not d.resync_to(CMD_ID, c.next_n(CmdId.WHEEL_VOLTAGE_CMD))
    c.renew(2001)
    _handshake(c, d)
    assert d.classify(*_send(c, CmdId.WHEEL_VOLTAGE_CMD)).status is RxStatus.OK
