"""rosnode.limits: diff_drive_controller's speed limiter and cmd_vel timeout (no ROS needed)."""

from __future__ import annotations

import math

import pytest

from common.errors import ConfigError
from rosnode.limits import ChannelLimits, CommandLimiter, CommandLimits, SpeedLimiter

DT = 0.02


def test_no_flags_no_limits() -> None:
    lim = SpeedLimiter(ChannelLimits(max_velocity=0.1, max_acceleration=0.1, max_jerk=0.1), "x")
    assert lim.limit(5.0, 0.0, 0.0, DT) == 5.0


def test_velocity_clamp_with_min_defaulting_to_minus_max() -> None:
    lim = SpeedLimiter(ChannelLimits(has_velocity_limits=True, max_velocity=0.5), "x")
    assert lim.limit(2.0, 0.0, 0.0, DT) == 0.5
    assert lim.limit(-2.0, 0.0, 0.0, DT) == -0.5
    asym = SpeedLimiter(ChannelLimits(has_velocity_limits=True, max_velocity=0.5, min_velocity=-0.1), "x")
    assert asym.limit(-2.0, 0.0, 0.0, DT) == -0.1


def test_acceleration_limits_the_step_from_the_last_command() -> None:
    lim = SpeedLimiter(ChannelLimits(has_acceleration_limits=True, max_acceleration=1.0, min_acceleration=-2.0), "x")
    assert lim.limit(1.0, 0.0, 0.0, DT) == pytest.approx(0.02)
    assert lim.limit(0.0, 1.0, 1.0, DT) == pytest.approx(1.0 - 0.04)


def test_jerk_limits_the_change_of_the_step() -> None:
    # diff_drive_controller: da = clamp((v - v0) - (v0 - v1), 2 dt^2 jmin, 2 dt^2 jmax)
    lim = SpeedLimiter(ChannelLimits(has_jerk_limits=True, max_jerk=10.0), "x")
    got = lim.limit(1.0, 0.0, 0.0, DT)
    assert got == pytest.approx(2 * DT * DT * 10.0)
    got2 = lim.limit(1.0, got, 0.0, DT)
    assert got2 == pytest.approx(got + got + 2 * DT * DT * 10.0)


def test_limits_apply_jerk_then_acceleration_then_velocity() -> None:
    lim = SpeedLimiter(ChannelLimits(has_velocity_limits=True, max_velocity=0.3, has_acceleration_limits=True,
                                     max_acceleration=1.0, has_jerk_limits=True, max_jerk=100.0), "x")
    v0 = v1 = 0.0
    out = []
    for _ in range(100):
        v = lim.limit(1.0, v0, v1, DT)
        assert abs(v - v0) <= 1.0 * DT + 1e-12  # acceleration bound holds whatever the jerk allows
        assert v <= 0.3
        v1, v0 = v0, v
        out.append(v)
    assert out[-1] == pytest.approx(0.3)


@pytest.mark.parametrize(("lim", "field"), [
    (ChannelLimits(has_velocity_limits=True), "x.max_velocity"),
    (ChannelLimits(has_acceleration_limits=True), "x.max_acceleration"),
    (ChannelLimits(has_jerk_limits=True), "x.max_jerk"),
    (ChannelLimits(has_velocity_limits=True, max_velocity=1.0, min_velocity=2.0), "x.min_velocity"),
    (ChannelLimits(has_acceleration_limits=True, max_acceleration=-1.0), "x.max_acceleration"),
])
def test_a_flag_without_a_usable_max_is_refused(lim: ChannelLimits, field: str) -> None:
    with pytest.raises(ConfigError) as ei:
        SpeedLimiter(lim, "x")
    assert ei.value.field == field


def _limiter(timeout_s: float = 0.5) -> CommandLimiter:
    return CommandLimiter(CommandLimits(
        linear=ChannelLimits(has_velocity_limits=True, max_velocity=1.0, has_acceleration_limits=True,
                             max_acceleration=0.5),
        angular=ChannelLimits(has_acceleration_limits=True, max_acceleration=2.0),
        cmd_vel_timeout_s=timeout_s))


def test_timeout_brings_the_robot_to_a_controlled_stop() -> None:
    lim = _limiter()
    lim.command(0.4, 1.0, stamp_s=0.0)
    vs = [lim.step(k * DT, DT) for k in range(1, 26)]  # fresh up to t = 0.5: ramps at the acceleration limit
    t = 25 * DT
    assert vs[-1][0] == pytest.approx(min(0.4, 0.5 * 0.5), abs=1e-9)
    assert lim.timeouts == 0
    stop = []
    while lim.active(t):
        t += DT
        stop.append(lim.step(t, DT))
    assert lim.timeouts == 1
    # decelerates within the limit (no jump to zero) and ends exactly at rest
    v_prev = vs[-1][0]
    for v, _ in stop:
        assert v_prev - v <= 0.5 * DT + 1e-12
        v_prev = v
    assert stop[-1] == (0.0, 0.0)
    assert len(stop) >= round(0.25 / (0.5 * DT)) - 1


def test_a_fresh_command_keeps_it_going_and_reset_forgets() -> None:
    lim = _limiter(timeout_s=0.1)
    for k in range(1, 50):
        lim.command(0.2, 0.0, stamp_s=k * DT)
        lim.step(k * DT, DT)
    assert lim.v0_mps == pytest.approx(0.2)
    assert lim.timeouts == 0 and lim.active(49 * DT)
    lim.reset()
    assert (lim.v0_mps, lim.v1_mps, lim.v_in_mps) == (0.0, 0.0, 0.0)
    assert not lim.active(49 * DT)


def test_timeout_validated() -> None:
    with pytest.raises(ConfigError) as ei:
        CommandLimiter(CommandLimits(cmd_vel_timeout_s=0.0))
    assert ei.value.field == "cmd_vel_timeout"
    assert math.isnan(ChannelLimits().max_velocity)
