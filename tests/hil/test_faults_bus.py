"""FaultyBus on real python-can virtual buses: each fault does what it says, counts it,
and the same seed injects the same faults."""

from __future__ import annotations

import errno
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest

from common.errors import ConfigError
from hil.faults.bus import Decision, DirectionFaults, FaultyBus, corrupt_data
from hil.faults.tracking import TrackingReceiver
from protocol.codec import (
    PROTOCOL_VERSION,
    ControllerHeartbeat,
    EncoderFeedback,
    decode_encoder_feedback,
    encode_controller_heartbeat,
    encode_encoder_feedback,
)
from protocol.e2e import E2EReceiver

FB_ID = 0x029
S_DRIVE, S_CONTROLLER = 5, 7  # the session pair the frames are sealed for


def _fb(k: int) -> can.Message:
    data = encode_encoder_feedback(EncoderFeedback(k % 4096, 0, 1000 + k, 2000 + k), fv=(k, S_DRIVE, S_CONTROLLER))
    return can.Message(arbitration_id=FB_ID, data=data, is_extended_id=False)


def _ctrl_rx() -> E2EReceiver:
    rx = E2EReceiver.for_controller(session=S_CONTROLLER)
    rx.sessions["Drive"] = S_DRIVE  # as learnt in the handshake
    return rx


def _tracking(cmd_ids: list[int], **kw: Any) -> TrackingReceiver:
    """A controller-side TrackingReceiver that knows the pair."""
    rx = TrackingReceiver(node_id=1, cmd_ids=cmd_ids, role="Controller", **kw)
    rx.sessions.update(Drive=S_DRIVE, Controller=S_CONTROLLER)
    return rx


@pytest.fixture
def pair(virtual_channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    a = can.Bus(interface="virtual", channel=virtual_channel)
    b = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def _drain(bus: can.BusABC, timeout: float = 0.05) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout=timeout)) is not None:
        out.append(m)
    return out


def _send_all(bus: FaultyBus, n: int) -> None:
    for k in range(n):
        bus.send(_fb(k))


def test_clean_wrapper_is_transparent(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, owns_inner=False) as fa:
        _send_all(fa, 20)
        got = _drain(b)
    assert [bytes(m.data) for m in got] == [bytes(_fb(k).data) for k in range(20)]
    assert fa.tx_counts.frames == fa.tx_counts.delivered == 20


def _dropped_indices(seed: int, channel: str) -> list[int]:
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    try:
        with FaultyBus(a, tx=DirectionFaults(drop_p=0.3), seed=seed, owns_inner=False) as fa:
            _send_all(fa, 200)
            got = {decode_encoder_feedback(m.data).enc_r for m in _drain(b)}
            assert fa.tx_counts.dropped == 200 - len(got)
        return [k for k in range(200) if 1000 + k not in got]
    finally:
        a.shutdown()
        b.shutdown()


def test_drop_is_seeded_and_reproducible(virtual_channel: str) -> None:
    first = _dropped_indices(1, virtual_channel)
    assert first == _dropped_indices(1, virtual_channel + "x")
    assert first != _dropped_indices(2, virtual_channel + "y")
    assert 30 <= len(first) <= 90  # 0.3 of 200, well inside binomial bounds


def _fb_decisions(virtual_channel: str, others_every: int) -> list[Decision]:
    """Fault decisions of 300 feedback frames with a heartbeat sent after every
    `others_every`-th one (0: none): what a 10 Hz frame does among inner-rate ones."""
    a = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        f = DirectionFaults(drop_p=0.1, duplicate_p=0.2, corrupt_p=0.1, corrupt_bits=(1, 2), jitter_s=0.0)
        with FaultyBus(a, tx=f, seed=4, owns_inner=False) as fa:
            for k in range(300):
                fa.send(_fb(k))
                if others_every and k % others_every == 0:
                    fa.send(can.Message(arbitration_id=0x02C, data=bytes([k % 256]) * 8, is_extended_id=False))
            assert len(fa.decisions[("tx", FB_ID)]) == 300
            return list(fa.decisions[("tx", FB_ID)])
    finally:
        a.shutdown()


def test_each_id_has_its_own_random_stream(virtual_channel: str) -> None:
    """The n-th frame of an ID gets the same faults whatever other IDs went between (a slow
    host sends more 10 Hz frames per lockstep step): one stream per direction and ID."""
    alone = _fb_decisions(virtual_channel, 0)
    assert alone == _fb_decisions(virtual_channel + "a", 3) == _fb_decisions(virtual_channel + "b", 1)
    assert any(d.dropped for d in alone) and any(d.duplicated for d in alone) and any(d.corrupt_mask for d in alone)


def test_burst_drops_a_run_of_frames(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(burst_at_frame=5, burst_frames=7), owns_inner=False) as fa:
        _send_all(fa, 20)
        got = [decode_encoder_feedback(m.data).enc_r for m in _drain(b)]
    assert got == [1000 + k for k in range(20) if not 5 <= k < 12]
    assert fa.tx_counts.burst_dropped == 7


def test_burst_by_time_is_silence(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(burst_at_frame=0, burst_s=0.05), owns_inner=False) as fa:
        t_end = time.perf_counter() + 0.08
        k = 0
        while time.perf_counter() < t_end:
            fa.send(_fb(k))
            k += 1
            time.sleep(0.002)
        c = fa.tx_counts
        assert c.burst_start_s is not None and c.burst_end_s is not None
        assert c.burst_end_s - c.burst_start_s >= 0.05
        assert c.burst_dropped + len(_drain(b)) == k
        assert c.burst_dropped > 0


@pytest.mark.parametrize("bits", [1, 2, 3])
def test_corrupt_data_flips_exactly_n_bits(bits: int) -> None:
    import random

    rng = random.Random(bits)
    for _ in range(200):
        d = rng.randbytes(8)
        x = corrupt_data(d, rng, bits)
        assert bin(int.from_bytes(d, "little") ^ int.from_bytes(x, "little")).count("1") == bits
    assert corrupt_data(b"", rng, 1) == b""
    assert corrupt_data(d, rng, 0) != d


def test_corrupted_copy_then_good_frame_and_receiver_rejects_it(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(corrupt_p=1.0, corrupt_bits=(1, 2)), owns_inner=False) as fa:
        _send_all(fa, 50)
        got = _drain(b)
    assert len(got) == 100 and fa.tx_counts.corrupted == 50
    rx = _tracking([0x09, 0x01], suspects=fa.suspects)
    for m in got:
        rx.classify(m.arbitration_id, m.data)
    assert rx.counters.bad_crc == 50 and rx.counters.ok == 50 and rx.applied_bad == 0
    assert len(fa.suspects) == 50


def test_tracking_counts_a_suspect_that_was_accepted() -> None:
    """The accounting can fail: a 'suspect' that passes every check is counted."""
    good = _fb(0)
    rx = _tracking([0x09], suspects={(FB_ID, bytes(good.data))})
    assert rx.classify(FB_ID, good.data).accepted
    assert rx.applied_bad == 1


def test_duplicate_is_rejected_as_a_repeat(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(duplicate_p=1.0), owns_inner=False) as fa:
        _send_all(fa, 10)
        got = _drain(b)
    assert len(got) == 20 and fa.tx_counts.duplicated == 10
    rx = _ctrl_rx()
    for m in got:
        rx.classify(m.arbitration_id, m.data)
    assert rx.counters.ok == 10 and rx.counters.counter_repeat == 10


def test_reorder_delivers_stale_frame_after_the_next(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(reorder_p=1.0), owns_inner=False) as fa:
        _send_all(fa, 4)
        got = [decode_encoder_feedback(m.data).sample_count for m in _drain(b)]
    assert got == [1, 0, 3, 2]  # each held frame follows the next one
    assert fa.tx_counts.reordered == 2 and len(fa.suspects) == 2
    rx = _tracking([0x09], suspects=fa.suspects)
    for k in got:
        rx.classify(FB_ID, _fb(k).data)
    # 1 skip (n 0 lost as far as it knows), 0 stale (delta 4095: older), 3 skip, 2 stale (older)
    assert rx.counters.counter_stale == 2 and rx.counters.counter_skip == 2 and rx.applied_bad == 0


def test_delay_holds_frames_back_in_order(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(delay_s=0.03, jitter_s=0.01), owns_inner=False) as fa:
        _send_all(fa, 5)
        assert b.recv(timeout=0.0) is None  # nothing yet
        fa.recv(timeout=0.06)  # the wrapper releases delayed frames from inside its own calls
        got = [decode_encoder_feedback(m.data).sample_count for m in _drain(b)]
    assert got == [0, 1, 2, 3, 4] and fa.tx_counts.delayed == 5


def test_rx_side_faults_apply_to_received_frames(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(b, rx=DirectionFaults(drop_p=1.0, only_ids=frozenset({FB_ID})), owns_inner=False) as fb:
        a.send(_fb(0))
        a.send(can.Message(arbitration_id=0x021, data=bytes(8), is_extended_id=False))
        got = []
        while (m := fb.recv(timeout=0.05)) is not None:
            got.append(m.arbitration_id)
    assert got == [0x021] and fb.rx_counts.dropped == 1 and fb.rx_counts.frames == 1


def test_send_failure_raises_enobufs(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(send_fail_p=1.0), owns_inner=False) as fa:
        with pytest.raises(can.CanOperationError) as ei:
            fa.send(_fb(0))
        assert ei.value.error_code == errno.ENOBUFS
        assert fa.tx_counts.send_failures == 1 and b.recv(timeout=0.02) is None


def test_babble_is_foreign_and_filters_drop_it(virtual_channel: str) -> None:
    a = can.Bus(interface="virtual", channel=virtual_channel)
    plain = can.Bus(interface="virtual", channel=virtual_channel)
    filtered = can.Bus(interface="virtual", channel=virtual_channel,
                       can_filters=[{"can_id": FB_ID, "can_mask": 0x7FF, "extended": False}])
    try:
        with FaultyBus(a, tx=DirectionFaults(babble_hz=2000.0), owns_inner=False) as fa:
            t_end = time.perf_counter() + 0.05
            while time.perf_counter() < t_end:
                fa.recv(timeout=0.005)
            fa.send(_fb(0))
            n = fa.tx_counts.babbled
            seen = _drain(plain, 0.02)
            assert n >= 50 and len(seen) == n + 1
            assert all(m.is_extended_id or (m.arbitration_id >> 5) != 1 for m in seen if m.arbitration_id != FB_ID)
            assert [m.arbitration_id for m in _drain(filtered, 0.02)] == [FB_ID]
    finally:
        for bus in (a, plain, filtered):
            bus.shutdown()


def test_sever_cuts_the_node_off(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, owns_inner=False) as fa:
        fa.sever()
        fa.send(_fb(0))
        b.send(_fb(1))
        assert fa.recv(timeout=0.02) is None and b.recv(timeout=0.02) is None
        assert fa.tx_counts.severed == 1 and fa.rx_counts.severed == 1
        fa.heal()
        fa.send(_fb(2))
        assert b.recv(timeout=0.05) is not None


@pytest.mark.parametrize("field,value", [
    ("drop_p", 1.5), ("drop_p", float("nan")), ("delay_s", -1.0), ("jitter_s", float("inf")),
    ("corrupt_bits", (5,)), ("corrupt_bits", ()), ("burst_frames", -1), ("babble_hz", "fast"),
    ("replay_8bit_ids", frozenset({-1})),
])
def test_bad_recipes_name_the_field(field: str, value: object, pair: tuple[can.BusABC, can.BusABC]) -> None:
    with pytest.raises(ConfigError) as ei:
        FaultyBus(pair[0], tx=DirectionFaults(**{field: value}), owns_inner=False)  # type: ignore[arg-type]
    assert ei.value.field == f"faults.tx.{field}"
    with pytest.raises(ConfigError):
        FaultyBus(pair[0], rx=DirectionFaults(send_fail_p=0.1), owns_inner=False)


def test_replay_resends_older_frames_of_the_same_id_within_the_age(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(replay_p=0.5, replay_age_max=10), seed=3, owns_inner=False) as fa:
        _send_all(fa, 100)
        got = [decode_encoder_feedback(m.data).sample_count for m in _drain(b)]
    c = fa.tx_counts
    assert len(got) == 100 + c.replayed and c.replayed > 20 and 1 <= c.replay_age_max_seen <= 10
    newest = -1
    for k in got:
        if k > newest:
            newest = k
        else:  # a replay: an older frame, at most 10 behind the newest sent
            assert 1 <= newest - k <= 10
    rx = _ctrl_rx()
    for k in got:
        rx.classify(FB_ID, _fb(k).data)
    assert rx.counters.ok == 100 and rx.counters.counter_stale == c.replayed  # every replay rejected


def test_tracking_counts_replayed_copies_not_the_genuine_frames(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A receiver that reads its queue only after the bus re-sent copies (all 100 sends done
    first) still takes every genuine frame as genuine; a replayed copy that gets accepted
    (here: after the stream was forgotten) is counted."""
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(replay_p=0.5, replay_age_max=10), seed=3, owns_inner=False) as fa:
        _send_all(fa, 100)
        got = _drain(b)
    log = fa.replay_log
    assert not fa.suspects and sum(map(sum, log.values())) == fa.tx_counts.replayed
    assert all(not sends[0] for sends in log.values())  # the genuine frame leaves first
    rx = _tracking([0x09], suspects=fa.suspects, replay_log=log)
    for m in got:
        rx.classify(m.arbitration_id, m.data)
    # the bytes alone would call each genuine frame with a replayed copy applied_bad
    assert rx.counters.ok == 100 and rx.applied_bad == 0 and rx.suspects_seen == fa.tx_counts.replayed
    ident, data = next(k for k, sends in log.items() if len(sends) == 2)
    rx2 = _tracking([0x09], suspects=set(), replay_log=log)
    assert rx2.classify(ident, data).accepted and rx2.applied_bad == 0  # 1st arrival: the genuine one
    rx2.forget(ident)
    assert rx2.classify(ident, data).accepted and rx2.applied_bad == 1  # 2nd: the replayed copy


def test_duplicates_are_logged_so_each_copy_is_told_from_its_frame(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A duplicate is byte-identical to its frame: the send log says which arrival is the
    copy, so a receiver counts every copy it classified (suspects_seen) and none of the
    genuine frames, and an accepted copy (here: after the stream was forgotten) is counted applied."""
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(duplicate_p=0.3), seed=2, owns_inner=False) as fa:
        _send_all(fa, 100)
        got = _drain(b)
    c, log = fa.tx_counts, fa.replay_log
    assert len(got) == 100 + c.duplicated and c.duplicated > 10
    assert sum(map(sum, log.values())) == c.duplicated and all(s == [False, True] for s in log.values() if len(s) > 1)
    rx = _tracking([0x09], suspects=fa.suspects, replay_log=log)
    for m in got:
        rx.classify(m.arbitration_id, m.data)
    assert rx.counters.ok == 100 and rx.counters.counter_repeat == rx.suspects_seen == c.duplicated
    assert rx.applied_bad == rx.applied_twice == 0
    ident, data = next(k for k, sends in log.items() if len(sends) == 2)
    rx2 = _tracking([0x09], suspects=set(), replay_log=log)
    assert rx2.classify(ident, data).accepted and rx2.applied_bad == 0  # 1st arrival: the frame
    rx2.forget(ident)
    assert rx2.classify(ident, data).accepted and rx2.applied_bad == 1  # 2nd: its copy


def test_tracking_tells_a_genuine_repeat_of_bytes_from_a_replay() -> None:
    """An 8-bit counter wraps: a genuine frame 256 sends later can repeat the bytes of a
    replayed one. By the send log its arrival is genuine, the replayed copy's is not."""
    key = (0x023, bytes(range(8)))
    log = {key: [False, True, False]}  # genuine, its replayed copy, the genuine repeat
    rx = TrackingReceiver(node_id=1, cmd_ids=[0x03], suspects=set(), replay_log=log)
    assert [rx.is_suspect(*key) for _ in range(3)] == [False, True, False]


HB_ID = 0x023  # ControllerHeartbeat of node 1: an 8-bit counter


def _replayed_heartbeats(pair: tuple[can.BusABC, can.BusABC], f: DirectionFaults) -> tuple[E2EReceiver, Any]:
    a, b = pair
    rx = E2EReceiver.for_drive(session=S_DRIVE)
    rx.sessions["Controller"] = S_CONTROLLER
    with FaultyBus(a, tx=f, seed=5, owns_inner=False) as fa:
        for k in range(800):
            data = encode_controller_heartbeat(
                ControllerHeartbeat(k % 256, PROTOCOL_VERSION, 7, 1, 0, 0), fv=(k, S_CONTROLLER, S_DRIVE)
            )
            fa.send(can.Message(arbitration_id=HB_ID, data=data, is_extended_id=False))
            for m in _drain(b, timeout=0.0):
                rx.classify(m.arbitration_id, m.data)
        c = fa.tx_counts
        assert c.replayed > 150 and c.replay_age_max_seen > 600
    for m in _drain(b):  # the last copies
        rx.classify(m.arbitration_id, m.data)
    return rx, c


def test_replays_of_8bit_counter_ids_in_protocol_2s_residual_band_are_rejected(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    """Protocol 2's residual for its 8-bit counters (the 10 Hz frames): a replay 129-255
    frames (mod 256) old looked 1-127 ahead and was accepted. Protocol 3's CRC covers the
    full count n: every replay up to 700 frames old is rejected, those ages included
    (`replay_band_p` draws them on purpose; `replay_8bit_ids` can still leave them out)."""
    rx, c = _replayed_heartbeats(pair, DirectionFaults(replay_p=0.3, replay_age_max=700, replay_band_p=0.5))
    assert c.replayed_former_band > 50
    assert rx.counters.ok == 800 and rx.counters.counter_skip == 0
    d = rx.counters
    # rejected, mostly stale or bad CRC (1 in 256 of the bad-CRC ones happens to match the
    # protocol-1 CRC-8 of a heartbeat: wrong version, docs/PROTOCOL.md)
    assert d.rejected == c.replayed and d.bad_crc > 0 and d.counter_stale > 0
    rx, c = _replayed_heartbeats(pair, DirectionFaults(replay_p=0.3, replay_age_max=700, replay_8bit_ids=frozenset({HB_ID})))
    assert c.replayed_8bit == c.replayed and c.replayed_former_band == 0
    assert rx.counters.ok == 800 and rx.counters.rejected == c.replayed


def test_replay_history_outlives_a_reboot_mark(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """Frames sent before `mark_reboot` and replayed after it are counted across the reboot."""
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(replay_p=1.0, replay_age_max=100), seed=1, owns_inner=False) as fa:
        _send_all(fa, 10)
        assert fa.tx_counts.replayed_across_reboot == 0
        fa.mark_reboot()
        fa.send(_fb(10))
        _drain(b, timeout=0.0)
    assert fa.tx_counts.replayed_across_reboot == 1


def test_bus_off_fails_sends_delivers_error_frames_and_recovers(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    with FaultyBus(a, tx=DirectionFaults(bus_off_at_frame=3, bus_off_s=0.05), owns_inner=False) as fa:
        _send_all(fa, 3)
        with pytest.raises(can.CanOperationError) as exc:
            fa.send(_fb(3))
        assert exc.value.error_code == errno.ENETDOWN
        b.send(_fb(50))  # nothing reaches a node that is off the bus
        err = fa.recv(timeout=0.01)
        assert err is not None and err.is_error_frame and err.arbitration_id == 0x040  # CAN_ERR_BUSOFF
        time.sleep(0.06)
        back = fa.recv(timeout=0.01)
        assert back is not None and back.is_error_frame and back.arbitration_id == 0x100  # CAN_ERR_RESTARTED
        fa.send(_fb(4))
        got = _drain(b)
    c = fa.tx_counts
    assert len(got) == 4 and c.bus_off_send_errors == 1 and c.bus_off_dropped == 1 and c.error_frames == 2
