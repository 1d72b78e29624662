"""rosnode.path_timing: a Path's poses timed by the project's route code (no ROS needed)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from rosnode.path_timing import (
    PathParams,
    PathRefused,
    RobotPose,
    check_points,
    outer_samples,
    route_point_of,
    time_path,
)
from sim.reference import build_reference
from sim.route import RouteLimits, path_route
from sim.scenario import MAX_WAYPOINTS, TrajectorySpec, load_scenario

SC = load_scenario("paper-a")
D, AL = SC.load.d_m, SC.load.alpha_rad
AT_ORIGIN = RobotPose(x_m=D * math.cos(AL), y_m=D * math.sin(AL), theta_rad=0.0)  # axle midpoint at (0, 0)
PTS = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))


def test_samples_are_the_scenario_reference_at_every_outer_tick() -> None:
    p = PathParams()
    tp = time_path(PTS, pose=AT_ORIGIN, scenario=SC, params=p)
    assert not tp.lead_in and tp.waypoints == PTS
    # the same trajectory written in a scenario file: the sim's own reference, every N-th inner tick
    lim = RouteLimits(v_max_mps=p.v_max_mps, a_max_mps2=p.a_max_mps2, j_max_mps3=p.j_max_mps3,
                      a_lat_max_mps2=p.a_lat_max_mps2, w_max_radps=p.w_max_radps)
    route = path_route(PTS, lim, p.corner_radius_m, "axle", D, AL, "t")
    spec = TrajectorySpec(kind="path", x0_m=route.x0_m, y0_m=route.y0_m, theta0_rad=route.theta0_rad, route=route)
    n = SC.rates.inner_per_outer
    n_outer = len(tp.samples) - 1
    ref = build_reference(replace(SC, trajectory=spec), n_outer * n)
    assert list(tp.samples) == [ref.sample(k * n) for k in range(n_outer + 1)]
    # the whole route plus the settle time, at the outer rate; at rest at both ends
    assert n_outer == math.ceil((tp.duration_s + p.settle_s) * SC.rates.outer_hz - 1e-9)
    assert tp.samples[0].v_mps == 0.0 and tp.samples[-1].v_mps == 0.0
    # the reference's COM point starts where the robot's is
    assert (tp.samples[0].x_m, tp.samples[0].y_m) == pytest.approx((AT_ORIGIN.x_m, AT_ORIGIN.y_m), abs=1e-12)


def test_a_path_starting_away_from_the_robot_gets_a_lead_in() -> None:
    far = RobotPose(x_m=AT_ORIGIN.x_m - 0.5, y_m=AT_ORIGIN.y_m, theta_rad=0.0)
    tp = time_path(PTS, pose=far, scenario=SC, params=PathParams())
    assert tp.lead_in
    assert tp.waypoints[0] == pytest.approx((-0.5, 0.0)) and tp.waypoints[1:] == PTS
    assert tp.length_m == pytest.approx(time_path(PTS, pose=AT_ORIGIN, scenario=SC, params=PathParams()).length_m
                                        + 0.5, abs=1e-6)
    near = RobotPose(x_m=AT_ORIGIN.x_m - 0.04, y_m=AT_ORIGIN.y_m, theta_rad=0.0)
    assert not time_path(PTS, pose=near, scenario=SC, params=PathParams()).lead_in  # within join_tolerance_m


def test_route_point_is_the_axle_midpoint_or_the_com_point() -> None:
    assert route_point_of(AT_ORIGIN, SC, "axle") == pytest.approx((0.0, 0.0), abs=1e-12)
    assert route_point_of(AT_ORIGIN, SC, "load") == (AT_ORIGIN.x_m, AT_ORIGIN.y_m)


def test_a_path_behind_the_robot_is_refused() -> None:
    facing_away = RobotPose(x_m=D * math.cos(math.pi + AL), y_m=D * math.sin(math.pi + AL), theta_rad=math.pi)
    with pytest.raises(PathRefused) as ei:
        time_path(PTS, pose=facing_away, scenario=SC, params=PathParams())
    assert ei.value.reason == "start_heading"


@pytest.mark.parametrize(("points", "frame", "reason"), [
    ([(0.0, 0.0)], "odom", "too_few_poses"),
    ([], "odom", "too_few_poses"),
    ([(0.0, 0.0), (math.nan, 1.0)], "odom", "not_finite"),
    ([(0.0, 0.0), (math.inf, 1.0)], "odom", "not_finite"),
    ([(0.0, 0.0), (2e4, 1.0)], "odom", "out_of_range"),
    ([(0.0, 0.0), (1.0, 0.0), (1.0, 0.0)], "odom", "repeated_point"),
    ([(0.0, 0.0), (1.0, 0.0)], "map", "wrong_frame"),
    ([(0.0, 0.0), (1.0, 0.0)], "", "wrong_frame"),
    ([(float(i), 0.0) for i in range(MAX_WAYPOINTS + 1)], "odom", "too_many_poses"),
])
def test_bad_paths_are_refused_with_a_reason(points: list[tuple[float, float]], frame: str, reason: str) -> None:
    with pytest.raises(PathRefused) as ei:
        check_points(points, frame, "odom")
    assert ei.value.reason == reason


def test_a_pose_in_another_frame_is_refused() -> None:
    with pytest.raises(PathRefused) as ei:
        check_points([(0.0, 0.0), (1.0, 0.0)], "odom", "odom", ["odom", "map"])
    assert ei.value.reason == "wrong_frame" and "poses[1]" in ei.value.detail
    assert check_points([(0.0, 0.0), (1.0, 0.0)], "odom", "odom", ["", "odom"]) == ((0.0, 0.0), (1.0, 0.0))


def test_what_the_route_code_refuses_is_a_refusal() -> None:
    hairpin = ((0.0, 0.0), (1.0, 0.0), (0.0, 0.01))  # a ~179 degree corner
    with pytest.raises(PathRefused) as ei:
        time_path(hairpin, pose=AT_ORIGIN, scenario=SC, params=PathParams())
    assert ei.value.reason == "route" and "points_m[1]" in ei.value.detail
    tight = ((0.0, 0.0), (0.05, 0.0), (0.05, 0.05))  # legs too short for the corner blend
    with pytest.raises(PathRefused) as ei:
        time_path(tight, pose=AT_ORIGIN, scenario=SC, params=PathParams())
    assert ei.value.reason == "route"


def test_too_long_a_path_is_refused() -> None:
    with pytest.raises(PathRefused) as ei:
        time_path(((0.0, 0.0), (50.0, 0.0)), pose=AT_ORIGIN, scenario=SC,
                  params=PathParams(v_max_mps=0.05, max_duration_s=10.0))
    assert ei.value.reason == "too_long"


def test_outer_samples_count() -> None:
    assert len(outer_samples(SC, 0.5)) == 51


def test_params_validated() -> None:
    from common.errors import ConfigError

    with pytest.raises(ConfigError) as ei:
        PathParams(v_max_mps=0.0).validate()
    assert ei.value.field == "path.v_max_mps"
    with pytest.raises(ConfigError) as ei:
        PathParams(route_point="wheel").validate()
    assert ei.value.field == "path.route_point"
