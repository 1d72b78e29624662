"""rosnode.node with real rclpy against a stand-in host (tests/rosnode/fakehost.py): a peer
node publishes Path and cmd_vel and listens to odom, joint_states, diagnostics and /clock.

The host stand-in puts the robot exactly on each reference sample, so these check the
node's side: the Path reaches the controller as the timed reference, odom is the axle
midpoint at >= 50 Hz, cmd_vel is limited and times out into a controlled stop, bad input
is refused and counted, and a shutdown stops the robot first. The end-to-end runs against
the HIL loop are in test_run.py.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from fakehost import FakeHost
from rospeer import ROS_SKIP, NodeThread, Peer

from rosnode.messages import quaternion_yaw
from rosnode.path_timing import PathParams, time_path
from sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, ROS_SKIP]

SC = load_scenario("paper-a")
D, AL = SC.load.d_m, SC.load.alpha_rad
AXLE_AT_ORIGIN = (D * math.cos(AL), D * math.sin(AL), 0.0)  # COM pose whose axle midpoint is (0, 0)
PTS = [(0.0, 0.0), (1.0, 0.0), (1.0, 0.6)]


@pytest.fixture
def peer(domain_id: int):  # type: ignore[no-untyped-def]
    p = Peer(domain_id)
    yield p
    p.close()


def _start(domain_id: int, host: FakeHost, mode: str = "realtime", ros_args: tuple[str, ...] = ()) -> NodeThread:
    return NodeThread(scenario=SC, host=host, overrides={"scenario": "paper-a", "mode": mode, "bus": "fake"},
                      duration_s=None, domain_id=domain_id, ros_args=ros_args)


def _odom_xy(peer: Peer) -> np.ndarray:
    return np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in peer.odom])


def _status(peer: Peer, name: str) -> dict[str, str]:
    for arr in reversed(peer.diag):
        for st in arr.status:
            if st.name.endswith(name):
                return {kv.key: kv.value for kv in st.values}
    raise AssertionError(f"no diagnostics status {name!r} received")


def test_a_path_is_followed_and_odom_is_published_at_the_outer_rate(peer: Peer, domain_id: int) -> None:
    host = FakeHost(SC, pose=AXLE_AT_ORIGIN)
    nt = _start(domain_id, host)
    try:
        peer.wait_matched()
        peer.spin_until(lambda: len(peer.odom) > 20, 10.0, "odom before any command")
        still = _odom_xy(peer)
        assert np.abs(still).max() < 1e-9  # stands still, axle midpoint at (0, 0), until a command
        peer.pub_path.publish(peer.path(PTS))
        peer.spin_until(lambda: nt.node.counters.paths_completed == 1, 30.0, "the path to end")
        peer.spin_for(0.3)
    finally:
        summary = nt.join()
    xy = _odom_xy(peer)
    # every odom point lies on the blended path the route code made of the poses
    timed = time_path(PTS, pose=__import__("rosnode.path_timing", fromlist=["RobotPose"]).RobotPose(
        x_m=AXLE_AT_ORIGIN[0], y_m=AXLE_AT_ORIGIN[1], theta_rad=0.0), scenario=SC, params=PathParams())
    assert timed.trajectory.route is not None and timed.trajectory.route.path is not None
    px, py = timed.trajectory.route.path.sample(0.002)
    dist = np.min(np.hypot(xy[:, None, 0] - px[None, :], xy[:, None, 1] - py[None, :]), axis=1)
    assert dist.max() < 2e-3, dist.max()
    assert np.hypot(*(xy[-1] - PTS[-1])) < 1e-6  # ends on the last pose
    last = peer.odom[-1][1]
    assert quaternion_yaw(last.pose.pose.orientation.x, last.pose.pose.orientation.y,
                          last.pose.pose.orientation.z, last.pose.pose.orientation.w) == pytest.approx(math.pi / 2,
                                                                                                    abs=1e-6)
    assert last.header.frame_id == "odom" and last.child_frame_id == "base_link"
    # the host got the timed reference, one sample per outer tick
    assert [c for c, _ in host.calls].count("follow") == 1
    assert len(host.samples) == len(timed.samples)
    # odom rate: arrivals at >= 50 Hz (the outer rate is 100 Hz)
    t = np.array([a for a, _ in peer.odom])
    rate = (len(t) - 1) / (t[-1] - t[0])
    assert rate >= 50.0, rate
    assert summary.odom_rate_hz >= 50.0
    assert summary.counters["polls"] / summary.wall_time_s >= 100.0  # poll timer at 250 Hz (less on a busy host)
    # joint_states: both wheels, positions and speeds
    js = peer.joints[-1]
    assert list(js.name) == ["left_wheel_joint", "right_wheel_joint"] and len(js.velocity) == 2
    assert _status(peer, "commands")["paths_followed"] == "1"
    assert summary.stopped_cleanly and summary.counters["paths_completed"] == 1


def test_cmd_vel_steps_are_limited_and_time_out_into_a_controlled_stop(peer: Peer, domain_id: int) -> None:
    host = FakeHost(SC, pose=AXLE_AT_ORIGIN)
    args = ("--ros-args", "-p", "linear.x.has_acceleration_limits:=true", "-p", "linear.x.max_acceleration:=0.5",
            "-p", "linear.x.has_velocity_limits:=true", "-p", "linear.x.max_velocity:=0.25",
            "-p", "cmd_vel_timeout:=0.3")
    nt = _start(domain_id, host, ros_args=args)
    try:
        peer.wait_matched()
        assert nt.node.cfg.limits.linear.max_acceleration == 0.5
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:  # a teleop tool at 20 Hz asking for more than the limit
            peer.send_cmd(0.4, 0.0)
            peer.spin_for(0.05)
        last_cmd = time.monotonic()
        peer.spin_until(lambda: nt.node.mode == "idle", 5.0, "the stop after the timeout")
        stopped_at = time.monotonic()
        peer.spin_for(0.2)
    finally:
        nt.join()
    v = np.array([m.twist.twist.linear.x for _, m in peer.odom])
    t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in peer.odom])
    assert v.max() == pytest.approx(0.25, abs=1e-9)  # velocity limit
    # acceleration limit: 0.25 m/s at 0.5 m/s^2 takes 0.5 s (dt of each step from the controller's
    # ticks, so a late poll takes a bigger step, never a steeper one)
    up = t[np.argmax(v >= 0.25 - 1e-9)] - t[np.argmax(v > 0)]
    assert up >= 0.5 - 0.05, up
    assert v[-1] == 0.0
    assert nt.node.limiter.timeouts == 1
    # the stop is limited too: from 0.25 m/s at 0.5 m/s^2 takes 0.5 s, after the 0.3 s timeout
    assert stopped_at - last_cmd > 0.3 + 0.4
    top = np.flatnonzero(v >= 0.25 - 1e-9)[-1]
    down = t[top + np.argmax(v[top:] == 0.0)] - t[top]
    assert down >= 0.5 - 0.05, down  # the stop is limited as well
    assert ("stop", host.calls[-1][1]) == host.calls[-1] or any(c == "stop" for c, _ in host.calls)


def test_unstamped_twist_drives_the_robot(peer: Peer, domain_id: int) -> None:
    host = FakeHost(SC, pose=AXLE_AT_ORIGIN)
    nt = _start(domain_id, host)
    try:
        peer.wait_matched()
        for _ in range(10):
            peer.send_cmd(0.2, 0.5, stamped=False)
            peer.spin_for(0.05)
    finally:
        summary = nt.join()
    w = [m.twist.twist.angular.z for _, m in peer.odom]
    assert max(w) == pytest.approx(0.5) and summary.counters["cmd_vel_unstamped_received"] >= 5
    assert summary.stopped_cleanly and summary.final_state is not None and summary.final_state["v_mps"] == 0.0


def test_bad_input_is_refused_and_counted_never_a_crash(peer: Peer, domain_id: int) -> None:
    host = FakeHost(SC, pose=AXLE_AT_ORIGIN)
    nt = _start(domain_id, host)
    try:
        peer.wait_matched()
        peer.spin_until(lambda: host.state is not None, 5.0, "a state")
        peer.pub_path.publish(peer.path([(0.0, 0.0)]))
        peer.pub_path.publish(peer.path(PTS, frame_id="map"))
        peer.pub_path.publish(peer.path([(0.0, 0.0), (math.nan, 1.0)]))
        peer.pub_path.publish(peer.path([(0.0, 0.0), (1.0, 0.0), (1.0, 0.0)]))
        peer.pub_path.publish(peer.path([(0.0, 0.0), (1.0, 0.0), (0.0, 0.001)]))  # hairpin: the route code says no
        peer.spin_until(lambda: sum(nt.node.counters.paths_refused.values()) == 5, 10.0, "five refusals")
        end = time.monotonic() + 5.0
        while nt.node.counters.cmd_vel_rejected == 0 and time.monotonic() < end:
            peer.send_cmd(math.nan, 0.0)  # cmd_vel is best effort: the first one may be early
            peer.spin_for(0.05)
        peer.spin_for(1.2)  # a diagnostics period
        n_odom = len(peer.odom)
        peer.spin_for(0.2)
        assert len(peer.odom) > n_odom  # still running
    finally:
        nt.join()
    assert dict(nt.node.counters.paths_refused) == {"too_few_poses": 1, "wrong_frame": 1, "not_finite": 1,
                                                    "repeated_point": 1, "route": 1}
    assert nt.node.counters.cmd_vel_rejected >= 1
    cmds = _status(peer, "commands")
    assert cmds["paths_refused.wrong_frame"] == "1" and int(cmds["cmd_vel_rejected"]) >= 1
    assert "follow" not in [c for c, _ in host.calls]


def test_shutdown_mid_path_stops_the_robot_first(peer: Peer, domain_id: int) -> None:
    host = FakeHost(SC, pose=AXLE_AT_ORIGIN)
    nt = _start(domain_id, host)
    peer.wait_matched()
    peer.spin_until(lambda: host.state is not None, 5.0, "a state")
    peer.pub_path.publish(peer.path(PTS))
    peer.spin_until(lambda: host.state is not None and host.state.v_mps > 0.2, 10.0, "the robot moving")
    summary = nt.join()
    assert summary.end_reason == "stopped" and summary.stopped_cleanly
    assert summary.final_state is not None and summary.final_state["v_mps"] == 0.0
    assert "stop" in [c for c, _ in host.calls]
    moving = [s for s in host.published if s.outer_index > host.calls[-1][1]]
    assert moving and moving[-1].v_mps == 0.0  # came to rest after the stop, not cut off mid-motion


def test_lockstep_publishes_controller_time_on_clock(peer: Peer, domain_id: int) -> None:
    host = FakeHost(SC, pose=AXLE_AT_ORIGIN, lockstep=True)
    nt = _start(domain_id, host, mode="lockstep")
    try:
        peer.wait_matched()
        peer.spin_until(lambda: len(peer.clock) > 50 and len(peer.odom) > 50, 10.0, "/clock and odom")
    finally:
        nt.join()
    clocks = [c.clock.sec + c.clock.nanosec * 1e-9 for c in peer.clock]
    assert np.diff(clocks) == pytest.approx(SC.rates.outer_dt_s)  # one per outer tick, in order
    stamps = {round(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, 6) for _, m in peer.odom}
    stamps = {s for s in stamps if clocks[0] <= s <= clocks[-1]}
    assert stamps and stamps <= {round(c, 6) for c in clocks}  # odom stamped in controller time


def test_ros_args_set_parameters_and_rate(peer: Peer, domain_id: int) -> None:
    host = FakeHost(SC, pose=AXLE_AT_ORIGIN)
    nt = _start(domain_id, host, ros_args=("--ros-args", "-p", "odom_rate_hz:=50", "-p", "odom_topic:=odom"))
    try:
        peer.wait_matched()
        peer.spin_for(1.0)
    finally:
        summary = nt.join()
    assert nt.node.cfg.odom_rate_hz == 50.0
    assert 40.0 <= summary.odom_rate_hz <= 55.0


def test_latency_of_odom_and_of_a_command(peer: Peer, domain_id: int) -> None:
    """Figures for docs/ROS.md (printed with -s): odom from the node's publication to the
    peer's callback, and from a cmd_vel's publication to the first odom that moves."""
    host = FakeHost(SC, pose=AXLE_AT_ORIGIN)
    nt = _start(domain_id, host)
    lat: list[float] = []
    try:
        peer.wait_matched()
        clock = peer.node.get_clock()

        def grab() -> None:
            while peer.odom:
                _, m = peer.odom.pop()
                lat.append(clock.now().nanoseconds * 1e-9 - (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9))

        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            peer.ex.spin_once(timeout_sec=0.005)
            grab()
        peer.odom.clear()
        t_cmd = time.monotonic()
        peer.send_cmd(0.1, 0.0)
        peer.spin_until(lambda: any(m.twist.twist.linear.x > 0 for _, m in peer.odom), 5.0, "motion")
        t_move = next(a for a, m in peer.odom if m.twist.twist.linear.x > 0)
    finally:
        nt.join()
    a = np.array(lat) * 1e3
    p50, p99 = np.percentile(a, 50), np.percentile(a, 99)
    print(f"\nodom latency p50 {p50:.2f} ms, p99 {p99:.2f} ms over {len(a)} messages; "
          f"cmd_vel to moving odom {1e3 * (t_move - t_cmd):.1f} ms")
    assert len(a) > 100 and p99 < 100.0
    assert t_move - t_cmd < 0.5


class _BrokenHost(FakeHost):
    def follow(self, samples, *, start_outer=None):  # type: ignore[no-untyped-def]
        raise RuntimeError("the host failed")


def test_a_failing_host_call_still_stops_the_robot(peer: Peer, domain_id: int) -> None:
    host = _BrokenHost(SC, pose=AXLE_AT_ORIGIN)
    nt = _start(domain_id, host)
    peer.wait_matched()
    for _ in range(20):
        peer.send_cmd(0.2, 0.0)
        peer.spin_for(0.05)
    peer.pub_path.publish(peer.path([(1.0, 0.0), (2.0, 0.0)]))  # ahead of the moving robot
    nt.thread.join(10.0)
    with pytest.raises(RuntimeError, match="the host failed"):
        nt.join()
    assert host.calls[-1][0] == "stop"
