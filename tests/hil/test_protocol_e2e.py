"""The receiver's classification, its counter policy, and fuzzing every decoder (issue 6)."""

from __future__ import annotations

import random
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.protocol.codec import (
    CmdId,
    DriveStatus,
    EncoderFeedback,
    WheelVoltageCmd,
    encode,
    encode_encoder_feedback,
    encode_wheel_voltage_cmd,
)
from hil.protocol.crc8 import e2e_crc
from hil.protocol.e2e import E2EReceiver, RxCounters, RxStatus, counter_name
from sim.errors import ConfigError

FB_ID = 0x029
CMD_ID = 0x02C


def _fb(counter: int, enc_r: int = 100) -> bytes:
    return encode_encoder_feedback(EncoderFeedback(counter, 0, enc_r, 0))


def _statuses(rx: E2EReceiver, counters: list[int]) -> list[RxStatus]:
    return [rx.classify(FB_ID, _fb(c)).status for c in counters]


def test_accepts_a_clean_stream_and_decodes_it() -> None:
    rx = E2EReceiver.for_controller()
    for k in range(40):
        res = rx.classify(FB_ID, _fb(k % 16, enc_r=k))
        assert res.status is RxStatus.OK and res.accepted
        assert res.message == EncoderFeedback(k % 16, 0, k, 0)
    assert rx.counters.ok == 40 and rx.counters.rejected == 0


@pytest.mark.parametrize(
    ("counters", "expected", "lost"),
    [
        ([3, 4], [RxStatus.OK, RxStatus.OK], 0),
        ([3, 3], [RxStatus.OK, RxStatus.REPEAT], 0),
        ([3, 5], [RxStatus.OK, RxStatus.SKIP], 1),
        ([3, 10], [RxStatus.OK, RxStatus.SKIP], 6),  # delta 7 = max_counter_delta
        ([3, 11], [RxStatus.OK, RxStatus.JUMP], 0),  # delta 8
        ([3, 2], [RxStatus.OK, RxStatus.JUMP], 0),  # one frame back: reordered/late
        ([15, 0], [RxStatus.OK, RxStatus.OK], 0),  # wrap
        ([3, 3, 4], [RxStatus.OK, RxStatus.REPEAT, RxStatus.OK], 0),  # repeat keeps the reference
        ([5, 7, 6, 8], [RxStatus.OK, RxStatus.SKIP, RxStatus.JUMP, RxStatus.OK], 1),  # 6 is late: dropped
        ([0, 9, 0], [RxStatus.OK, RxStatus.JUMP, RxStatus.REPEAT], 0),  # a lone jump keeps the reference
        ([0, 9, 10, 11], [RxStatus.OK, RxStatus.JUMP, RxStatus.OK, RxStatus.OK], 0),  # sender restarted
        ([0, 9, 12], [RxStatus.OK, RxStatus.JUMP, RxStatus.JUMP], 0),  # no two in a row: no resync
    ],
)
def test_counter_policy(counters: list[int], expected: list[RxStatus], lost: int) -> None:
    rx = E2EReceiver.for_controller()
    assert _statuses(rx, counters) == expected
    assert rx.counters.lost_frames == lost


def test_max_counter_delta_is_configurable_and_validated() -> None:
    rx = E2EReceiver.for_controller(max_counter_delta=1)
    assert _statuses(rx, [0, 2]) == [RxStatus.OK, RxStatus.JUMP]
    for bad in (0, 16, True):
        with pytest.raises(ConfigError):
            E2EReceiver.for_controller(max_counter_delta=bad)


def test_reset_and_resync() -> None:
    rx = E2EReceiver.for_controller()
    _statuses(rx, [0, 1])
    rx.resync()
    assert _statuses(rx, [1]) == [RxStatus.OK]  # would be REPEAT without the resync
    assert rx.counters.ok == 3
    rx.reset()
    assert rx.counters == RxCounters()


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
        ((FB_ID, good), {"is_error_frame": True}, RxStatus.NOT_DATA),
        ((FB_ID, good), {"is_fd": True}, RxStatus.NOT_DATA),
        ((FB_ID, None), {}, RxStatus.NOT_DATA),
    ]
    for (arb, data), kw, expected in cases:
        res = rx.classify(arb, data, **kw)
        assert res.status is expected and res.message is None and not res.accepted
    assert rx.counters.accepted == 0 and rx.counters.received == len(cases)
    assert (rx.counters.wrong_dlc, rx.counters.bad_crc, rx.counters.unknown_id, rx.counters.not_data) == (2, 1, 3, 4)


def test_frame_sealed_for_another_id_fails_the_crc() -> None:
    # EncoderFeedback and DriveStatus are both accepted by the controller; a feedback payload
    # on the status ID (a corrupted ID field) must not pass as a status frame.
    rx = E2EReceiver.for_controller()
    assert rx.classify(0x021, _fb(0)).status is RxStatus.BAD_CRC
    _, status = encode(DriveStatus(0, 2, 0, 0, 0, 0, 0, 0))
    assert rx.classify(0x021, status).status is RxStatus.OK


def test_role_receivers_accept_their_direction_only() -> None:
    assert E2EReceiver.for_controller().arbitration_ids == (0x021, 0x029)
    assert E2EReceiver.for_drive().arbitration_ids == (0x022, 0x023, 0x02C)
    assert E2EReceiver.for_monitor(node_id=2).arbitration_ids == (0x041, 0x042, 0x043, 0x049, 0x04C)
    with pytest.raises(ConfigError):
        E2EReceiver(cmd_ids=[0])


def test_counters_as_dict_totals() -> None:
    rx = E2EReceiver.for_controller()
    _statuses(rx, [0, 2, 2])
    d = rx.counters.as_dict()
    assert d["ok"] == 1 and d["counter_skip"] == 1 and d["counter_repeat"] == 1
    assert d["accepted"] == 2 and d["rejected"] == 1 and d["received"] == 3
    assert rx.counters.counter_errors == 2


# --- fuzzing (issue 6): random bytes, DLC 0-8, all 2048 standard IDs ---------------------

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
        assert res.message is not None and res.message.counter == data[1] & 0xF


@pytest.mark.parametrize("role", sorted(RECEIVERS))
@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frame=_frame)
def test_fuzz_every_frame_is_classified_exactly_once(role: str, frame: tuple[int, bytes, bool, bool, bool]) -> None:
    _check_one(RECEIVERS[role](), *frame)


@pytest.mark.parametrize("role", sorted(RECEIVERS))
def test_fuzz_bulk_random_traffic(role: str) -> None:
    """200,000 random frames per receiver (all 2048 IDs, DLC 0-8; 1 in 4 sealed for the
    receiver's own IDs, a fifth of those with a flipped bit, so the CRC and counter paths run), one receiver state across all of them."""
    rng = random.Random(f"ddmr-fuzz-{role}")
    rx = RECEIVERS[role]()
    ids = rx.arbitration_ids
    n = 200_000
    statuses = Counter()
    for _ in range(n):
        if rng.random() < 0.25:
            arb = rng.choice(ids)
            data = bytearray(rng.randbytes(8))
            data[0] = e2e_crc(arb, data)
            if rng.random() < 0.2:  # a flipped bit on the wire
                data[rng.randrange(8)] ^= 1 << rng.randrange(8)
            ext = rtr = False
        else:
            arb = rng.randrange(0x800)
            data = bytearray(rng.randbytes(rng.randrange(9)))
            ext = rng.random() < 0.05
            rtr = rng.random() < 0.05
        res = rx.classify(arb, data, is_extended_id=ext, is_remote_frame=rtr)
        statuses[res.status] += 1
        if res.accepted:
            assert res.message is not None and len(data) == 8
    assert rx.counters.received == n == sum(statuses.values())
    for status, count in statuses.items():
        assert getattr(rx.counters, counter_name(status)) == count
    assert set(statuses) >= {RxStatus.OK, RxStatus.BAD_CRC, RxStatus.WRONG_DLC, RxStatus.UNKNOWN_ID, RxStatus.NOT_DATA}
    print(f"{role}: {dict(sorted((s.name, c) for s, c in statuses.items()))}")


@settings(max_examples=3000, deadline=None)
@given(arb=st.integers(0, 0x7FF), data=st.binary(min_size=8, max_size=8))
def test_fuzz_random_8_byte_frames_on_every_id(arb: int, data: bytes) -> None:
    """Full-length random payloads reach the CRC check on the receiver's own IDs."""
    rx = E2EReceiver.for_monitor(node_id=arb >> 5)
    res = rx.classify(arb, data)
    if (arb & 0x1F) in (c.value for c in CmdId):
        assert res.status in (RxStatus.OK, RxStatus.BAD_CRC)
        assert res.accepted == (res.status is RxStatus.OK)
    else:
        assert res.status is RxStatus.UNKNOWN_ID


@settings(max_examples=1000, deadline=None)
@given(st.lists(st.integers(0, 15), min_size=2, max_size=60))
def test_accepted_counters_always_advance(counters: list[int]) -> None:
    """Whatever order frames arrive in, a frame is never accepted with the counter of the
    frame accepted before it, and a SKIP is always within the window."""
    rx = E2EReceiver.for_controller()
    last_accepted: int | None = None
    for c in counters:
        res = rx.classify(FB_ID, _fb(c))
        if res.accepted and last_accepted is not None:
            delta = (c - last_accepted) & 0xF
            assert delta != 0
            if res.status is RxStatus.SKIP:
                assert 2 <= delta <= rx.max_counter_delta and res.lost == delta - 1
        if res.accepted:
            last_accepted = c


@pytest.mark.parametrize("stale", range(16))
@pytest.mark.parametrize("length", [1, 5, 16, 23])
def test_a_lone_stale_frame_never_moves_the_reference(length: int, stale: int) -> None:
    """Inject one frame with any counter into a clean stream: if it is rejected (repeat or
    out of the window) the clean stream goes on as OK right after it, nothing lost."""
    rx = E2EReceiver.for_controller()
    for k in range(length):
        assert rx.classify(FB_ID, _fb(k % 16)).status is RxStatus.OK
    injected = rx.classify(FB_ID, _fb(stale, enc_r=999)).status
    delta = (stale - (length - 1)) & 0xF
    if delta == 0 or delta > rx.max_counter_delta:
        assert injected in (RxStatus.REPEAT, RxStatus.JUMP)
        res = rx.classify(FB_ID, _fb(length % 16))
        assert res.status is RxStatus.OK and res.lost == 0
    else:
        assert injected in (RxStatus.OK, RxStatus.SKIP)  # indistinguishable from a newer frame


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 7), st.integers(0, 7)), min_size=1, max_size=20))
def test_corrupted_frames_are_never_accepted_single_or_double_bit(flips: list[tuple[int, int]]) -> None:
    rx = E2EReceiver.for_drive()
    for k, (byte, bit) in enumerate(flips):
        good = bytearray(encode_wheel_voltage_cmd(WheelVoltageCmd(k % 16, True, 0, 1234, -1234)))
        good[byte] ^= 1 << bit
        good[(byte + 3) % 8] ^= 1 << ((bit + 5) % 8)
        assert rx.classify(CMD_ID, bytes(good)).status is RxStatus.BAD_CRC
