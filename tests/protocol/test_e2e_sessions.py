"""Session-frame regressions found by the fault matrix (protocol.e2e)."""

from __future__ import annotations

from protocol import codec
from protocol.e2e import E2EReceiver, RxStatus


def _session_frame(node: E2EReceiver, *, reply: bool = False) -> tuple[int, bytes]:
    msg, fv = node.session_message(0, reply=reply)
    return codec.encode(msg, fv=fv)


def _paired(drive_s: int, controller: E2EReceiver) -> E2EReceiver:
    drive = E2EReceiver.for_drive(session=drive_s)
    assert controller.classify(*_session_frame(drive)).reply  # its hello
    assert drive.classify(*_session_frame(controller, reply=True)).pair_changed  # learnt
    assert controller.classify(*_session_frame(drive, reply=True)).pair_changed  # learnt
    assert controller.peer_s == drive_s and drive.peer_s == controller.own_s
    return drive


def test_an_old_session_folded_with_ours_is_not_learnt_after_the_peers_hello() -> None:
    """Between a rebooted drive's hello (the old session dropped) and its answer, a replayed
    frame the old drive folded with the controller's session passes the CRC; it must not be
    learnt (replay case, seed 5: two drive reboots counted for one)."""
    ctrl = E2EReceiver.for_controller(session=200)
    d1 = _paired(100, ctrl)
    recorded = _session_frame(d1)  # folded with 200
    assert ctrl.classify(*recorded).status is RxStatus.OK  # a refresh while d1 lives
    d2 = E2EReceiver.for_drive(session=300)
    res = ctrl.classify(*_session_frame(d2))
    assert res.new_session and ctrl.peer_s == 0 and ctrl.peer_floor == 300
    assert ctrl.classify(*recorded).status is RxStatus.STALE and ctrl.peer_s == 0
    assert d2.classify(*_session_frame(ctrl, reply=True)).pair_changed
    res = ctrl.classify(*_session_frame(d2, reply=True))
    assert res.pair_changed and not res.new_session and ctrl.peer_s == 300
    assert ctrl.counters.peer_reboots == 1


def test_without_the_floor_check_the_old_session_would_pass_the_crc() -> None:
    """The test above can fail: the recorded frame does pass the CRC folded with 200."""
    ctrl = E2EReceiver.for_controller(session=200)
    d1 = _paired(100, ctrl)
    recorded = _session_frame(d1)
    fresh = E2EReceiver.for_controller(session=200)  # knows no drive, no floor
    res = fresh.classify(*recorded)
    assert res.status is RxStatus.OK and fresh.peer_s == 100


def test_a_pair_longer_than_2_to_the_32_frames_goes_on() -> None:
    """n is 32 bits on the CRC: past 2^32 frames of one message the sender takes it mod 2^32
    (as the C's uint32 does) and the receiver, which counts on, still accepts the stream."""
    ctrl = E2EReceiver.for_controller(session=200)
    drive = _paired(100, ctrl)
    ident = codec.frame_id(1, codec.CmdId.WHEEL_VOLTAGE_CMD)
    drive._last[ident] = 0xFFFF_FFFF - 3  # as after 2^32 - 3 commands of this pair
    ctrl.tx_n[codec.CmdId.WHEEL_VOLTAGE_CMD] = 0xFFFF_FFFF - 2
    for k in range(6):
        n = ctrl.take_n(codec.CmdId.WHEEL_VOLTAGE_CMD)
        assert n is not None
        frame = codec.encode_wheel_voltage_cmd(codec.WheelVoltageCmd(n & 0xFFF, True, 0, k, 0), fv=ctrl.fv(n))
        res = drive.classify(ident, frame)
        assert res.status is RxStatus.OK and res.n == n, (k, res)


def test_a_hello_crossing_the_answer_at_a_cold_start_is_no_error() -> None:
    """Both nodes boot at once: the drive answers the controller's hello, then its periodic
    frame (still a hello: it has not learnt the controller yet) crosses the controller's
    answer. The controller, which has learnt the drive by then, takes that hello as nothing
    new: no counter error on a clean start (counted stale, it failed a vcan run's checks)."""
    ctrl = E2EReceiver.for_controller(session=200)
    drive = E2EReceiver.for_drive(session=100)
    assert drive.classify(*_session_frame(ctrl)).reply  # the controller's hello
    answer = _session_frame(drive, reply=True)  # folded with 200
    late_hello = _session_frame(drive)  # periodic, before the drive learnt 200: folded with 0
    assert ctrl.classify(*answer).pair_changed and ctrl.peer_s == 100
    res = ctrl.classify(*late_hello)
    assert res.status is RxStatus.OK and not res.reply and ctrl.peer_s == 100
    assert ctrl.counters.counter_errors == 0 and ctrl.counters.rejected == 0
