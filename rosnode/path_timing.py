"""nav_msgs/Path -> reference samples at the outer rate, with the project's own route code.

A Path's poses are taken as waypoints (positions only: the route code makes its own
headings from the legs, as for a scenario's `kind = "path"`), blended and timed by
`sim.route.path_route` under the node's `path.*` limits, and integrated by
`sim.reference.build_reference` exactly as a scenario with that trajectory would be; one
sample per outer tick goes to the controller (`HostNode.follow`). The controller reads
its reference only on outer ticks, so these are the very samples an in-process run of the
same scenario uses.

Where the path starts (docs/ROS.md "Paths"):
- its first pose within `join_tolerance_m` of the robot's route point (the axle midpoint
  for route_point "axle", the COM point for "load"): the path is used as given; the
  controller takes up the small offset as it takes up a scenario's initial error;
- farther: the robot's current point is put in front as a new first waypoint, so the
  reference first drives a straight lead-in leg from where the robot is to the path's
  start (its corner at the old first pose is blended like any other);
- the first leg pointing more than `max_heading_error_deg` away from the robot's heading
  (a path that starts behind the robot): refused.

Refusals (`PathRefused`, a short `reason` the node counts in its diagnostics): fewer than
2 poses, more than sim.scenario.MAX_WAYPOINTS, a non-finite or out-of-range coordinate,
a frame other than the odom frame, two consecutive poses closer than MIN_SPACING_M, and
whatever the route code refuses (a corner too sharp or too tight for its legs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from common.errors import ConfigError
from sim.controller_api import RefSample
from sim.reference import build_reference
from sim.route import J_MAX_DEFAULT_MPS3, ROUTE_POINTS, Route, RouteLimits, path_route
from sim.scenario import MAX_WAYPOINTS, Scenario, TrajectorySpec

MIN_SPACING_M = 1e-6  # the route code's own minimum leg (sim.route.build_path)
# the reference crosses the bus as Q11.20 (hil.host_node.REF_COORD_MAX_M: +/-2048 m); the
# margin leaves room for the COM offset and a lead-in leg
MAX_COORD_M = 2000.0


class PathRefused(Exception):
    """A Path the node will not follow; `reason` is the diagnostics counter's key."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True, kw_only=True)
class PathParams:
    """ROS parameters `path.*`: the route limits and the start rule."""

    v_max_mps: float = 0.5
    a_max_mps2: float = 0.5
    j_max_mps3: float = J_MAX_DEFAULT_MPS3
    a_lat_max_mps2: float = 0.5
    w_max_radps: float = 1.5
    corner_radius_m: float = 0.2
    route_point: str = "axle"
    join_tolerance_m: float = 0.05
    max_heading_error_deg: float = 90.0
    settle_s: float = 1.0  # reference held at the end (at rest) so the controller converges
    max_duration_s: float = 600.0

    def validate(self) -> None:
        # the same ranges as a scenario file's [trajectory] (sim.scenario._parse_trajectory)
        for name, lo, hi in (("v_max_mps", 0.01, 5.0), ("a_max_mps2", 0.01, 20.0), ("j_max_mps3", 0.01, 1000.0),
                             ("a_lat_max_mps2", 0.01, 20.0), ("w_max_radps", 0.01, 20.0),
                             ("corner_radius_m", 0.01, 100.0), ("join_tolerance_m", 0.0, 10.0),
                             ("max_heading_error_deg", 0.0, 180.0), ("settle_s", 0.0, 60.0),
                             ("max_duration_s", 1.0, 3600.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise ConfigError(f"path.{name}", v, f"a number in [{lo:g}, {hi:g}]")
        if self.route_point not in ROUTE_POINTS:
            raise ConfigError("path.route_point", self.route_point, f"one of {', '.join(ROUTE_POINTS)}")

    def route_limits(self) -> RouteLimits:
        return RouteLimits(v_max_mps=self.v_max_mps, a_max_mps2=self.a_max_mps2, j_max_mps3=self.j_max_mps3,
                           a_lat_max_mps2=self.a_lat_max_mps2, w_max_radps=self.w_max_radps)


@dataclass(frozen=True, kw_only=True)
class RobotPose:
    """The robot's COM-point pose as the controller reports it (RobotState x, y, theta)."""

    x_m: float
    y_m: float
    theta_rad: float


@dataclass(frozen=True, kw_only=True)
class TimedPath:
    """A Path made ready for the controller."""

    samples: tuple[RefSample, ...]  # one per outer tick from the start, the last ones at rest
    trajectory: TrajectorySpec  # as a scenario file with these waypoints would give it
    waypoints: tuple[tuple[float, float], ...]  # what was timed (with the lead-in, if any)
    lead_in: bool  # the robot's point was put in front of the path
    duration_s: float  # the route's own duration (without settle_s)
    length_m: float


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def route_point_of(pose: RobotPose, scenario: Scenario, route_point: str) -> tuple[float, float]:
    """The robot's point the waypoints are for: the axle midpoint P_o (COM minus the load
    offset, sim.route.axle_start inverted) or, for "load", the COM point itself."""
    d, al = scenario.load.d_m, scenario.load.alpha_rad
    if route_point == "load" and d >= 1e-9:
        return pose.x_m, pose.y_m
    return pose.x_m - d * math.cos(pose.theta_rad + al), pose.y_m - d * math.sin(pose.theta_rad + al)


def check_points(points: Sequence[tuple[float, float]], frame_id: str, odom_frame: str,
                 pose_frames: Sequence[str] = ()) -> tuple[tuple[float, float], ...]:
    """The waypoints of a Path, or PathRefused (before any route arithmetic)."""
    if frame_id != odom_frame:
        raise PathRefused("wrong_frame", f"header.frame_id {frame_id!r}, not the odom frame {odom_frame!r}")
    for i, f in enumerate(pose_frames):
        if f not in ("", odom_frame):
            raise PathRefused("wrong_frame", f"poses[{i}].header.frame_id {f!r}, not the odom frame {odom_frame!r}")
    if len(points) < 2:
        raise PathRefused("too_few_poses", f"{len(points)} pose(s); a path needs at least 2")
    if len(points) > MAX_WAYPOINTS:
        raise PathRefused("too_many_poses", f"{len(points)} poses; at most {MAX_WAYPOINTS}")
    out: list[tuple[float, float]] = []
    for i, (x, y) in enumerate(points):
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PathRefused("not_finite", f"poses[{i}] at ({x}, {y})")
        if abs(x) > MAX_COORD_M or abs(y) > MAX_COORD_M:
            raise PathRefused("out_of_range", f"poses[{i}] at ({x}, {y}); coordinates within +/-{MAX_COORD_M:g} m")
        if out and math.hypot(x - out[-1][0], y - out[-1][1]) < MIN_SPACING_M:
            raise PathRefused("repeated_point", f"poses[{i}] repeats poses[{i - 1}] at ({x}, {y})")
        out.append((float(x), float(y)))
    return tuple(out)


def time_path(points: Sequence[tuple[float, float]], *, pose: RobotPose, scenario: Scenario,
              params: PathParams) -> TimedPath:
    """Checked waypoints (check_points) from the robot's pose -> the outer-rate samples."""
    pts = tuple(points)
    here = route_point_of(pose, scenario, params.route_point)
    lead_in = math.hypot(pts[0][0] - here[0], pts[0][1] - here[1]) > max(params.join_tolerance_m, MIN_SPACING_M)
    if lead_in:
        pts = (here, *pts)
        if len(pts) > MAX_WAYPOINTS:
            raise PathRefused("too_many_poses", f"{len(pts)} waypoints with the lead-in; at most {MAX_WAYPOINTS}")
    heading = math.atan2(pts[1][1] - pts[0][1], pts[1][0] - pts[0][0])
    err = abs(_wrap(heading - pose.theta_rad))
    if err > math.radians(params.max_heading_error_deg):
        raise PathRefused("start_heading", f"the path leaves at {math.degrees(heading):.1f} deg, the robot heads "
                                           f"{math.degrees(pose.theta_rad):.1f} deg ({math.degrees(err):.1f} deg "
                                           f"apart; at most path.max_heading_error_deg = "
                                           f"{params.max_heading_error_deg:g})")
    lim = params.route_limits()
    try:
        route: Route = path_route(pts, lim, params.corner_radius_m, params.route_point,
                                  scenario.load.d_m, scenario.load.alpha_rad, "plan")
    except ConfigError as exc:  # the route code names the waypoint and says what fits
        raise PathRefused("route", str(exc)) from None
    dur = route.table.duration_s
    if dur > params.max_duration_s:
        raise PathRefused("too_long", f"the route takes {dur:.1f} s; at most path.max_duration_s = "
                                      f"{params.max_duration_s:g}")
    spec = TrajectorySpec(kind="path", x0_m=route.x0_m, y0_m=route.y0_m, theta0_rad=route.theta0_rad,
                          points_m=pts, corner_radius_m=params.corner_radius_m, route_point=params.route_point,
                          route=route, v_max_mps=lim.v_max_mps, a_max_mps2=lim.a_max_mps2,
                          j_max_mps3=lim.j_max_mps3, a_lat_max_mps2=lim.a_lat_max_mps2,
                          w_max_radps=lim.w_max_radps)
    samples = outer_samples(replace(scenario, trajectory=spec), dur + params.settle_s)
    return TimedPath(samples=samples, trajectory=spec, waypoints=pts, lead_in=lead_in, duration_s=dur,
                     length_m=route.table.length_m)


def outer_samples(scenario: Scenario, duration_s: float) -> tuple[RefSample, ...]:
    """The scenario's reference (sim.reference.build_reference, inner rate) at every outer
    tick k N, k = 0 .. ceil(duration_s / outer period)."""
    n = scenario.rates.inner_per_outer
    n_outer = max(1, math.ceil(duration_s * scenario.rates.outer_hz - 1e-9))
    ref = build_reference(scenario, n_outer * n)
    return tuple(ref.sample(k * n) for k in range(n_outer + 1))
