"""The node's ROS parameters: one table (name, default, what it means), read into frozen
dataclasses. Pure Python: the CLI, the docs and the tests read it without ROS.

Names follow diff_drive_controller (Jazzy) where it has the same thing (`cmd_vel_timeout`,
`linear.x.has_velocity_limits`, ...); units are in the docs column (ROS parameter names
carry none there, so these keep its names).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields

from common.errors import ConfigError
from rosnode.limits import ChannelLimits, CommandLimits
from rosnode.path_timing import PathParams

MODES: tuple[str, ...] = ("realtime", "lockstep")
ParamValue = bool | int | float | str


@dataclass(frozen=True, kw_only=True)
class Topics:
    plan: str = "plan"  # nav_msgs/Path in
    cmd_vel: str = "cmd_vel"  # geometry_msgs/TwistStamped in
    cmd_vel_unstamped: str = "cmd_vel_unstamped"  # geometry_msgs/Twist in (teleop tools)
    odom: str = "odom"  # nav_msgs/Odometry out
    joint_states: str = "joint_states"  # sensor_msgs/JointState out
    diagnostics: str = "/diagnostics"  # diagnostic_msgs/DiagnosticArray out
    clock: str = "/clock"  # rosgraph_msgs/Clock out (publish_clock)


@dataclass(frozen=True, kw_only=True)
class NodeConfig:
    """Everything the node reads from its parameters."""

    scenario: str = "paper-a"
    bus: str = ""  # what the CLI opened (read-only, shown in diagnostics)
    mode: str = "realtime"
    poll_rate_hz: float = 250.0  # HostNode.poll() calls (the host needs >= 200 Hz)
    odom_rate_hz: float = 100.0  # odom + joint_states; at most one per controller state (outer rate)
    cmd_rate_hz: float = 50.0  # velocity mode: limiter steps and set_velocity() calls
    diagnostics_rate_hz: float = 2.0
    publish_clock: bool = False  # /clock from controller time (lockstep: on by default)
    odom_frame_id: str = "odom"
    base_frame_id: str = "base_link"
    left_wheel_joint: str = "left_wheel_joint"
    right_wheel_joint: str = "right_wheel_joint"
    stop_timeout_s: float = 3.0  # shutdown: how long to wait for the robot to come to rest
    topics: Topics = field(default_factory=Topics)
    limits: CommandLimits = field(default_factory=CommandLimits)
    path: PathParams = field(default_factory=PathParams)

    def validate(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("mode", self.mode, f"one of {', '.join(MODES)}")
        for name, lo, hi in (("poll_rate_hz", 200.0, 2000.0), ("odom_rate_hz", 50.0, 1000.0),
                             ("cmd_rate_hz", 10.0, 1000.0), ("diagnostics_rate_hz", 1.0, 10.0),
                             ("stop_timeout_s", 0.1, 60.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise ConfigError(name, v, f"a number in [{lo:g}, {hi:g}]")
        for name in ("odom_frame_id", "base_frame_id", "left_wheel_joint", "right_wheel_joint"):
            if not getattr(self, name):
                raise ConfigError(name, getattr(self, name), "a non-empty name")
        for f in fields(Topics):
            if not getattr(self.topics, f.name):
                raise ConfigError(f"{f.name}_topic", getattr(self.topics, f.name), "a non-empty topic name")
        self.limits.validate()
        self.path.validate()


def _channel_params(prefix: str) -> list[tuple[str, ParamValue, str]]:
    u = ("m/s", "m/s^2", "m/s^3") if prefix == "linear.x" else ("rad/s", "rad/s^2", "rad/s^3")
    out: list[tuple[str, ParamValue, str]] = []
    for kind, unit in zip(("velocity", "acceleration", "jerk"), u, strict=True):
        out.append((f"{prefix}.has_{kind}_limits", False, f"apply {prefix}'s {kind} limits"))
        out.append((f"{prefix}.max_{kind}", math.nan, f"[{unit}] upper {kind} limit (needed when has_{kind}_limits)"))
        out.append((f"{prefix}.min_{kind}", math.nan, f"[{unit}] lower {kind} limit; NaN: -max_{kind}"))
    return out


def parameter_table() -> list[tuple[str, ParamValue, str]]:
    """(name, default, meaning) of every ROS parameter the node declares, in docs order."""
    d = NodeConfig()
    t = Topics()
    p = PathParams()
    rows: list[tuple[str, ParamValue, str]] = [
        ("scenario", d.scenario, "the scenario (robot, plant, gains, rates): a shipped name or a .toml path; read-only"),
        ("bus", d.bus, "the CAN bus the CLI opened (read-only; set by `ddmr ros`)"),
        ("mode", d.mode, "realtime (wall clock) or lockstep (simulated time, /clock); read-only"),
        ("poll_rate_hz", d.poll_rate_hz, "[Hz] HostNode.poll() calls, 200-2000"),
        ("odom_rate_hz", d.odom_rate_hz, "[Hz] odom and joint_states, 50-1000 (at most one per controller state)"),
        ("cmd_rate_hz", d.cmd_rate_hz, "[Hz] velocity mode: limiter steps and commands to the controller, 10-1000"),
        ("diagnostics_rate_hz", d.diagnostics_rate_hz, "[Hz] diagnostics, 1-10"),
        ("publish_clock", d.publish_clock, "publish /clock from the controller's time (default: on in lockstep)"),
        ("odom_frame_id", d.odom_frame_id, "odom's header.frame_id; a Path must be in it"),
        ("base_frame_id", d.base_frame_id, "odom's child_frame_id (the axle midpoint)"),
        ("left_wheel_joint", d.left_wheel_joint, "joint_states name of the left wheel"),
        ("right_wheel_joint", d.right_wheel_joint, "joint_states name of the right wheel"),
        ("stop_timeout_s", d.stop_timeout_s, "[s] at shutdown, how long to wait for the robot to come to rest"),
        ("plan_topic", t.plan, "nav_msgs/Path subscription"),
        ("cmd_vel_topic", t.cmd_vel, "geometry_msgs/TwistStamped subscription"),
        ("cmd_vel_unstamped_topic", t.cmd_vel_unstamped, "geometry_msgs/Twist subscription (teleop tools)"),
        ("odom_topic", t.odom, "nav_msgs/Odometry publication"),
        ("joint_states_topic", t.joint_states, "sensor_msgs/JointState publication"),
        ("diagnostics_topic", t.diagnostics, "diagnostic_msgs/DiagnosticArray publication"),
        ("cmd_vel_timeout", d.limits.cmd_vel_timeout_s,
         "[s] a command older than this is replaced by zero (then limited: a controlled stop)"),
        *_channel_params("linear.x"),
        *_channel_params("angular.z"),
        ("path.v_max_mps", p.v_max_mps, "[m/s] path timing: top speed, 0.01-5"),
        ("path.a_max_mps2", p.a_max_mps2, "[m/s^2] path timing: acceleration, 0.01-20"),
        ("path.j_max_mps3", p.j_max_mps3, "[m/s^3] path timing: jerk, 0.01-1000"),
        ("path.a_lat_max_mps2", p.a_lat_max_mps2, "[m/s^2] path timing: lateral acceleration in corners, 0.01-20"),
        ("path.w_max_radps", p.w_max_radps, "[rad/s] path timing: yaw rate, 0.01-20"),
        ("path.corner_radius_m", p.corner_radius_m, "[m] corner blend radius, 0.01-100"),
        ("path.route_point", p.route_point, "which point the poses are for: axle (midpoint) or load (COM point)"),
        ("path.join_tolerance_m", p.join_tolerance_m,
         "[m] a path starting farther than this from the robot gets a straight lead-in leg"),
        ("path.max_heading_error_deg", p.max_heading_error_deg,
         "[deg] a path whose first leg points farther than this from the robot's heading is refused"),
        ("path.settle_s", p.settle_s, "[s] reference held at rest after the path's end"),
        ("path.max_duration_s", p.max_duration_s, "[s] longer paths are refused"),
    ]
    return rows


_CHANNEL_FIELDS = tuple(f.name for f in fields(ChannelLimits))


def config_from_params(values: Mapping[str, ParamValue]) -> NodeConfig:
    """A NodeConfig from parameter values by name (missing ones keep their defaults); validated."""
    d = NodeConfig()

    def get(name: str, default: ParamValue) -> ParamValue:
        return values.get(name, default)

    def num(name: str, default: float) -> float:
        v = get(name, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(name, v, "a number")
        return float(v)

    def text(name: str, default: str) -> str:
        v = get(name, default)
        if not isinstance(v, str):
            raise ConfigError(name, v, "a string")
        return v

    def flag(name: str, default: bool) -> bool:
        v = get(name, default)
        if not isinstance(v, bool):
            raise ConfigError(name, v, "true or false")
        return v

    def channel(prefix: str) -> ChannelLimits:
        kw: dict[str, float | bool] = {}
        for f in _CHANNEL_FIELDS:
            kw[f] = flag(f"{prefix}.{f}", False) if f.startswith("has_") else num(f"{prefix}.{f}", math.nan)
        return ChannelLimits(**kw)  # type: ignore[arg-type]

    t = Topics()
    p = PathParams()
    mode = text("mode", d.mode)
    cfg = NodeConfig(
        scenario=text("scenario", d.scenario), bus=text("bus", d.bus), mode=mode,
        poll_rate_hz=num("poll_rate_hz", d.poll_rate_hz), odom_rate_hz=num("odom_rate_hz", d.odom_rate_hz),
        cmd_rate_hz=num("cmd_rate_hz", d.cmd_rate_hz),
        diagnostics_rate_hz=num("diagnostics_rate_hz", d.diagnostics_rate_hz),
        publish_clock=flag("publish_clock", mode == "lockstep"),
        odom_frame_id=text("odom_frame_id", d.odom_frame_id), base_frame_id=text("base_frame_id", d.base_frame_id),
        left_wheel_joint=text("left_wheel_joint", d.left_wheel_joint),
        right_wheel_joint=text("right_wheel_joint", d.right_wheel_joint),
        stop_timeout_s=num("stop_timeout_s", d.stop_timeout_s),
        topics=Topics(**{f.name: text(f"{f.name}_topic", getattr(t, f.name)) for f in fields(Topics)
                         if f.name != "clock"}),
        limits=CommandLimits(linear=channel("linear.x"), angular=channel("angular.z"),
                             cmd_vel_timeout_s=num("cmd_vel_timeout", d.limits.cmd_vel_timeout_s)),
        path=PathParams(
            route_point=text("path.route_point", p.route_point),
            **{f.name: num(f"path.{f.name}", getattr(p, f.name)) for f in fields(PathParams) if f.name != "route_point"},
        ),
    )
    cfg.validate()
    return cfg


def _shown(v: ParamValue) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and math.isnan(v):
        return "NaN"
    return f"`{v}`" if isinstance(v, str) and v else ("(empty)" if v == "" else f"{v:g}" if isinstance(v, float) else str(v))


def parameter_rows() -> list[str]:
    """docs/ROS.md's parameter table rows (tests/rosnode/test_rosnode_config.py keeps them in step)."""
    rows = []
    for name, default, text in parameter_table():
        shown = "false (true in lockstep)" if name == "publish_clock" else _shown(default)
        rows.append(f"| `{name}` | {shown} | {text} |")
    return rows
