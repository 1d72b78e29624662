"""The controller's reference source over CAN (firmware_model.refstream): samples filed by
stamp, late parts refused, missing samples extrapolated, the stream timeout's controlled
stop, velocity mode's ramp and timeout, and the state frames' words."""

from __future__ import annotations

import itertools
import math

import pytest

from firmware.fixed_controller import fixed_config
from firmware_model.boundary import angle_to_bam, to_q32
from firmware_model.refstream import (
    REF_EARLY_MAX,
    REF_TIMEOUT_TICKS,
    VEL_TIMEOUT_TICKS,
    RefMode,
    RefStream,
    bam16_from_bam32,
    milli_sat16,
    mm_from_q20,
    refstream_config,
)
from protocol.codec import RefMode as WireRefMode
from protocol.codec import RefPart
from sim.scenario import load_scenario

CFG = refstream_config(fixed_config(load_scenario("paper-a")))


def _send(rs: RefStream, j: int, words: tuple[int, int, int, int, int], j_next: int, parts: range = range(5)) -> None:
    for p in parts:
        assert rs.on_part(p, j & 31, words[p], j_next)


def _words(j: int) -> tuple[int, int, int, int, int]:
    return (1000 * j, -7 * j, (123_456_789 * j) & 0xFFFFFFFF, 5 << 20, -(3 << 19))


def test_the_wire_modes_and_parts_are_the_models() -> None:
    assert {m.name: int(m) for m in RefMode} == {m.name: int(m) for m in WireRefMode}
    assert [p.name for p in RefPart] == ["X_R", "Y_R", "TH_R", "V_R", "W_R"]


def test_a_complete_sample_is_taken_as_sent_and_idle_holds_the_start_pose() -> None:
    rs = RefStream(CFG)
    rs.reset(111, 222, 333)
    assert rs.next(0) == (111, 222, 333, 0, 0) and rs.mode == RefMode.IDLE and not rs.extrapolated
    for j in range(1, 6):
        _send(rs, j, _words(j), j)
    for j in range(1, 6):
        w = _words(j)
        assert rs.next(j) == (w[0], w[1], w[2] & 0xFFFFFFFF, w[3], w[4])
        assert rs.mode == RefMode.TRAJECTORY and not rs.extrapolated
    assert rs.missing == rs.late == 0


def test_parts_outside_the_window_are_late_and_bad_parts_are_refused() -> None:
    rs = RefStream(CFG)
    assert not rs.on_part(5, 0, 0, 10) and rs.bad_part == 1
    assert not rs.on_part(0, 9, 0, 10) and rs.late == 1  # tick 9 < j_next 10
    assert rs.on_part(0, (10 + REF_EARLY_MAX) & 31, 0, 10)  # the earliest tick still taken ahead
    assert not rs.on_part(0, (10 + REF_EARLY_MAX + 1) & 31, 0, 10) and rs.late == 2  # wraps to the past
    # an incomplete sample is not taken
    _send(rs, 12, _words(12), 10, parts=range(4))
    assert not rs.has_sample(12)


def test_a_missing_sample_is_extrapolated_then_the_stream_times_out_into_a_controlled_stop() -> None:
    rs = RefStream(CFG)
    v_q24 = 1 << 23  # 0.5 m/s straight ahead along x (heading 0; paper-a's d, alpha)
    _send(rs, 0, (0, 0, 0, v_q24, 0), 0)
    assert rs.next(0)[3] == v_q24
    xs = []
    for j in range(1, REF_TIMEOUT_TICKS + 1):
        x, _y, _th, _v, _w = rs.next(j)
        assert rs.extrapolated and rs.missing == j
        xs.append(x)
    assert rs.mode == RefMode.STOPPING
    # each period moves on by v T: 0.5 m/s x 10 ms = 5 mm = 5243 LSB of Q11.20 (d sin alpha term: w = 0)
    steps = [b - a for a, b in zip([0, *xs], xs, strict=False)]
    assert all(abs(s - 0.005 * 2**20) <= 2 for s in steps), steps
    # the ramp: 1 m/s^2 x 10 ms per outer tick, down to rest, then IDLE holding the pose
    vs = []
    while rs.mode == RefMode.STOPPING:
        vs.append(rs.next(REF_TIMEOUT_TICKS + 1 + len(vs))[3])
    assert vs[0] == v_q24 - CFG.dv_q24 and vs[-1] == 0 and len(vs) == math.ceil(v_q24 / CFG.dv_q24)
    assert all(a > b for a, b in itertools.pairwise(vs))
    held = rs.next(1000)
    assert rs.mode == RefMode.IDLE and rs.next(1001) == held


def test_a_late_sample_after_a_gap_resumes_the_trajectory() -> None:
    rs = RefStream(CFG)
    _send(rs, 0, _words(0), 0)
    rs.next(0)
    rs.next(1)  # missing
    _send(rs, 2, _words(2), 2)
    w = _words(2)
    assert rs.next(2) == (w[0], w[1], w[2], w[3], w[4]) and rs.mode == RefMode.TRAJECTORY and rs.missing == 1


def test_velocity_mode_ramps_to_the_setpoint_integrates_the_pose_and_times_out() -> None:
    rs = RefStream(CFG)
    rs.reset(0, 0, angle_to_bam(math.pi / 2))  # facing +y
    rs.on_velocity(300, 0)  # 0.3 m/s
    assert rs.mode == RefMode.VELOCITY and rs.v_set == to_q32(0.3, 24)
    rs.next(0)
    assert rs.v_r == CFG.dv_q24 and rs.y_r == 0  # the pose moves at the speed before the ramp step
    for j in range(1, 31):
        rs.next(j)
    assert rs.v_r == to_q32(0.3, 24)  # 0.3 m/s after 30 ticks at 1 m/s^2 (0.01 m/s a tick)
    x, y = rs.x_r, rs.y_r
    # 0.01 + 0.02 + ... + 0.30 m/s for 10 ms each (ticks 1-30): 4.65 cm along +y (w = 0: d, alpha do not enter)
    assert abs(y - round(0.0465 * 2**20)) <= 30 and abs(x) <= 30
    rs.on_velocity(300, 0)  # refreshed at tick 31: the timeout counts from here
    for j in range(31, 31 + VEL_TIMEOUT_TICKS):
        rs.next(j)
    assert rs.mode == RefMode.VELOCITY
    rs.next(31 + VEL_TIMEOUT_TICKS)
    assert rs.mode == RefMode.STOPPING
    rs.on_velocity(-200, 1500)  # a new setpoint takes over from stopping
    assert rs.mode == RefMode.VELOCITY and rs.w_set == to_q32(1.5, 24) and rs.v_set == to_q32(-0.2, 24)


def test_a_velocity_ramp_is_limited_per_tick() -> None:
    rs = RefStream(CFG)
    rs.on_velocity(1000, 8000)
    rs.next(0)
    assert rs.v_r == CFG.dv_q24 and rs.w_r == CFG.dw_q24  # 1 m/s^2 and 2 rad/s^2 over 10 ms
    assert CFG.dv_q24 == round(0.01 * 2**24) and CFG.dw_q24 == round(0.02 * 2**24)


@pytest.mark.parametrize(("q", "mm"), [(0, 0), (1 << 20, 1000), (-(1 << 20), -1000), ((1 << 31) - 1, 524287),
                                       (-(1 << 31), -524288), (524, 0), (525, 1)])
def test_state_words_round_and_saturate(q: int, mm: int) -> None:
    assert mm_from_q20(q) == mm


def test_state_heading_and_milli_words() -> None:
    assert bam16_from_bam32(0) == 0 and bam16_from_bam32(0xFFFF8000) == 0 and bam16_from_bam32(1 << 31) == 0x8000
    assert milli_sat16(1 << 20, 20) == 1000 and milli_sat16(1 << 30, 20) == 32767 and milli_sat16(-(1 << 30), 20) == -32768


def test_a_zero_setpoint_is_a_stop_and_idle_stays_idle() -> None:
    rs = RefStream(CFG)
    rs.on_velocity(0, 0)
    assert rs.mode == RefMode.IDLE
    rs.on_velocity(100, 0)
    rs.next(0)
    rs.next(1)
    rs.on_velocity(0, 0)
    assert rs.mode == RefMode.STOPPING
    j = 2
    while rs.mode == RefMode.STOPPING:
        rs.next(j)
        j += 1
    assert rs.mode == RefMode.IDLE and rs.v_r == 0 and j < 10


def test_a_setpoint_drops_the_queued_samples() -> None:
    rs = RefStream(CFG)
    for j in range(4):
        _send(rs, j, _words(j), 0)
    rs.next(0)
    assert rs.mode == RefMode.TRAJECTORY and rs.has_sample(1)
    rs.on_velocity(0, 0)
    assert rs.mode == RefMode.STOPPING and not rs.has_sample(1)
    rs.next(1)
    assert rs.mode in (RefMode.STOPPING, RefMode.IDLE) and not rs.extrapolated
