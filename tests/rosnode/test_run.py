"""rosnode.run end to end: a nav_msgs/Path sent to the node over ROS drives the whole HIL
loop on this machine (hil.host_loop.HostLoop: plant emulator + fixed-point controller on
the virtual bus, the node as their host), checked against the in-process run of the same
route (hil.runner.run_inprocess): within its figures in realtime, identical in lockstep.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from rospeer import ROS_SKIP, NodeThread, Peer, RecordingHost

from hil.host_loop import HostLoop
from hil.runner import run_inprocess
from rosnode.path_timing import PathParams, RobotPose, time_path
from sim.scenario import InitialState, load_scenario

pytestmark = [pytest.mark.ros, ROS_SKIP]


def _route_from(x: float, y: float, th: float) -> list[tuple[float, float]]:
    """1 m ahead, then 0.6 m to the left: one corner."""
    c, s = math.cos(th), math.sin(th)
    p1 = (x + 1.0 * c, y + 1.0 * s)
    return [(x, y), p1, (p1[0] - 0.6 * s, p1[1] + 0.6 * c)]


def _axle(sc: Any, x: float, y: float, th: float) -> tuple[float, float]:
    d, al = sc.load.d_m, sc.load.alpha_rad
    return x - d * math.cos(th + al), y - d * math.sin(th + al)


def _start(domain_id: int, sc: Any, host: Any, mode: str) -> NodeThread:
    return NodeThread(scenario=sc, host=host, overrides={"scenario": sc.name, "mode": mode, "bus": "virtual"},
                      duration_s=None, domain_id=domain_id)


@pytest.fixture
def peer(domain_id: int):  # type: ignore[no-untyped-def]
    p = Peer(domain_id)
    yield p
    p.close()


def test_a_path_over_ros_is_tracked_in_realtime_within_the_inprocess_figures(peer: Peer, domain_id: int) -> None:
    sc = load_scenario("warehouse-aisle")
    with HostLoop(sc, mode="realtime", duration_s=120.0) as loop:
        rec = RecordingHost(loop.host)
        nt = _start(domain_id, sc, rec, "realtime")
        try:
            peer.wait_matched()
            peer.spin_until(lambda: len(rec.states) > 20, 20.0, "the controller's states")
            st0 = rec.states[-1]
            assert st0.mode == "idle" and abs(st0.v_mps) < 1e-6  # stands still until a command
            pts = _route_from(*_axle(sc, st0.x_m, st0.y_m, st0.theta_rad), st0.theta_rad)
            peer.pub_path.publish(peer.path(pts))
            peer.spin_until(lambda: nt.node.counters.paths_completed == 1, 60.0, "the path to end")
            assert loop.running
        finally:
            summary = nt.join()
    assert summary.stopped_cleanly
    # the same route from the same pose, in process (no bus, no ROS)
    pose = RobotPose(x_m=st0.x_m, y_m=st0.y_m, theta_rad=st0.theta_rad)
    timed = time_path(pts, pose=pose, scenario=sc, params=PathParams())
    sc2 = replace(sc, trajectory=timed.trajectory, initial=InitialState(
        x_m=st0.x_m, y_m=st0.y_m, theta_rad=st0.theta_rad, v_mps=0.0, w_radps=0.0))
    n = sc.rates.inner_per_outer
    n_out = len(timed.samples)
    ref_run = run_inprocess(sc2, "fixed", n_out * n).controller
    (j0,) = rec.starts
    hil_err, in_err = [], []
    for st in rec.states:
        i = st.outer_index - j0
        if 0 <= i < n_out:
            r = timed.samples[i]
            hil_err.append(math.hypot(st.x_m - r.x_m, st.y_m - r.y_m))
            in_err.append(math.hypot(ref_run["x_odo_m"][n * i] - r.x_m, ref_run["y_odo_m"][n * i] - r.y_m))
    h, p = np.array(hil_err), np.array(in_err)
    assert len(h) > 0.8 * n_out  # the node saw (nearly) every state at the outer rate
    rms_h, rms_p = float(np.sqrt(np.mean(h**2))), float(np.sqrt(np.mean(p**2)))
    print(f"\nrealtime over ROS: tracking RMS {rms_h * 1e3:.2f} mm (in-process {rms_p * 1e3:.2f} mm), "
          f"max {h.max() * 1e3:.2f} mm over {len(h)} states; odom {summary.odom_rate_hz:.1f} Hz")
    # within the in-process figures: the 1 mm rounding of the state's pose, catch-up ticks
    assert rms_h < rms_p + 2e-3 and h.max() < p.max() + 5e-3
    # and over ROS: odom ends on the path's last pose (axle midpoint), one per controller state
    # (the rate is the loop's: 100 Hz on an idle machine, less where the emulator, the
    # controller and ROS share one busy process: 52-76 Hz measured here, docs/ROS.md)
    _, last = peer.odom[-1]
    assert math.hypot(last.pose.pose.position.x - pts[-1][0], last.pose.pose.position.y - pts[-1][1]) < 0.01
    assert summary.counters["odom_published"] >= 0.9 * summary.counters["states"]


def test_a_path_over_ros_in_lockstep_matches_the_inprocess_run_exactly(peer: Peer, domain_id: int) -> None:
    sc = load_scenario("warehouse-aisle")
    ini = sc.initial
    pts = _route_from(*_axle(sc, ini.x_m, ini.y_m, ini.theta_rad), ini.theta_rad)
    # paced as `ddmr ros --mode lockstep` runs it (1x real time): pacing only delays the feedback
    with HostLoop(sc, mode="lockstep", duration_s=120.0, real_time_factor=1.0) as loop:
        rec = RecordingHost(loop.host)
        nt = _start(domain_id, sc, rec, "lockstep")
        try:
            peer.wait_matched()
            peer.pub_path.publish(peer.path(pts))  # before any state: time starts with it
            peer.spin_until(lambda: nt.node.counters.paths_completed == 1, 120.0, "the path to end")
        finally:
            summary = nt.join()
    assert rec.starts == [0] and summary.stopped_cleanly
    timed = time_path(pts, pose=RobotPose(x_m=ini.x_m, y_m=ini.y_m, theta_rad=ini.theta_rad), scenario=sc,
                      params=PathParams())
    n = sc.rates.inner_per_outer
    n_out = len(timed.samples)
    ref = run_inprocess(replace(sc, trajectory=timed.trajectory), "fixed", n_out * n).controller
    cpr = int(sc.drive.encoder_cpr)
    seen = [st for st in rec.states if 0 < st.outer_index < n_out]
    assert len(seen) > 50
    # the wheel counts of every state the node read, against the in-process run's counts at
    # that outer tick: exactly equal (as changes from tick 0's, both unwrapped)
    hil_counts = np.array([(round(st.wheel_pos_r_rad * cpr / (2 * math.pi)),
                            round(st.wheel_pos_l_rad * cpr / (2 * math.pi))) for st in seen])
    idx = np.array([st.outer_index for st in seen])
    matches = []
    for off in range(n):  # which inner step of the outer tick the state reports
        k = idx * n + off
        k0 = seen[0].outer_index * n + off
        ref_counts = np.stack([ref["enc_r"][k] - ref["enc_r"][k0], ref["enc_l"][k] - ref["enc_l"][k0]], axis=1)
        if np.array_equal(hil_counts - hil_counts[0], ref_counts.astype(np.int64)):
            matches.append(off)
    assert matches, "no alignment of the HIL run's wheel counts with the in-process run's"
    # the pose on the wire is the controller's odometry in mm: equal to the in-process one's rounding
    k = idx * n + matches[0]
    assert np.abs(np.array([st.x_m for st in seen]) - ref["x_odo_m"][k]).max() <= 0.5e-3 + 1e-9
    assert np.abs(np.array([st.y_m for st in seen]) - ref["y_odo_m"][k]).max() <= 0.5e-3 + 1e-9
    # and /clock carried the controller's time (outer ticks)
    clocks = [c.clock.sec + c.clock.nanosec * 1e-9 for c in peer.clock]
    assert clocks and all(abs(t * sc.rates.outer_hz - round(t * sc.rates.outer_hz)) < 1e-6 for t in clocks)
    print(f"\nlockstep over ROS: {len(seen)} states equal to the in-process run (inner offset {matches}); "
          f"{len(clocks)} /clock messages; {summary.wall_time_s:.1f} s wall")
