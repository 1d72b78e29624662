"""The tests' side of the ROS graph: a peer node (publishers of Path and cmd_vel,
subscribers of odom, joint_states, diagnostics, /clock) and the node under test run on a
thread of its own through rosnode.run.run_node."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from rosnode.rosenv import ros_available

ROS_SKIP = pytest.mark.skipif(not ros_available(),
                              reason="rclpy is not installed: pip install -e '.[ros]' -c constraints.txt")


class Peer:
    def __init__(self, domain_id: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Twist, TwistStamped
        from nav_msgs.msg import Odometry, Path
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("ddmr_test_peer", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        q = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.odom: list[tuple[float, Any]] = []  # (monotonic arrival, message)
        self.joints: list[Any] = []
        self.diag: list[Any] = []
        self.clock: list[Any] = []
        self.node.create_subscription(Odometry, "odom", lambda m: self.odom.append((time.monotonic(), m)), q)
        self.node.create_subscription(JointState, "joint_states", self.joints.append, q)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, q)
        self.node.create_subscription(Clock, "/clock", self.clock.append, q)
        self.pub_path = self.node.create_publisher(Path, "plan", q)
        self.pub_cmd = self.node.create_publisher(TwistStamped, "cmd_vel", q)
        self.pub_twist = self.node.create_publisher(Twist, "cmd_vel_unstamped", q)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)

    def spin_until(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while not pred():
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            self.ex.spin_once(timeout_sec=0.005)

    def wait_matched(self, timeout_s: float = 10.0) -> None:
        """Until the node under test has subscribed to all three inputs and we hear its odom."""
        self.spin_until(lambda: all(p.get_subscription_count() > 0 for p in (self.pub_path, self.pub_cmd,
                                                                          self.pub_twist)),
                        timeout_s, "the node's subscriptions")

    def path(self, points: list[tuple[float, float]], frame_id: str = "odom") -> Any:
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path

        m = Path()
        m.header.frame_id = frame_id
        for x, y in points:
            p = PoseStamped()
            p.header.frame_id = frame_id
            p.pose.position.x, p.pose.position.y = float(x), float(y)
            p.pose.orientation.w = 1.0
            m.poses.append(p)
        return m

    def send_cmd(self, v: float, w: float, *, stamped: bool = True, stamp_s: float | None = None) -> None:
        from geometry_msgs.msg import Twist, TwistStamped

        if stamped:
            m = TwistStamped()
            if stamp_s is None:
                m.header.stamp = self.node.get_clock().now().to_msg()
            else:
                m.header.stamp.sec, m.header.stamp.nanosec = int(stamp_s), int((stamp_s % 1) * 1e9)
            m.twist.linear.x, m.twist.angular.z = v, w
            self.pub_cmd.publish(m)
        else:
            t = Twist()
            t.linear.x, t.angular.z = v, w
            self.pub_twist.publish(t)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        self.ctx.try_shutdown()


class NodeThread:
    """rosnode.run.run_node on a thread; `.node` once it is up, `.summary` once it ended."""

    def __init__(self, **kw: Any) -> None:
        self.stop = threading.Event()
        self.ready = threading.Event()
        self.node: Any = None
        self.summary: Any = None
        self.error: BaseException | None = None
        self._kw = kw
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        if not self.ready.wait(20.0):
            raise AssertionError(f"the node did not come up: {self.error!r}")

    def _on_ready(self, node: Any) -> None:
        self.node = node
        self.ready.set()

    def _run(self) -> None:
        from rosnode.run import run_node

        try:
            self.summary = run_node(stop=self.stop, on_ready=self._on_ready, **self._kw)
        except BaseException as exc:  # re-raised by join()
            self.error = exc
            self.ready.set()

    def join(self, timeout_s: float = 20.0) -> Any:
        self.stop.set()
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), "the node did not end"
        if self.error is not None:
            raise self.error
        return self.summary


class RecordingHost:
    """The HostNode as the node sees it, with every state the node read kept (the node's
    thread is the only one that calls it)."""

    def __init__(self, host: Any) -> None:
        self.host = host
        self.states: list[Any] = []
        self.starts: list[int] = []

    def poll(self, timeout_s: float = 0.0) -> None:
        self.host.poll(timeout_s)
        st = self.host.state
        if st is not None and (not self.states or st.outer_index != self.states[-1].outer_index):
            self.states.append(st)

    def follow(self, samples: Any, *, start_outer: int | None = None) -> int:
        j0 = int(self.host.follow(samples, start_outer=start_outer))
        self.starts.append(j0)
        return j0

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        self.host.set_velocity(v_mps, w_radps)

    def stop(self) -> None:
        self.host.stop()

    @property
    def state(self) -> Any:
        return self.host.state

    def diagnostics(self) -> Any:
        return self.host.diagnostics()
