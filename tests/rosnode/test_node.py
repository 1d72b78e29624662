"""rosnode.node with real rclpy against the real robot loop on this machine
(hil.host_loop.HostLoop: the plant emulator and the fixed-point controller on python-can's
virtual bus, the reference from a connected hil.host_node.HostNode, which the node drives).
A peer node publishes Path and cmd_vel and listens to odom, joint_states, diagnostics and
/clock.

What the node sent is checked exactly from its own state (counters, the limiter's last
outputs, the host's sent counts); what the robot did is checked with tolerances against
physics (the controller's lag, the wire's 1 mm / count quantisation) and, for the path,
against the in-process run of the same route (hil.runner.run_inprocess). The test thread
only reads the loop's HostNode (`loop.host.state`, its counters): the node's thread is the
only one that calls it.
"""

from __future__ import annotations

import ctypes
import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from rospeer import ROS_SKIP, NodeThread, Peer

from hil.host_loop import HostLoop
from hil.runner import run_inprocess
from rosnode.messages import quaternion_yaw
from rosnode.path_timing import PathParams, RobotPose, time_path
from sim.scenario import InitialState, load_scenario

pytestmark = [pytest.mark.ros, ROS_SKIP]

SC = load_scenario("paper-a")
D, AL = SC.load.d_m, SC.load.alpha_rad
OUTER_DT = SC.rates.outer_dt_s
V_QUANTUM = SC.robot.r_m * math.pi / SC.drive.encoder_cpr / OUTER_DT  # one count on one wheel in one tick
REST_V = 3 * V_QUANTUM  # at rest: the wheel counts still flicker by a count now and then


@pytest.fixture
def peer(domain_id: int) -> Iterator[Peer]:
    p = Peer(domain_id)
    yield p
    p.close()


@pytest.fixture
def loop() -> Iterator[HostLoop]:
    with HostLoop(SC, mode="realtime", duration_s=300.0) as lp:
        yield lp


def _start(domain_id: int, loop: HostLoop, mode: str = "realtime", ros_args: tuple[str, ...] = ()) -> NodeThread:
    return NodeThread(scenario=SC, host=loop.host, overrides={"scenario": "paper-a", "mode": mode, "bus": "virtual"},
                      duration_s=None, domain_id=domain_id, ros_args=ros_args)


class Watch:
    """The robot's states as the loop's host received them (read from the test thread: no
    call into the host), one per outer tick seen, with the node's last limited command
    (its limiter's output, what it sent) at that moment."""

    def __init__(self, peer: Peer, loop: HostLoop, nt: NodeThread) -> None:
        self.peer, self.loop, self.nt = peer, loop, nt
        self.states: list[Any] = []
        self.sent: list[tuple[float, float, float]] = []  # (controller time, v, w) of the limiter's output

    def _grab(self) -> None:
        st = self.loop.host.state
        if st is not None and (not self.states or st.outer_index != self.states[-1].outer_index):
            self.states.append(st)
            lim = self.nt.node.limiter
            self.sent.append((st.t_s, lim.v0_mps, lim.w0_radps))

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds, "", quiet=True)

    def spin_until(self, pred: Callable[[], bool], timeout_s: float, what: str, *, quiet: bool = False) -> None:
        end = time.monotonic() + timeout_s
        while not pred():
            if time.monotonic() > end:
                if quiet:
                    return
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            self.peer.ex.spin_once(timeout_sec=0.002)
            self._grab()


def _odom_xy(peer: Peer) -> np.ndarray:
    return np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in peer.odom])


def _odom_v(peer: Peer) -> np.ndarray:
    return np.array([m.twist.twist.linear.x for _, m in peer.odom])


def _status(peer: Peer, name: str) -> dict[str, str]:
    for arr in reversed(peer.diag):
        for st in arr.status:
            if st.name.endswith(name):
                return {kv.key: kv.value for kv in st.values}
    raise AssertionError(f"no diagnostics status {name!r} received")


def _axle(x: float, y: float, th: float) -> tuple[float, float]:
    return x - D * math.cos(th + AL), y - D * math.sin(th + AL)


def _route_from(x: float, y: float, th: float, ahead: float = 1.0, left: float = 0.6) -> list[tuple[float, float]]:
    """From the axle point (x, y) heading th: `ahead` m straight on, then `left` m to the left."""
    c, s = math.cos(th), math.sin(th)
    p1 = (x + ahead * c, y + ahead * s)
    return [(x, y), p1, (p1[0] - left * s, p1[1] + left * c)]


def _settled(w: Watch) -> bool:
    last = w.states[-30:]
    return (len(last) == 30 and len(w.peer.odom) > 20 and all(s.mode == "idle" for s in last)
            and all(abs(s.v_mps) <= REST_V and abs(s.w_radps) <= 10 * REST_V for s in last)
            and max(s.x_m for s in last) - min(s.x_m for s in last) <= 1e-3
            and max(s.y_m for s in last) - min(s.y_m for s in last) <= 1e-3)


def _wait_still(w: Watch) -> Any:
    """The robot at rest before any command (the plant's start-up transient over: a few mm
    in the first 0.3 s), its state as the node will see it."""
    w.peer.wait_matched()
    w.spin_until(lambda: _settled(w), 20.0, "the controller's states and odom, the robot at rest")
    return w.states[-1]


def _rise_time(t: np.ndarray, v: np.ndarray, lo: float, hi: float) -> float:
    i0 = int(np.argmax(v > lo))
    i1 = i0 + int(np.argmax(v[i0:] >= hi))
    return float(t[i1] - t[i0])


@pytest.mark.realtime
def test_a_path_is_followed_and_odom_joint_states_diagnostics_are_published(
        peer: Peer, loop: HostLoop, domain_id: int) -> None:
    nt = _start(domain_id, loop)
    w = Watch(peer, loop, nt)
    try:
        st0 = _wait_still(w)
        w.spin_for(0.3)
        still = _odom_xy(peer)[-20:]
        ax0 = _axle(st0.x_m, st0.y_m, st0.theta_rad)
        # stands still, odom = the axle midpoint, until a command (the wire's 1 mm)
        assert np.abs(still - ax0).max() <= 1.5e-3
        pts = _route_from(*ax0, st0.theta_rad)
        t_wall = time.monotonic()
        peer.pub_path.publish(peer.path(pts))
        w.spin_until(lambda: nt.node.counters.paths_completed == 1, 60.0, "the path to end")
        t_wall = time.monotonic() - t_wall
        w.spin_for(0.3)
    finally:
        summary = nt.join()
    peer.spin_for(0.2)
    # the node's side, exactly: one Path followed, timed from the pose it arrived at, every
    # one of its samples sent (one per outer tick)
    pose = RobotPose(x_m=st0.x_m, y_m=st0.y_m, theta_rad=st0.theta_rad)
    timed = time_path(pts, pose=pose, scenario=SC, params=PathParams())
    c = summary.counters
    assert (c["paths_received"], c["paths_followed"], c["paths_completed"]) == (1, 1, 1)
    assert loop.host.samples_sent == len(timed.samples)
    assert loop.host.setpoints_sent >= 1  # and the stop at the end (a zero setpoint)
    # the robot's side: odom (axle midpoint) near the blended path, compared with the
    # in-process run of the same route from the same pose
    route = timed.trajectory.route
    assert route is not None and route.path is not None
    px, py = route.path.sample(0.002)

    def dist(xy: np.ndarray) -> np.ndarray:
        return np.min(np.hypot(xy[:, None, 0] - px[None, :], xy[:, None, 1] - py[None, :]), axis=1)

    n = SC.rates.inner_per_outer
    sc2 = replace(SC, trajectory=timed.trajectory, initial=InitialState(
        x_m=st0.x_m, y_m=st0.y_m, theta_rad=st0.theta_rad, v_mps=0.0, w_radps=0.0))
    ref = run_inprocess(sc2, "fixed", len(timed.samples) * n).controller
    k = np.arange(0, len(timed.samples) * n, n)
    in_xy = np.stack([ref["x_odo_m"][k] - D * np.cos(ref["theta_odo_rad"][k] + AL),
                      ref["y_odo_m"][k] - D * np.sin(ref["theta_odo_rad"][k] + AL)], axis=1)
    xy = _odom_xy(peer)
    d_hil, d_in = dist(xy), dist(in_xy)
    print(f"\npath over ROS, realtime: odom off the path max {d_hil.max() * 1e3:.2f} mm "
          f"(in-process {d_in.max() * 1e3:.2f} mm); odom {summary.odom_rate_hz:.1f} Hz, "
          f"{c['states']} states seen of {loop.host.states}; route {timed.duration_s:.2f} s in {t_wall:.2f} s wall")
    assert d_hil.max() < d_in.max() + 5e-3 and d_hil.max() < 0.03
    assert np.hypot(*(xy[-1] - pts[-1])) < 0.01  # ends on the last pose
    last = peer.odom[-1][1]
    yaw = quaternion_yaw(last.pose.pose.orientation.x, last.pose.pose.orientation.y,
                         last.pose.pose.orientation.z, last.pose.pose.orientation.w)
    assert math.remainder(yaw - (st0.theta_rad + math.pi / 2), 2 * math.pi) == pytest.approx(0.0, abs=0.02)
    assert last.header.frame_id == "odom" and last.child_frame_id == "base_link"
    assert abs(last.twist.twist.linear.x) <= REST_V
    # one odom (and joint_states) per controller state the node saw, nearly every state
    assert c["odom_published"] == c["states"] == c["joint_states_published"]
    assert c["states"] >= 0.9 * (w.states[-1].outer_index - w.states[0].outer_index)
    assert len(peer.odom) >= 0.8 * c["odom_published"]  # less the first ones, published before the peer matched
    # joint_states: both wheels; the wheels turned by the distance the odom travelled
    js0, js = peer.joints[0], peer.joints[-1]
    assert list(js.name) == ["left_wheel_joint", "right_wheel_joint"] and len(js.velocity) == 2
    travelled = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    wheels = SC.robot.r_m * 0.5 * ((js.position[0] - js0.position[0]) + (js.position[1] - js0.position[1]))
    assert wheels == pytest.approx(travelled, rel=0.03)
    # diagnostics: what was followed, the controller's mode, the link
    assert _status(peer, "commands")["paths_followed"] == "1"
    assert _status(peer, "drive")["controller_mode"] == "idle"
    assert _status(peer, "link")["connected"] == "True"
    assert summary.stopped_cleanly


@pytest.mark.realtime
def test_cmd_vel_is_limited_and_times_out_into_a_controlled_stop(
        peer: Peer, loop: HostLoop, domain_id: int) -> None:
    args = ("--ros-args", "-p", "linear.x.has_acceleration_limits:=true", "-p", "linear.x.max_acceleration:=0.5",
            "-p", "linear.x.has_velocity_limits:=true", "-p", "linear.x.max_velocity:=0.25",
            "-p", "cmd_vel_timeout:=0.3")
    nt = _start(domain_id, loop, ros_args=args)
    w = Watch(peer, loop, nt)
    try:
        _wait_still(w)
        j0, i0 = len(w.states), len(peer.odom)  # from here on (the plant's start-up transient before)
        assert nt.node.cfg.limits.linear.max_acceleration == 0.5
        # a teleop tool at 20 Hz asking for more than the limit, until the robot has been at the
        # limit for 0.3 s of controller time (1.5 s wall on an idle machine; longer under load)
        t_end = time.monotonic() + 10.0
        t_top: float | None = None
        while time.monotonic() < t_end:
            peer.send_cmd(0.4, 0.0)
            w.spin_for(0.05)
            st = w.states[-1]
            if t_top is None and st.v_mps >= 0.24:
                t_top = st.t_s
            if t_top is not None and st.t_s - t_top >= 0.3:
                break
        last_cmd = time.monotonic()
        w.spin_until(lambda: nt.node.mode == "idle", 5.0, "the node's stop after the timeout")
        stopped_at = time.monotonic()
        w.spin_until(lambda: w.states[-1].mode == "idle", 5.0, "the controller idle")
        k_idle = len(w.states) - 1
        # IDLE holds the pose the reference stopped at: the robot, a little behind it at the
        # stop, closes that gap under the kinematic law (k1 1.5 1/s: about 1 mm over ~1 s at
        # 1-3 counts a tick, measured), then stands still, in the states and in odom alike
        w.spin_until(lambda: _settled(w) and abs(_odom_v(peer)[-1]) <= REST_V, 5.0,
                     "the robot at rest after the stop")
    finally:
        nt.join()
    # the node's side, exactly: its commands never above the limit, ramped at the acceleration
    # limit (dt from the controller's ticks), one timeout, then a limited ramp to 0
    t_c = np.array([s[0] for s in w.sent[j0:]])
    v_c = np.array([s[1] for s in w.sent[j0:]])
    assert v_c.max() == 0.25 and v_c[-1] == 0.0, (v_c.tolist(), nt.node.limiter.timeouts)
    assert nt.node.limiter.timeouts == 1 and nt.node.limiter.limited_steps > 0
    # between any two states, the change is what 0.5 m/s^2 allows over their controller time,
    # plus one limiter step: the test reads a state, then the limiter, and the node may have
    # stepped on a newer state in between (a late poll: a step over up to 5 command periods)
    step = 0.5 * 5 * 2 * OUTER_DT
    dv = np.abs(v_c[None, :] - v_c[:, None]) - 0.5 * np.abs(t_c[None, :] - t_c[:, None])
    assert dv.max() <= step + 1e-9, dv.max()
    up = _rise_time(t_c, v_c, 0.0, 0.25)
    assert up >= 0.5 - step / 0.5, up
    top = int(np.flatnonzero(v_c == 0.25)[-1])
    down = float(t_c[top + int(np.argmax(v_c[top:] == 0.0))] - t_c[top])
    assert down >= 0.5 - step / 0.5, down
    assert stopped_at - last_cmd > 0.3 + 0.4  # the timeout, then the limited stop
    # the robot's side: odom and the controller's states
    v = _odom_v(peer)[i0:]
    t_r = np.array([s.t_s for s in w.states[j0:]])
    v_r = np.array([s.v_mps for s in w.states[j0:]])
    # the controller overshoots a ramp a little (more when a late poll made a step of it: up to
    # 3.8 % measured under a CPU hog), and one state's speed is good to a count per wheel
    assert v.max() <= 0.25 * 1.05 + 2 * V_QUANTUM, v.max()
    assert v.max() >= 0.25 * 0.95
    # the rise from 0.02 to 0.23 m/s takes 0.42 s at 0.5 m/s^2; the controller follows with lag
    rise = _rise_time(t_r, v_r, 0.02, 0.23)
    assert rise >= 0.42 - 0.1, rise
    top_r = int(np.flatnonzero(v_r >= 0.23)[-1])
    fall = float(t_r[top_r + int(np.argmax(v_r[top_r:] <= 0.02))] - t_r[top_r])
    assert fall >= 0.42 - 0.1, fall  # a controlled stop, not a cut
    end = w.states[-1]
    assert end.mode == "idle" and abs(end.v_mps) <= REST_V and abs(v[-1]) <= REST_V
    crept_m = max(math.hypot(s.x_m - w.states[k_idle].x_m, s.y_m - w.states[k_idle].y_m) for s in w.states[k_idle:])
    assert crept_m <= 3e-3, crept_m  # the hold's last gap, not a drift
    print(f"\ncmd_vel limited: robot 0.02->0.23 m/s in {rise:.3f} s, back in {fall:.3f} s (controller time), "
          f"max odom v {v.max():.4f} m/s; node idle {stopped_at - last_cmd:.2f} s after the last command")


def test_unstamped_twist_drives_the_robot(peer: Peer, loop: HostLoop, domain_id: int) -> None:
    nt = _start(domain_id, loop)
    w = Watch(peer, loop, nt)
    try:
        _wait_still(w)
        i0 = len(peer.odom)
        # at 20 Hz until the robot turns at the rate asked for, 0.3 s of controller time more
        t_end = time.monotonic() + 10.0
        t_top: float | None = None
        while time.monotonic() < t_end:
            peer.send_cmd(0.2, 0.5, stamped=False)
            w.spin_for(0.05)
            st = w.states[-1]
            if t_top is None and st.w_radps >= 0.5 * 0.95:
                t_top = st.t_s
            if t_top is not None and st.t_s - t_top >= 0.3:
                break
    finally:
        summary = nt.join()
    peer.spin_for(0.2)
    # the node sent the Twist as given (no limits set)
    assert (0.0, 0.2, 0.5) in {(0.0, v, wz) for _, v, wz in w.sent}
    assert summary.counters["cmd_vel_unstamped_received"] >= 10 and summary.counters["velocity_commands"] > 0
    # the robot turned and drove at the commanded rates
    wz = np.array([m.twist.twist.angular.z for _, m in peer.odom[i0:]])
    v = _odom_v(peer)[i0:]
    # (a step, not ramped: the controller overshoots it by a few %, 6 % measured for v)
    assert 0.5 * 0.95 <= wz.max() <= 0.5 * 1.1, wz.max()
    assert 0.2 * 0.95 <= v.max() <= 0.2 * 1.1, v.max()
    print(f"\nunstamped step (0.2 m/s, 0.5 rad/s): robot max v {v.max():.4f} m/s, max w {wz.max():.4f} rad/s")
    assert summary.stopped_cleanly and summary.final_state is not None
    assert abs(summary.final_state["v_mps"]) <= REST_V


def test_bad_input_is_refused_and_counted_never_a_crash(peer: Peer, loop: HostLoop, domain_id: int) -> None:
    nt = _start(domain_id, loop)
    w = Watch(peer, loop, nt)
    try:
        st0 = _wait_still(w)
        i0 = len(peer.odom)
        ax = _axle(st0.x_m, st0.y_m, st0.theta_rad)
        good = _route_from(*ax, st0.theta_rad)
        hairpin = _route_from(*ax, st0.theta_rad, left=0.001)
        hairpin[2] = (hairpin[0][0] - 0.001 * math.sin(st0.theta_rad), hairpin[0][1] + 0.001 * math.cos(st0.theta_rad))
        peer.pub_path.publish(peer.path(good[:1]))
        peer.pub_path.publish(peer.path(good, frame_id="map"))
        peer.pub_path.publish(peer.path([good[0], (math.nan, 1.0)]))
        peer.pub_path.publish(peer.path([good[0], good[1], good[1]]))
        peer.pub_path.publish(peer.path(hairpin))  # back on itself: the route code says no
        w.spin_until(lambda: sum(nt.node.counters.paths_refused.values()) == 5, 10.0, "five refusals")
        end = time.monotonic() + 5.0
        while nt.node.counters.cmd_vel_rejected == 0 and time.monotonic() < end:
            peer.send_cmd(math.nan, 0.0)  # cmd_vel is best effort: the first one may be early
            w.spin_for(0.05)
        w.spin_for(1.2)  # a diagnostics period
        n_odom = len(peer.odom)
        w.spin_for(0.2)
        assert len(peer.odom) > n_odom  # still running
    finally:
        nt.join()
    assert dict(nt.node.counters.paths_refused) == {"too_few_poses": 1, "wrong_frame": 1, "not_finite": 1,
                                                    "repeated_point": 1, "route": 1}
    assert nt.node.counters.cmd_vel_rejected >= 1 and nt.node.counters.velocity_commands == 0
    cmds = _status(peer, "commands")
    assert cmds["paths_refused.wrong_frame"] == "1" and int(cmds["cmd_vel_rejected"]) >= 1
    # nothing reached the robot, and it never moved
    assert loop.host.samples_sent == 0 and nt.node.counters.paths_followed == 0
    assert all(s.mode == "idle" for s in w.states)
    assert np.abs(_odom_xy(peer)[i0:] - _axle(st0.x_m, st0.y_m, st0.theta_rad)).max() <= 1.5e-3


@pytest.mark.realtime
def test_shutdown_mid_path_stops_the_robot_first(peer: Peer, loop: HostLoop, domain_id: int) -> None:
    nt = _start(domain_id, loop)
    w = Watch(peer, loop, nt)
    st0 = _wait_still(w)
    peer.pub_path.publish(peer.path(_route_from(*_axle(st0.x_m, st0.y_m, st0.theta_rad), st0.theta_rad)))
    w.spin_until(lambda: w.states[-1].v_mps > 0.2, 20.0, "the robot moving")
    i_stop = len(peer.odom)
    summary = nt.join()
    peer.spin_for(0.3)  # the odom the node published while stopping
    assert summary.end_reason == "stopped" and summary.stopped_cleanly
    assert summary.final_state is not None and summary.final_state["mode"] == "idle"
    assert abs(summary.final_state["v_mps"]) <= REST_V
    assert loop.host.setpoints_sent >= 1  # the node's stop (velocity 0): a path alone sends none
    assert loop.host.state is not None and loop.host.state.mode == "idle"
    # came to rest over the stop, published all the way, not cut off mid-motion
    v = _odom_v(peer)[i_stop:]
    assert abs(v[-1]) <= REST_V and np.any((v > 0.03) & (v < 0.15)), v


def test_lockstep_publishes_controller_time_on_clock(peer: Peer, domain_id: int) -> None:
    ini = SC.initial
    with HostLoop(SC, mode="lockstep", duration_s=300.0) as lp:
        nt = _start(domain_id, lp, mode="lockstep")
        try:
            peer.wait_matched()
            peer.spin_for(0.3)
            assert not peer.clock and not peer.odom  # no time before the first command
            peer.pub_path.publish(peer.path(_route_from(*_axle(ini.x_m, ini.y_m, ini.theta_rad), ini.theta_rad)))
            peer.spin_until(lambda: len(peer.clock) > 50 and len(peer.odom) > 50, 20.0, "/clock and odom")
        finally:
            summary = nt.join()
        peer.spin_for(0.2)
    clocks = np.array([c.clock.sec + c.clock.nanosec * 1e-9 for c in peer.clock])
    ticks = clocks / OUTER_DT
    assert np.all(np.diff(clocks) > 0)  # in order; several states per poll: the node publishes the last
    assert np.abs(ticks - np.round(ticks)).max() < 1e-6  # whole outer ticks of the controller
    assert summary.counters["clock_published"] == summary.counters["states"]
    stamps = {round(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, 6) for _, m in peer.odom}
    assert stamps <= {round(float(c), 6) for c in clocks}  # odom stamped in controller time


@pytest.mark.realtime
def test_lockstep_velocity_mode_is_paced_at_the_real_time_factor(peer: Peer, domain_id: int) -> None:
    """A teleop tool at 20 Hz against the lockstep loop paced at 1x real time (`ddmr ros
    --mode lockstep`'s default): its first command starts the controller's time, the
    controller's clock never runs ahead of the wall clock (unpaced it ran 4.06 s in 2.88 s
    wall here), and the robot moves at the command."""
    with HostLoop(SC, mode="lockstep", duration_s=300.0, real_time_factor=1.0) as lp:
        nt = _start(domain_id, lp, mode="lockstep")
        w = Watch(peer, lp, nt)
        try:
            peer.wait_matched()
            first: tuple[float, float] | None = None
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end:
                peer.send_cmd(0.2, 0.0, stamped=False)
                w.spin_for(0.05)
                if first is None and w.states:
                    first = (w.states[-1].t_s, time.monotonic())
            assert first is not None and w.states  # the command started the controller's time
            last = (w.states[-1].t_s, time.monotonic())
        finally:
            nt.join()
    d_ctl, d_wall = last[0] - first[0], last[1] - first[1]
    assert 0.0 < d_ctl <= d_wall + 0.02, (d_ctl, d_wall)  # 0.02: a state's poll and a tick
    assert max(st.v_mps for st in w.states) > 0.15
    print(f"\nlockstep at 1x: {d_ctl:.2f} s of controller time in {d_wall:.2f} s wall, "
          f"cmd_vel timeouts {nt.node.limiter.timeouts}")


@pytest.mark.realtime
def test_ros_args_set_parameters_and_rate(peer: Peer, loop: HostLoop, domain_id: int) -> None:
    nt = _start(domain_id, loop, ros_args=("--ros-args", "-p", "odom_rate_hz:=50", "-p", "odom_topic:=odom"))
    w = Watch(peer, loop, nt)
    try:
        peer.wait_matched()
        w.spin_for(2.0)
    finally:
        summary = nt.join()
    assert nt.node.cfg.odom_rate_hz == 50.0
    c = summary.counters
    assert summary.final_state is not None
    last = int(summary.final_state["outer_index"])
    # one odom per 2nd outer tick (100 Hz): at most half the ticks the node lived through, at
    # least half the states it saw (more when it missed states: a gap of 2 then is one odom)
    assert c["states"] / 2 - 1 <= c["odom_published"] <= last / 2 + 2, (c, last)
    assert 0.0 < summary.odom_rate_hz <= 55.0
    print(f"\nodom_rate_hz:=50: {summary.odom_rate_hz:.1f} Hz, {c['odom_published']} odom for {c['states']} "
          f"states seen, outer tick {last} at the end")


@pytest.mark.realtime
def test_latency_of_odom_and_of_a_command(peer: Peer, loop: HostLoop, domain_id: int) -> None:
    """Figures for docs/ROS.md (printed with -s): odom from the node's publication to the
    peer's callback, and from a cmd_vel's publication to the first odom that moves."""
    nt = _start(domain_id, loop)
    lat: list[float] = []
    try:
        peer.wait_matched()
        clock = peer.node.get_clock()
        t0 = time.monotonic()
        end = t0 + 2.0
        n = 0
        while time.monotonic() < end:
            peer.ex.spin_once(timeout_sec=0.005)
            while peer.odom:
                _, m = peer.odom.pop()
                n += 1
                lat.append(clock.now().nanoseconds * 1e-9 - (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9))
        rate = n / (time.monotonic() - t0)
        peer.odom.clear()
        t_cmd = time.monotonic()
        peer.send_cmd(0.1, 0.0)
        peer.spin_until(lambda: any(m.twist.twist.linear.x > 0.01 for _, m in peer.odom), 5.0, "motion")
        t_move = next(a for a, m in peer.odom if m.twist.twist.linear.x > 0.01)
    finally:
        nt.join()
    a = np.array(lat) * 1e3
    p50, p99 = np.percentile(a, 50), np.percentile(a, 99)
    print(f"\nodom latency p50 {p50:.2f} ms, p99 {p99:.2f} ms over {len(a)} messages ({rate:.1f} Hz received); "
          f"cmd_vel to odom moving (> 0.01 m/s) {1e3 * (t_move - t_cmd):.1f} ms")
    # a figure, not a target (speed targets belong to benchmarks): odom flows and the command moved
    # the robot (within spin_until's 5 s)
    assert len(a) > 50 and np.all(np.isfinite(a)) and t_move > t_cmd


def _raise_in(thread: threading.Thread, exc: type[BaseException]) -> None:
    """Raise exc in `thread` at its next bytecode, as a failing call in its callbacks would."""
    assert thread.ident is not None
    n = ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread.ident), ctypes.py_object(exc))
    assert n == 1


class HostFailed(RuntimeError):
    pass


def test_a_failing_call_on_the_node_thread_still_stops_the_robot(
        peer: Peer, loop: HostLoop, domain_id: int) -> None:
    """The real HostNode raises only when its bus fails, and then no stop reaches the robot
    through it either; so the failure is raised on the node's thread while the robot moves,
    where that thread waits: in the host's poll (HostNode.poll -> the bus's recv) or in the
    executor's wait, about half the runs each (printed with -s). Either way it leaves
    run_node's loop as a failing callback does."""
    nt = _start(domain_id, loop)
    w = Watch(peer, loop, nt)
    _wait_still(w)
    t_end = time.monotonic() + 10.0
    while time.monotonic() < t_end and w.states[-1].v_mps < 0.18:  # moving at 0.2 m/s
        peer.send_cmd(0.2, 0.0)
        w.spin_for(0.05)
    assert w.states[-1].v_mps >= 0.18 and w.states[-1].mode == "velocity"
    _raise_in(nt.thread, HostFailed)
    nt.thread.join(10.0)
    with pytest.raises(HostFailed) as exc:
        nt.join()
    landed = exc.traceback[-1]
    print(f"\nraised in {os.path.basename(str(landed.path))}:{landed.lineno + 1} ({landed.name}), via "
          f"{[os.path.basename(str(e.path)) for e in exc.traceback]}")
    # the node told the controller to stop and polled it to rest before the error went on: the
    # last state its thread read is at rest (without the stop it would still be moving at 0.2)
    st = loop.host.state
    assert st is not None and st.mode == "idle" and abs(st.v_mps) <= REST_V
    assert abs(loop.plant.plant.v) < 5e-3
