"""The rclpy node: Path and cmd_vel in, odom, joint_states, diagnostics and /clock out.

Everything runs on one executor thread (rclpy's SingleThreadedExecutor), so the host
object is only touched from it; the one slow step, timing a Path (sim.reference's RK4 at
the inner rate: ~0.15 s for a 10 s route), runs on a worker thread and its samples are
handed to the host from the poll timer.

Time base: realtime uses the node's ROS clock (stamps, the cmd_vel timeout); lockstep uses
the controller's time (RobotState.t_s), which is also published on /clock for
`use_sim_time` users, so a lockstep run is the same however fast the machine is.
The velocity path is stepped on controller states (every outer tick, decimated to
cmd_rate_hz) with dt from the controller's own clock, so the limiter's arithmetic does not
depend on the wall clock either.

Command sources: the last one wins. A Path (once timed) replaces velocity mode; a cmd_vel
cancels a Path being timed or followed.
"""

from __future__ import annotations

import concurrent.futures
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from common.errors import ConfigError
from rosnode import messages
from rosnode.config import NodeConfig, ParamValue, config_from_params, parameter_table
from rosnode.hostapi import HostLike, RobotStateLike
from rosnode.limits import CommandLimiter
from rosnode.path_timing import PathRefused, RobotPose, TimedPath, check_points, time_path
from rosnode.record import RunRecorder
from sim.scenario import Scenario

NODE_NAME = "ddmr_ros"
MODES = ("idle", "path", "velocity", "stopping")
POLL_WAIT_S = 0.002  # [s] HostNode.poll's wait for a first frame (see poll())


class NodeCounters:
    """What the node counted (diagnostics and the run's summary)."""

    __slots__ = (
        "clock_published", "cmd_vel_received", "cmd_vel_rejected", "cmd_vel_unstamped_received",
        "diagnostics_published", "joint_states_published", "odom_first_s", "odom_last_s", "odom_published",
        "paths_completed",
        "paths_followed", "paths_received", "paths_refused", "polls", "saturated_states", "states",
        "velocity_commands",
    )

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.polls = 0
        self.states = 0
        self.saturated_states = 0
        self.odom_published = 0
        self.joint_states_published = 0
        self.clock_published = 0
        self.diagnostics_published = 0
        self.paths_received = 0
        self.paths_followed = 0
        self.paths_completed = 0
        self.paths_refused: Counter[str] = Counter()
        self.cmd_vel_received = 0
        self.cmd_vel_unstamped_received = 0
        self.cmd_vel_rejected = 0
        self.velocity_commands = 0
        self.odom_first_s = self.odom_last_s = 0.0  # monotonic time of the first and last odom (its rate)

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {k: getattr(self, k) for k in self.__slots__ if k != "paths_refused"}
        out["paths_refused"] = dict(self.paths_refused)
        return out


@dataclass(frozen=True, kw_only=True)
class ActivePath:
    start_index: int
    end_index: int  # outer index of the last sample
    timed: TimedPath


def declared_config(node: Any, overrides: dict[str, ParamValue]) -> NodeConfig:
    """Declare every parameter (read-only; `--ros-args -p` values and the CLI's overrides win
    over the table's defaults) and read them into a NodeConfig."""
    from rcl_interfaces.msg import ParameterDescriptor

    values: dict[str, ParamValue] = {}
    for name, default, text in parameter_table():
        if name == "publish_clock":
            default = overrides.get("mode", "realtime") == "lockstep"
        desc = ParameterDescriptor(description=text, read_only=True, dynamic_typing=True)
        p = node.declare_parameter(name, overrides.get(name, default), desc)
        values[name] = p.value
    return config_from_params(values)


class DdmrRosNode:
    """The node's logic around one rclpy Node (made here, on the given context)."""

    def __init__(self, *, context: Any, scenario: Scenario, host: HostLike, overrides: dict[str, ParamValue],
                 node_name: str = NODE_NAME, recorder: RunRecorder | None = None) -> None:
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.node = Node(node_name, context=context)
        self.cfg = declared_config(self.node, overrides)
        self.scenario = scenario
        self.host = host
        self.counters = NodeCounters()
        self.limiter = CommandLimiter(self.cfg.limits)
        self.mode = "idle"
        self.log = self.node.get_logger()
        self._lockstep = self.cfg.mode == "lockstep"
        self._last_index: int | None = None
        self._last_odom_index: int | None = None
        self._last_cmd_index: int | None = None
        self._first_setpoint_sent = False  # lockstep: the setpoint that started the controller's time
        self._odom_every = max(1, round(scenario.rates.outer_hz / self.cfg.odom_rate_hz))
        self._cmd_every = max(1, round(scenario.rates.outer_hz / self.cfg.cmd_rate_hz))
        self._path: ActivePath | None = None
        self._gen = 0  # bumped by every command: a Path timed for an older one is dropped
        self._pending: tuple[int, concurrent.futures.Future[TimedPath], int | None] | None = None
        self._worker = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="ddmr-path")
        self.last_refusal = ""
        self.recorder = recorder
        if recorder is not None:
            recorder.use_frames(self.cfg.odom_frame_id, self.cfg.base_frame_id)

        t = self.cfg.topics
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # best effort matches both reliable and best-effort publishers (teleop tools differ)
        commands = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        plan = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)  # each one is read; the last wins
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Twist, TwistStamped
        from nav_msgs.msg import Odometry, Path
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        self.pub_odom = self.node.create_publisher(Odometry, t.odom, reliable)
        self.pub_joints = self.node.create_publisher(JointState, t.joint_states, reliable)
        self.pub_diag = self.node.create_publisher(DiagnosticArray, t.diagnostics, reliable)
        self.pub_clock = self.node.create_publisher(Clock, t.clock, reliable) if self.cfg.publish_clock else None
        subs = (self.node.create_subscription(Path, t.plan, self._on_plan, plan),
                self.node.create_subscription(TwistStamped, t.cmd_vel, self._on_cmd_vel, commands),
                self.node.create_subscription(Twist, t.cmd_vel_unstamped, self._on_cmd_vel_unstamped, commands))
        # the names as resolved (namespace, remapping): what the recorder files them under
        ends: tuple[Any, ...] = (self.pub_odom, self.pub_joints, self.pub_diag, *subs,
                                 *((self.pub_clock,) if self.pub_clock is not None else ()))
        names = ("odom", "joint_states", "diagnostics", "plan", "cmd_vel", "cmd_vel_unstamped", "clock")
        self.resolved: dict[str, str] = {n: e.topic_name for n, e in zip(names, ends, strict=False)}
        self.node.create_timer(1.0 / self.cfg.poll_rate_hz, self.poll)
        self.node.create_timer(1.0 / self.cfg.diagnostics_rate_hz, self.publish_diagnostics)
        self.log.info(f"ddmr ros: scenario {scenario.name}, {self.cfg.mode}, bus {self.cfg.bus or '?'}; "
                      f"waiting for a Path on {t.plan} or a command on {t.cmd_vel} / {t.cmd_vel_unstamped}")

    # --- time ------------------------------------------------------------------------------

    def now_s(self) -> float:
        if self._lockstep:
            st = self.host.state
            return 0.0 if st is None else float(st.t_s)
        return float(self.node.get_clock().now().nanoseconds) / messages.NS_PER_S

    # --- the poll timer: the host link, state publication, velocity steps -----------------

    def poll(self) -> None:
        # a short wait in the host's read: with 0 the host's link to a realtime controller in
        # this process (HostLoop, GIL-bound threads) was measured to fall to ~10 outer ticks/s
        self.host.poll(POLL_WAIT_S)
        self.counters.polls += 1
        self._take_timed_path()
        st = self.host.state
        if st is None or st.outer_index == self._last_index:
            return
        self._last_index = st.outer_index
        c = self.counters
        c.states += 1
        c.saturated_states += bool(st.saturated)
        t = self.now_s()
        rec = self.recorder
        if rec is not None:
            rec.state(st, t, self._reference_at(st.outer_index))
        if self.pub_clock is not None:
            msg = messages.clock(float(st.t_s))
            self.pub_clock.publish(msg)
            c.clock_published += 1
            if rec is not None:
                rec.ros(self.resolved["clock"], msg, t)
        if self._last_odom_index is None or st.outer_index - self._last_odom_index >= self._odom_every:
            self._last_odom_index = st.outer_index
            self._publish_state(st, t)
        if self._path is not None and st.outer_index >= self._path.end_index:
            self._path = None
            c.paths_completed += 1
            if self.mode == "path":
                self.mode = "idle"
        if self.mode == "velocity" and (
                self._last_cmd_index is None or st.outer_index - self._last_cmd_index >= self._cmd_every):
            self._velocity_step(st, t)

    def _publish_state(self, st: RobotStateLike, t_s: float) -> None:
        cfg, ld = self.cfg, self.scenario.load
        odom = messages.odometry(st, t_s, frame_id=cfg.odom_frame_id, child_frame_id=cfg.base_frame_id, d_m=ld.d_m,
                                 alpha_rad=ld.alpha_rad)
        joints = messages.joint_state(st, t_s, left=cfg.left_wheel_joint, right=cfg.right_wheel_joint)
        self.pub_odom.publish(odom)
        self.pub_joints.publish(joints)
        if self.recorder is not None:
            self.recorder.ros(self.resolved["odom"], odom, t_s)
            self.recorder.ros(self.resolved["joint_states"], joints, t_s)
        self.counters.odom_published += 1
        self.counters.joint_states_published += 1
        now = time.monotonic()
        if self.counters.odom_published == 1:
            self.counters.odom_first_s = now
        self.counters.odom_last_s = now

    def _reference_at(self, outer_index: int) -> tuple[float, float, float] | None:
        """The pose the Path being followed gave this outer tick (None: no Path)."""
        p = self._path
        if p is None or not p.start_index <= outer_index <= p.end_index:
            return None
        s = p.timed.samples[outer_index - p.start_index]
        return (s.x_m, s.y_m, s.theta_rad)

    def _velocity_step(self, st: RobotStateLike, t_s: float) -> None:
        prev = self._last_cmd_index
        self._last_cmd_index = st.outer_index
        n = self._cmd_every if prev is None else min(st.outer_index - prev, 5 * self._cmd_every)
        dt = n / self.scenario.rates.outer_hz
        v, w = self.limiter.step(t_s, dt)
        if not self.limiter.active(t_s):
            # the last command went stale and the limited command reached 0: the robot is at rest
            self.host.stop()
            self.mode = "idle"
            self._last_cmd_index = None
            return
        self.host.set_velocity(v, w)
        self.counters.velocity_commands += 1

    # --- Paths -----------------------------------------------------------------------------

    def _refuse(self, exc: PathRefused) -> None:
        self.counters.paths_refused[exc.reason] += 1
        self.last_refusal = str(exc)
        self.log.warning(f"Path refused: {exc}")

    def _on_plan(self, msg: Any) -> None:
        self.counters.paths_received += 1
        if self.recorder is not None:
            self.recorder.ros(self.resolved["plan"], msg, self.now_s())
        pts, frame, pose_frames = messages.path_points(msg)
        start_outer: int | None = None
        try:
            checked = check_points(pts, frame, self.cfg.odom_frame_id, pose_frames)
            st = self.host.state
            if st is not None:
                pose = RobotPose(x_m=float(st.x_m), y_m=float(st.y_m), theta_rad=float(st.theta_rad))
            elif self._lockstep:
                # lockstep: the controller's time starts with the first reference (outer tick 0),
                # the robot at the scenario's initial pose until then
                ini = self.scenario.initial
                pose = RobotPose(x_m=ini.x_m, y_m=ini.y_m, theta_rad=ini.theta_rad)
                start_outer = 0
            else:
                raise PathRefused("no_state", "no state from the controller yet: where the robot is is unknown")
        except PathRefused as exc:
            self._refuse(exc)
            return
        self._gen += 1
        fut = self._worker.submit(time_path, checked, pose=pose, scenario=self.scenario, params=self.cfg.path)
        self._pending = (self._gen, fut, start_outer)

    def _take_timed_path(self) -> None:
        if self._pending is None or not self._pending[1].done():
            return
        gen, fut, start_outer = self._pending
        self._pending = None
        if gen != self._gen:
            return  # a newer command came meanwhile
        try:
            timed = fut.result()
        except PathRefused as exc:
            self._refuse(exc)
            return
        except Exception as exc:  # a bug in timing must not take the node (and the robot) down
            self._refuse(PathRefused("internal", repr(exc)))
            return
        if start_outer is not None and self.host.state is not None:
            start_outer = None  # time has started meanwhile (a command): the host picks the tick
        try:
            start = self.host.follow(list(timed.samples), start_outer=start_outer)
        except ConfigError as exc:  # a sample the wire cannot carry (hil.host_node.quantise_sample)
            self._refuse(PathRefused("out_of_range", str(exc)))
            return
        self._path = ActivePath(start_index=start, end_index=start + len(timed.samples) - 1, timed=timed)
        self.mode = "path"
        self.limiter.reset()
        self._last_cmd_index = None
        self.counters.paths_followed += 1
        self.log.info(f"following a Path: {len(timed.waypoints)} waypoints{' (with a lead-in)' if timed.lead_in else ''}, "
                      f"{timed.length_m:.2f} m in {timed.duration_s:.2f} s from outer tick {start}")

    # --- velocity commands ------------------------------------------------------------------

    def _command(self, v: float, w: float, stamp_s: float) -> None:
        if not (math.isfinite(v) and math.isfinite(w) and math.isfinite(stamp_s)):
            self.counters.cmd_vel_rejected += 1
            return
        now = self.now_s()
        # a zero stamp, or one from another clock (ahead of ours), counts as its arrival time
        if stamp_s == 0.0 or stamp_s > now + self.limiter.timeout_s:
            stamp_s = now
        self._gen += 1  # a Path being timed is dropped
        if self.mode != "velocity":
            st = self.host.state
            # the limiter starts from what the robot does now, not from 0
            self.limiter.reset()
            if st is not None and self.mode == "path":
                self.limiter.v0_mps = self.limiter.v1_mps = float(st.v_mps)
                self.limiter.w0_radps = self.limiter.w1_radps = float(st.w_radps)
            self._path = None
            self._last_cmd_index = None
            self.mode = "velocity"
        self.limiter.command(v, w, stamp_s)
        if self.host.state is None and not self._first_setpoint_sent:
            # no state yet (lockstep before time starts): the limiter's first step starts the
            # controller's time (a zero setpoint is a stop, which starts nothing: a command
            # at rest waits for one that moves); the limiter is stepped on the states that follow
            v0, w0 = self.limiter.step(self.now_s(), self._cmd_every / self.scenario.rates.outer_hz)
            if v0 != 0.0 or w0 != 0.0:
                self.host.set_velocity(v0, w0)
                self._first_setpoint_sent = True

    def _on_cmd_vel(self, msg: Any) -> None:
        self.counters.cmd_vel_received += 1
        if self.recorder is not None:
            self.recorder.ros(self.resolved["cmd_vel"], msg, self.now_s())
        v, w = messages.twist_xz(msg.twist)
        self._command(v, w, messages.stamp_seconds(msg.header.stamp.sec, msg.header.stamp.nanosec))

    def _on_cmd_vel_unstamped(self, msg: Any) -> None:
        self.counters.cmd_vel_unstamped_received += 1
        if self.recorder is not None:
            self.recorder.ros(self.resolved["cmd_vel_unstamped"], msg, self.now_s())
        v, w = messages.twist_xz(msg)
        self._command(v, w, 0.0)

    # --- diagnostics -------------------------------------------------------------------------

    def diagnostic_statuses(self) -> list[tuple[str, int, str, Mapping[str, object]]]:
        st = self.host.state
        c = self.counters
        drive: tuple[str, int, str, dict[str, object]]
        if st is None:
            drive = (f"{NODE_NAME}: drive", messages.STALE, "no state from the controller", {})
        else:
            faulted = st.drive_fault or st.drive == "fault" or st.controller == "safe_stop"
            level = messages.ERROR if faulted else (
                messages.WARN if st.saturated or st.controller == "hold" else messages.OK)
            drive = (f"{NODE_NAME}: drive", level,
                     f"controller {st.mode} ({st.controller}), drive {st.drive}"
                     + (" with fault flags" if st.drive_fault else "") + f", node {self.mode}"
                     + (", saturated" if st.saturated else ""),
                     {"controller_mode": st.mode, "node_mode": self.mode, "outer_index": st.outer_index,
                      "controller_state": st.controller, "drive_state": st.drive, "drive_fault": st.drive_fault,
                      "t_s": f"{st.t_s:.3f}", "saturated": st.saturated,
                      "saturated_states": c.saturated_states, "states": c.states,
                      "ref_missing": st.ref_missing, "extrapolated": getattr(st, "extrapolated", ""),
                      "f0hat_v_mps2": f"{st.f0hat_v_mps2:.4f}", "f0hat_w_radps2": f"{st.f0hat_w_radps2:.4f}"})
        link = self.host.diagnostics()
        bad = [k for k, v in link.items() if isinstance(v, int) and v > 0 and any(
            s in k for s in ("error", "trip", "timeout", "fault", "lost"))]
        state_text = " ".join(str(v) for k, v in link.items() if "state" in k)
        level = messages.ERROR if "FAULT" in state_text.upper() else messages.WARN if bad else messages.OK
        link_status = (f"{NODE_NAME}: link", level, ("counted: " + ", ".join(bad)) if bad else "ok", dict(link))
        refused = sum(c.paths_refused.values())
        cmds = (f"{NODE_NAME}: commands", messages.WARN if refused or c.cmd_vel_rejected else messages.OK,
                f"{c.paths_followed} paths followed, {refused} refused, {self.limiter.timeouts} cmd_vel timeouts",
                {"paths_received": c.paths_received, "paths_followed": c.paths_followed,
                 "paths_completed": c.paths_completed,
                 **{f"paths_refused.{k}": v for k, v in sorted(c.paths_refused.items())},
                 "last_refusal": self.last_refusal,
                 "cmd_vel_received": c.cmd_vel_received, "cmd_vel_unstamped_received": c.cmd_vel_unstamped_received,
                 "cmd_vel_rejected": c.cmd_vel_rejected, "cmd_vel_timeouts": self.limiter.timeouts,
                 "limiter_active_steps": self.limiter.limited_steps, "velocity_commands": c.velocity_commands})
        return [drive, link_status, cmds]

    def publish_diagnostics(self) -> None:
        t = self.now_s()
        msg = messages.diagnostics(t, self.diagnostic_statuses(), f"ddmr-hil {self.scenario.name}")
        self.pub_diag.publish(msg)
        if self.recorder is not None:
            self.recorder.ros(self.resolved["diagnostics"], msg, t)
        self.counters.diagnostics_published += 1

    # --- shutdown ----------------------------------------------------------------------------

    def stop_robot(self, spin_once: Callable[[float], None]) -> bool:
        """A controlled stop; keeps spinning (polling, publishing) until the robot is at rest
        or stop_timeout_s passes. True: it came to rest."""
        self._gen += 1
        self._path = None
        self.mode = "stopping"
        self.host.stop()
        deadline = time.monotonic() + self.cfg.stop_timeout_s
        still_since: float | None = None
        while time.monotonic() < deadline:
            spin_once(0.005)
            st = self.host.state
            if st is None:
                return True  # never heard of the controller: nothing is moving on our account
            at_rest = abs(st.v_mps) < 1e-3 and abs(st.w_radps) < 1e-3 and st.mode in ("idle", "velocity", "stopping")
            if at_rest:
                still_since = time.monotonic() if still_since is None else still_since
                if st.mode == "idle" or time.monotonic() - still_since > 0.2:
                    self.mode = "idle"
                    return True
            else:
                still_since = None
        return False

    def destroy(self) -> None:
        self._worker.shutdown(wait=False, cancel_futures=True)
        self.node.destroy_node()

    def odom_rate_hz(self) -> float:
        """Publication rate of odom over the run (from the publication times)."""
        c = self.counters
        if c.odom_published < 2 or c.odom_last_s <= c.odom_first_s:
            return 0.0
        return (c.odom_published - 1) / (c.odom_last_s - c.odom_first_s)
