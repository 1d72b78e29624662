"""ROS messages in and out: the arithmetic pure, the message classes imported lazily.

Odometry is of base_link = the axle midpoint P_o (REP 105's base frame of a differential
drive: the point it turns about), computed from the controller's COM-point odometry by
S(q)'s offset (P_o = COM - d (cos(theta + alpha), sin(theta + alpha))); its twist is the
body's (v, w), which are P_o's forward speed and the yaw rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from rosnode.hostapi import RobotStateLike

NS_PER_S = 1_000_000_000


def stamp_parts(t_s: float) -> tuple[int, int]:
    """(sec, nanosec) of a time in seconds >= 0 (builtin_interfaces/Time)."""
    ns = max(0, round(t_s * NS_PER_S))
    return ns // NS_PER_S, ns % NS_PER_S


def stamp_seconds(sec: int, nanosec: int) -> float:
    return sec + nanosec / NS_PER_S


def yaw_quaternion(theta_rad: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by theta about z."""
    return 0.0, 0.0, math.sin(0.5 * theta_rad), math.cos(0.5 * theta_rad)


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def axle_pose(state: RobotStateLike, d_m: float, alpha_rad: float) -> tuple[float, float, float]:
    """(x, y, theta) of the axle midpoint from the controller's COM-point pose."""
    th = state.theta_rad
    return state.x_m - d_m * math.cos(th + alpha_rad), state.y_m - d_m * math.sin(th + alpha_rad), th


def _set_stamp(header: Any, t_s: float) -> None:
    header.stamp.sec, header.stamp.nanosec = stamp_parts(t_s)


def odometry(state: RobotStateLike, t_s: float, *, frame_id: str, child_frame_id: str, d_m: float,
             alpha_rad: float) -> Any:
    from nav_msgs.msg import Odometry

    m = Odometry()
    _set_stamp(m.header, t_s)
    m.header.frame_id = frame_id
    m.child_frame_id = child_frame_id
    x, y, th = axle_pose(state, d_m, alpha_rad)
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    q = m.pose.pose.orientation
    q.x, q.y, q.z, q.w = yaw_quaternion(th)
    m.twist.twist.linear.x = float(state.v_mps)
    m.twist.twist.angular.z = float(state.w_radps)
    return m


def joint_state(state: RobotStateLike, t_s: float, *, left: str, right: str) -> Any:
    from sensor_msgs.msg import JointState

    m = JointState()
    _set_stamp(m.header, t_s)
    m.name = [left, right]
    m.position = [float(state.wheel_pos_l_rad), float(state.wheel_pos_r_rad)]
    m.velocity = [float(state.omega_l_radps), float(state.omega_r_radps)]
    return m


def clock(t_s: float) -> Any:
    from rosgraph_msgs.msg import Clock

    m = Clock()
    m.clock.sec, m.clock.nanosec = stamp_parts(t_s)
    return m


# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR, STALE = 0, 1, 2, 3


def diagnostics(t_s: float, statuses: list[tuple[str, int, str, Mapping[str, object]]], hardware_id: str) -> Any:
    """A DiagnosticArray of (name, level, message, key/values) entries."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    arr = DiagnosticArray()
    _set_stamp(arr.header, t_s)
    for name, level, text, values in statuses:
        st = DiagnosticStatus()
        st.level = bytes([level])
        st.name = name
        st.message = text
        st.hardware_id = hardware_id
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        arr.status.append(st)
    return arr


def path_points(msg: Any) -> tuple[list[tuple[float, float]], str, list[str]]:
    """(waypoints (x, y), header.frame_id, each pose's frame_id) of a nav_msgs/Path."""
    pts = [(float(p.pose.position.x), float(p.pose.position.y)) for p in msg.poses]
    return pts, str(msg.header.frame_id), [str(p.header.frame_id) for p in msg.poses]


def twist_xz(twist: Any) -> tuple[float, float]:
    """(linear.x, angular.z) of a Twist: what a differential drive can do."""
    return float(twist.linear.x), float(twist.angular.z)
