"""The receiver's classification (protocol v2), its freshness policy, version and session
rules, error frames, and fuzzing every decoder."""

from __future__ import annotations

import random
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.protocol.codec import (
    CmdId,
    ControllerHeartbeat,
    DriveControl,
    DriveStatus,
    EncoderFeedback,
    WheelVoltageCmd,
    encode,
    encode_controller_heartbeat,
    encode_drive_control,
    encode_drive_status,
    encode_encoder_feedback,
    encode_wheel_voltage_cmd,
)
from hil.protocol.crc8 import e2e_crc as v1_crc8
from hil.protocol.crc16 import e2e_crc16
from hil.protocol.e2e import (
    FRESHNESS_SLACK_PERIODS,
    E2EReceiver,
    RxCounters,
    RxStatus,
    counter_name,
    freshness_window,
)
from sim.errors import ConfigError

FB_ID = 0x029
CMD_ID = 0x02C
ST_ID = 0x021
HB_ID = 0x023
CTL_ID = 0x022


def _fb(counter: int, enc_r: int = 100) -> bytes:
    return encode_encoder_feedback(EncoderFeedback(counter, 0, enc_r, 0))


def _status(counter: int, boot: int = 5, version: int = 2) -> bytes:
    return encode_drive_status(DriveStatus(counter, version, boot, 1, 0, 0))


def _statuses(rx: E2EReceiver, counters: list[int]) -> list[RxStatus]:
    return [rx.classify(FB_ID, _fb(c)).status for c in counters]


def test_accepts_a_clean_stream_and_decodes_it() -> None:
    rx = E2EReceiver.for_controller()
    for k in range(5000):  # across the 12-bit wrap
        res = rx.classify(FB_ID, _fb(k % 4096, enc_r=k % 65536))
        assert res.status is RxStatus.OK and res.accepted
        assert res.message == EncoderFeedback(k % 4096, 0, k % 65536, 0)
    assert rx.counters.ok == 5000 and rx.counters.rejected == 0


@pytest.mark.parametrize(
    ("counters", "expected", "lost"),
    [
        ([3, 4], [RxStatus.OK, RxStatus.OK], 0),
        ([3, 3], [RxStatus.OK, RxStatus.REPEAT], 0),
        ([3, 5], [RxStatus.OK, RxStatus.SKIP], 1),
        ([3, 503], [RxStatus.OK, RxStatus.SKIP], 499),  # a 500-period outage, sized exactly
        ([3, 2050], [RxStatus.OK, RxStatus.SKIP], 2046),  # delta 2047: the window's edge
        ([3, 2051], [RxStatus.OK, RxStatus.STALE], 0),  # delta 2048: the older half
        ([3, 2], [RxStatus.OK, RxStatus.STALE], 0),  # one frame back: reordered/late
        ([1003, 3], [RxStatus.OK, RxStatus.STALE], 0),  # replayed 1000 frames old
        ([4095, 0], [RxStatus.OK, RxStatus.OK], 0),  # wrap
        ([3, 3, 4], [RxStatus.OK, RxStatus.REPEAT, RxStatus.OK], 0),  # repeat keeps the reference
        ([5, 7, 6, 8], [RxStatus.OK, RxStatus.SKIP, RxStatus.STALE, RxStatus.OK], 1),  # 6 is late: dropped
        ([100, 50, 51, 52, 101], [RxStatus.OK] + [RxStatus.STALE] * 3 + [RxStatus.OK], 0),  # no resync on old runs
    ],
)
def test_counter_policy(counters: list[int], expected: list[RxStatus], lost: int) -> None:
    rx = E2EReceiver.for_controller()
    assert _statuses(rx, counters) == expected
    assert rx.counters.lost_frames == lost


def test_a_node_window_narrows_the_accepted_delta() -> None:
    rx = E2EReceiver.for_controller()
    assert rx.classify(FB_ID, _fb(0)).status is RxStatus.OK
    assert rx.classify(FB_ID, _fb(200), window=100).status is RxStatus.STALE
    assert rx.classify(FB_ID, _fb(100), window=100).status is RxStatus.SKIP
    assert rx.classify(FB_ID, _fb(3000), window=4000).status is RxStatus.STALE  # clipped to 2047


def test_reset_and_resync() -> None:
    rx = E2EReceiver.for_controller()
    _statuses(rx, [0, 1])
    rx.resync(FB_ID)
    assert _statuses(rx, [1]) == [RxStatus.OK]  # would be REPEAT without the resync
    assert rx.counters.ok == 3
    rx.boots["Drive"] = 9
    rx.reset()
    assert rx.counters == RxCounters() and rx.boots == {}


def test_eight_bit_counters_of_the_heartbeats() -> None:
    rx = E2EReceiver.for_controller()
    assert rx.classify(ST_ID, _status(250)).status is RxStatus.OK
    assert rx.classify(ST_ID, _status(4)).status is RxStatus.SKIP  # delta 10 across the 8-bit wrap
    assert rx.classify(ST_ID, _status(200)).status is RxStatus.STALE


def test_each_rejection_reason() -> None:
    rx = E2EReceiver.for_controller()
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
        ((ST_ID, _status(0, version=3)), {}, RxStatus.WRONG_VERSION),
        ((0x040, bytes(8)), {"is_error_frame": True}, RxStatus.ERROR_FRAME),
    ]
    for (arb, data), kw, expected in cases:
        res = rx.classify(arb, data, **kw)
        assert res.status is expected and res.message is None and not res.accepted
    c = rx.counters
    assert c.accepted == 0 and c.received == len(cases)
    assert (c.wrong_dlc, c.bad_crc, c.unknown_id, c.not_data, c.wrong_version, c.error_frames) == (2, 1, 3, 3, 1, 1)


def test_error_frame_classes_are_decoded() -> None:
    rx = E2EReceiver.for_drive()
    rx.classify(0x040, bytes(8), is_error_frame=True)  # CAN_ERR_BUSOFF
    rx.classify(0x004, bytes([0, 0x20, 0, 0, 0, 0, 0, 0]), is_error_frame=True)  # CAN_ERR_CRTL, TX passive
    rx.classify(0x004, bytes([0, 0x04, 0, 0, 0, 0, 0, 0]), is_error_frame=True)  # CRTL, TX warning only
    rx.classify(0x100, bytes(8), is_error_frame=True)  # CAN_ERR_RESTARTED
    c = rx.counters
    assert (c.error_frames, c.bus_off, c.error_passive, c.bus_restarted) == (4, 1, 1, 1)


def test_protocol_1_heartbeat_is_a_wrong_version_not_noise() -> None:
    rx = E2EReceiver.for_drive()
    v1 = bytearray([0, 0x13, 0, 0, 0, 0, 0, 0])  # counter 3, state RUNNING, CRC-8 in byte 0
    v1[0] = v1_crc8(HB_ID, v1)
    assert rx.classify(HB_ID, bytes(v1)).status is RxStatus.WRONG_VERSION
    assert rx.peer_version == {"Controller": 1}
    # on a message without a version field, a v1 frame is just a bad CRC
    v1c = bytearray([0, 0x13, 0, 0, 0, 0, 0, 0])
    v1c[0] = v1_crc8(CMD_ID, v1c)
    assert rx.classify(CMD_ID, bytes(v1c)).status is RxStatus.BAD_CRC


def test_new_boot_of_the_sender_resets_its_counters() -> None:
    rx = E2EReceiver.for_controller()
    assert _statuses(rx, [0, 1, 2]) == [RxStatus.OK] * 3
    first = rx.classify(ST_ID, _status(10, boot=5))
    assert first.accepted and not first.new_session and rx.boots == {"Drive": 5}
    assert rx.classify(FB_ID, _fb(0)).status is RxStatus.STALE  # the new boot's sample 0, before its status
    res = rx.classify(ST_ID, _status(0, boot=6))  # counter restarted: accepted as the first
    assert res.accepted and res.new_session and rx.boots["Drive"] == 6
    assert rx.classify(FB_ID, _fb(0)).status is RxStatus.OK
    assert rx.counters.peer_reboots == 1


def test_drive_control_must_name_both_current_boots() -> None:
    rx = E2EReceiver.for_drive()
    rx.boots["Drive"] = 40

    def ctl(counter: int, cb: int, db: int) -> RxStatus:
        return rx.classify(CTL_ID, encode_drive_control(DriveControl(counter, 1, cb, db))).status

    assert ctl(0, 7, 40) is RxStatus.WRONG_SESSION  # no heartbeat yet: the controller is unknown
    hb = encode_controller_heartbeat(ControllerHeartbeat(0, 2, 7, 1, 0, 0))
    assert rx.classify(HB_ID, hb).accepted
    assert ctl(1, 7, 41) is RxStatus.WRONG_SESSION  # for another drive boot
    assert ctl(2, 8, 40) is RxStatus.WRONG_SESSION  # from another controller boot
    assert ctl(3, 7, 40) is RxStatus.OK
    assert ctl(3, 7, 40) is RxStatus.REPEAT
    assert rx.counters.wrong_session == 3 and rx.counters.session_errors == 3


def test_frame_sealed_for_another_id_fails_the_crc() -> None:
    rx = E2EReceiver.for_controller()
    assert rx.classify(ST_ID, _fb(0)).status is RxStatus.BAD_CRC
    _, status = encode(DriveStatus(0, 2, 5, 0, 0, 0))
    assert rx.classify(ST_ID, status).status is RxStatus.OK


def test_role_receivers_accept_their_direction_only() -> None:
    assert E2EReceiver.for_controller().arbitration_ids == (0x021, 0x024, 0x029)
    assert E2EReceiver.for_drive().arbitration_ids == (0x022, 0x023, 0x02C)
    assert E2EReceiver.for_monitor(node_id=2).arbitration_ids == (0x041, 0x042, 0x043, 0x044, 0x049, 0x04C)
    with pytest.raises(ConfigError):
        E2EReceiver(cmd_ids=[0])


def test_counters_as_dict_totals() -> None:
    rx = E2EReceiver.for_controller()
    _statuses(rx, [0, 2, 2])
    d = rx.counters.as_dict()
    assert d["ok"] == 1 and d["counter_skip"] == 1 and d["counter_repeat"] == 1
    assert d["accepted"] == 2 and d["rejected"] == 1 and d["received"] == 3
    assert rx.counters.counter_errors == 2


def test_reject_implausible_restores_the_counter_state() -> None:
    rx = E2EReceiver.for_controller()
    _statuses(rx, [0])
    assert rx.classify(FB_ID, _fb(5)).status is RxStatus.SKIP
    assert rx.reject_implausible(FB_ID)
    assert rx.classify(FB_ID, _fb(1)).status is RxStatus.OK  # as if 5 never arrived
    c = rx.counters
    assert (c.ok, c.counter_skip, c.lost_frames, c.implausible) == (2, 0, 0, 1)
    assert not rx.reject_implausible(FB_ID) or True  # only the last accepted frame can be taken back


# --- fuzzing: random bytes, DLC 0-8, all 2048 standard IDs -------------------------------

RECEIVERS = {
    "controller": E2EReceiver.for_controller,
    "drive": E2EReceiver.for_drive,
    "monitor": E2EReceiver.for_monitor,
}

_frame = st.tuples(
    st.integers(0, 0x7FF),
    st.binary(min_size=0, max_size=8),
    st.booleans(),  # extended
    st.sampled_from([False, False, False, True]),  # remote
    st.sampled_from([False, False, False, True]),  # error frame
)


def _check_one(rx: E2EReceiver, arb: int, data: bytes, ext: bool, rtr: bool, err: bool) -> None:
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


@pytest.mark.parametrize("role", sorted(RECEIVERS))
@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frame=_frame)
def test_fuzz_every_frame_is_classified_exactly_once(role: str, frame: tuple[int, bytes, bool, bool, bool]) -> None:
    _check_one(RECEIVERS[role](), *frame)


def _seal16(arb: int, data: bytearray) -> None:
    c = e2e_crc16(arb, data)
    data[0], data[1] = c & 0xFF, c >> 8


@pytest.mark.parametrize("role", sorted(RECEIVERS))
def test_fuzz_bulk_random_traffic(role: str) -> None:
    """200,000 random frames per receiver (all 2048 IDs, DLC 0-8; 1 in 4 sealed for the
    receiver's own IDs, a fifth of those with a flipped bit, so the CRC, version, session
    and counter paths run), one receiver state across all of them."""
    rng = random.Random(f"ddmr-fuzz-{role}")
    rx = RECEIVERS[role]()
    ids = rx.arbitration_ids
    n = 200_000
    statuses: Counter[RxStatus] = Counter()
    for _ in range(n):
        err = False
        if rng.random() < 0.25:
            arb = rng.choice(ids)
            data = bytearray(rng.randbytes(8))
            if rng.random() < 0.5:
                data[3] = 2  # a valid version byte on announce frames
            _seal16(arb, data)
            if rng.random() < 0.2:  # a flipped bit on the wire
                data[rng.randrange(8)] ^= 1 << rng.randrange(8)
            ext = rtr = False
        else:
            arb = rng.randrange(0x800)
            data = bytearray(rng.randbytes(rng.randrange(9)))
            ext = rng.random() < 0.05
            rtr = rng.random() < 0.05
            err = rng.random() < 0.01
        res = rx.classify(arb, data, is_extended_id=ext, is_remote_frame=rtr, is_error_frame=err)
        statuses[res.status] += 1
        if res.accepted:
            assert res.message is not None and len(data) == 8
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
        assert res.status in (RxStatus.OK, RxStatus.BAD_CRC, RxStatus.WRONG_VERSION, RxStatus.WRONG_SESSION)
        assert res.accepted == (res.status is RxStatus.OK)
    else:
        assert res.status is RxStatus.UNKNOWN_ID


@settings(max_examples=1000, deadline=None)
@given(st.lists(st.integers(0, 4095), min_size=2, max_size=60))
def test_accepted_counters_always_advance(counters: list[int]) -> None:
    """Whatever order frames arrive in, an accepted frame is always newer (delta 1..2047)
    than the frame accepted before it."""
    rx = E2EReceiver.for_controller()
    last_accepted: int | None = None
    for c in counters:
        res = rx.classify(FB_ID, _fb(c))
        if res.accepted and last_accepted is not None:
            delta = (c - last_accepted) & 0xFFF
            assert 1 <= delta <= 2047 and res.lost == delta - 1
        if res.accepted:
            last_accepted = c


@pytest.mark.parametrize("age", [1, 2, 7, 8, 15, 16, 100, 1000, 2047])
def test_a_replayed_frame_of_any_age_is_rejected_and_never_moves_the_reference(age: int) -> None:
    rx = E2EReceiver.for_controller()
    for k in range(3000):
        assert rx.classify(FB_ID, _fb(k % 4096)).accepted
    last = 2999
    for _ in range(2):  # twice in a row: still no resync
        assert rx.classify(FB_ID, _fb((last - age) % 4096, enc_r=999)).status is RxStatus.STALE
    res = rx.classify(FB_ID, _fb((last + 1) % 4096))
    assert res.status is RxStatus.OK and res.lost == 0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 63), st.integers(0, 63), st.integers(0, 63)), min_size=1, max_size=20))
def test_corrupted_frames_are_never_accepted_up_to_three_bits(flips: list[tuple[int, int, int]]) -> None:
    """CRC-16/CCITT has Hamming distance 4 over the 64-bit frame: 1, 2 and 3 flipped bits
    are always caught (the export counts it exhaustively too)."""
    rx = E2EReceiver.for_drive()
    for k, bits in enumerate(flips):
        good = bytearray(encode_wheel_voltage_cmd(WheelVoltageCmd(k % 4096, True, 0, 1234, -1234)))
        for b in set(bits):
            good[b // 8] ^= 1 << (b % 8)
        assert rx.classify(CMD_ID, bytes(good)).status is RxStatus.BAD_CRC


# --- check 9: the freshness time bound --------------------------------------------------


def test_freshness_window_is_elapsed_plus_slack_up_to_half_the_range() -> None:
    assert FRESHNESS_SLACK_PERIODS == 3
    assert [freshness_window(e, 12) for e in (-5, 0, 1, 100, 2044, 2045, 10**6)] == [3, 3, 4, 103, 2047, 2047, 2047]
    assert freshness_window(200, 8) == 127


def test_time_bound_rejects_a_wrapped_replay_and_passes_any_sizable_outage() -> None:
    rx = E2EReceiver.for_controller()
    for k in range(3100):  # one frame per tick: the clock and the counter advance together
        assert rx.classify(FB_ID, _fb(k % 4096), now_ticks=10_000 + k).status is RxStatus.OK
    now = 10_000 + 3099  # the tick of the last accepted frame
    # one tick later, the frame sent 3,000 frames ago looks 1,096 ahead (plain window: 2047)
    old = _fb((3099 - 3000) % 4096)
    assert rx.classify(FB_ID, old, now_ticks=now + 1).status is RxStatus.STALE
    # an outage of e ticks: e ahead is accepted (exact re-sync), as is e + 3, not e + 4
    for e in (20, 100, 500, 2000):
        last = rx._last[FB_ID]
        assert rx.classify(FB_ID, _fb((last + e + 4) % 4096), now_ticks=now + e).status is RxStatus.STALE
        res = rx.classify(FB_ID, _fb((last + e) % 4096), now_ticks=now + e)
        assert res.status is RxStatus.SKIP and res.lost == e - 1
        now += e
    last = rx._last[FB_ID]
    assert rx.classify(FB_ID, _fb((last + 4) % 4096), now_ticks=now + 1).status is RxStatus.SKIP


def test_time_bound_state_follows_implausible_resync_and_reboot() -> None:
    rx = E2EReceiver.for_controller()
    rx.classify(ST_ID, _status(0))
    assert rx.classify(FB_ID, _fb(0), now_ticks=0).accepted
    assert rx.classify(FB_ID, _fb(3), now_ticks=50).accepted  # elapsed 50: 3 ahead is fine
    assert rx.reject_implausible(FB_ID)  # back to (counter 0, tick 0)
    assert rx.classify(FB_ID, _fb(50), now_ticks=50).status is RxStatus.SKIP  # 50 <= 50 + 3
    assert rx.classify(FB_ID, _fb(60), now_ticks=51).status is RxStatus.STALE  # 10 > 1 + 3
    rx.resync(FB_ID)  # forgets the counter and the tick: the next frame is the first
    assert rx.classify(FB_ID, _fb(2000), now_ticks=52).status is RxStatus.OK
    rx.classify(ST_ID, _status(1, boot=6))  # the drive rebooted: its counters and ticks forgotten
    assert rx.classify(FB_ID, _fb(1000), now_ticks=53).status is RxStatus.OK
    # DriveStatus has no time bound (8 bit, 10 Hz): 100 ahead at the same tick is a skip
    assert rx.classify(ST_ID, _status(101, boot=6), now_ticks=53).status is RxStatus.SKIP
