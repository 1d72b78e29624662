"""rosnode.messages: stamps, quaternions and the axle-midpoint odometry (message classes with ROS)."""

from __future__ import annotations

import math

import pytest
from rospeer import ROS_SKIP

from hil.host_node import RobotState
from rosnode.messages import axle_pose, quaternion_yaw, stamp_parts, stamp_seconds, yaw_quaternion


def _state(**kw: object) -> RobotState:
    """A hil.host_node.RobotState (what the real host hands the node), zero where not given."""
    base: dict[str, object] = dict(outer_index=1, t_s=0.01, x_m=0.0, y_m=0.0, theta_rad=0.0, v_mps=0.0, w_radps=0.0,
                                   wheel_pos_r_rad=0.0, wheel_pos_l_rad=0.0, omega_r_radps=0.0, omega_l_radps=0.0,
                                   f0hat_v_mps2=0.0, f0hat_w_radps2=0.0, saturated=False, mode="idle",
                                   extrapolated=False, ref_missing=0, controller="running", drive="running",
                                   drive_fault=False)
    return RobotState(**{**base, **kw})  # type: ignore[arg-type]


def test_stamps_round_trip() -> None:
    assert stamp_parts(1.5) == (1, 500_000_000)
    assert stamp_parts(0.01) == (0, 10_000_000)
    assert stamp_parts(-1.0) == (0, 0)
    assert stamp_seconds(*stamp_parts(123.456789)) == pytest.approx(123.456789, abs=1e-9)


@pytest.mark.parametrize("th", [0.0, 0.3, -2.0, math.pi / 2, 3.0])
def test_yaw_round_trips(th: float) -> None:
    assert quaternion_yaw(*yaw_quaternion(th)) == pytest.approx(th)


def test_axle_pose_undoes_the_load_offset() -> None:
    d, al, th = 0.05, 0.4, 0.7
    st = _state(x_m=1.0 + d * math.cos(th + al), y_m=2.0 + d * math.sin(th + al), theta_rad=th)
    assert axle_pose(st, d, al) == pytest.approx((1.0, 2.0, th))


@pytest.mark.ros
@ROS_SKIP
def test_messages_carry_the_state() -> None:
    from rosnode import messages

    st = _state(outer_index=7, t_s=0.07, x_m=1.0, y_m=2.0, theta_rad=0.5, v_mps=0.3, w_radps=-0.1,
                wheel_pos_l_rad=1.5, wheel_pos_r_rad=2.5, omega_l_radps=3.0, omega_r_radps=4.0)
    od = messages.odometry(st, 12.25, frame_id="odom", child_frame_id="base_link", d_m=0.0, alpha_rad=0.0)
    assert (od.header.stamp.sec, od.header.stamp.nanosec) == (12, 250_000_000)
    assert (od.pose.pose.position.x, od.pose.pose.position.y) == (1.0, 2.0)
    assert od.twist.twist.linear.x == 0.3 and od.twist.twist.angular.z == -0.1
    js = messages.joint_state(st, 1.0, left="l", right="r")
    assert list(js.name) == ["l", "r"] and list(js.position) == [1.5, 2.5] and list(js.velocity) == [3.0, 4.0]
    arr = messages.diagnostics(1.0, [("a", messages.WARN, "text", {"k": 1})], "hw")
    assert arr.status[0].level == bytes([1]) and arr.status[0].values[0].value == "1"
    assert messages.clock(2.5).clock.sec == 2
