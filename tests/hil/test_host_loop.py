"""hil.host_loop: the robot on this machine driven by a host of the caller's (what `ddmr ros`
runs without a board): a route followed from wherever the robot stands, then a controlled
stop on leaving."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import pytest

from common.errors import ConfigError
from hil.host_loop import HostLoop
from hil.runner import reference_samples, run_inprocess
from sim.scenario import load_scenario


@pytest.mark.realtime
def test_a_route_from_the_host_is_followed_and_leaving_stops_the_robot() -> None:
    sc = load_scenario("figure8")
    refs = reference_samples(sc, 4000)
    ref_run = run_inprocess(sc, "fixed", 4000).controller  # the same route from the same start, no bus
    inproc = [math.hypot(ref_run["x_odo_m"][10 * i] - r.x_m, ref_run["y_odo_m"][10 * i] - r.y_m)
              for i, r in enumerate(refs[:400])]
    with HostLoop(sc, mode="realtime", duration_s=60.0) as loop:
        host = loop.host
        while host.state is None or host.state.outer_index < 20:  # stands still, enabled, until a route comes
            host.poll(0.005)
        assert host.state.mode == "idle"
        j0 = host.follow(refs)
        assert j0 >= 20
        errs: list[float] = []
        seen = -1
        while host.state.outer_index < j0 + 400:
            host.poll(0.005)
            st = host.state
            if st.outer_index != seen and j0 <= st.outer_index < j0 + 400:
                seen = st.outer_index
                r = refs[st.outer_index - j0]
                errs.append(math.hypot(st.x_m - r.x_m, st.y_m - r.y_m) - inproc[st.outer_index - j0])
            assert loop.running
        assert host.state.mode == "trajectory"
        # the odometry's distance to the reference, minus the in-process run's at the same
        # outer tick of the route: within 5 mm over the last 2 s (realtime on a loaded host:
        # catch-up ticks and the 1 mm rounding of the state's pose)
        assert len(errs) > 300 and max(abs(e) for e in errs[-200:]) < 0.005, errs[-200:]
        node = loop.node
    assert node.stats.ref_mode == "IDLE" and node.stats.ref_stops == 1  # the controlled stop on leaving
    assert node.stats.end_reason == "stopped"


def test_only_fixed_point_controllers_and_sane_durations() -> None:
    sc = load_scenario("paper-a")
    with pytest.raises(ConfigError) as exc:
        HostLoop(sc, controller="float")
    assert exc.value.field == "controller"
    with pytest.raises(ConfigError) as exc:
        HostLoop(sc, duration_s=0.0)
    assert exc.value.field == "duration_s"


def _controller_time_against_wall(loop: HostLoop, sc: Any, span_s: float) -> tuple[float, float]:
    """(controller seconds, wall seconds) over `span_s` of controller time of a followed route."""
    host = loop.host
    host.follow(reference_samples(sc, 4000))
    while host.state is None:
        host.poll(0.002)
    t0_ctl, t0_wall = host.state.t_s, time.monotonic()
    while host.state.t_s < t0_ctl + span_s:
        host.poll(0.002)
        assert loop.running
    return host.state.t_s - t0_ctl, time.monotonic() - t0_wall


def test_a_paced_lockstep_loop_never_runs_ahead_of_its_real_time_factor() -> None:
    """HostLoop(real_time_factor=0.5): the plant holds each sample's feedback until the wall
    clock has caught up, so 0.4 s of controller time takes at least 0.8 s (a loaded host
    only makes it longer; unpaced it took 0.12 s here)."""
    sc = load_scenario("paper-a")
    with HostLoop(sc, mode="lockstep", duration_s=60.0, real_time_factor=0.5) as loop:
        ctl_s, wall_s = _controller_time_against_wall(loop, sc, 0.4)
    assert ctl_s >= 0.4 and wall_s >= ctl_s / 0.5 - 0.011, (ctl_s, wall_s)  # 0.011: one state's poll and a tick


def test_real_time_factors_out_of_range_are_refused() -> None:
    sc = load_scenario("paper-a")
    for bad in (-1.0, 0.001, 1000.0, float("nan")):
        with pytest.raises(ConfigError) as exc:
            HostLoop(sc, mode="lockstep", real_time_factor=bad)
        assert exc.value.field == "real_time_factor" and "0 (as fast as the loop goes)" in exc.value.allowed
    # 0.05 at a 100 Hz inner rate would hold each sample 0.2 s: past what a lockstep controller
    # takes for a stalled drive
    slow = dataclasses.replace(sc, rates=dataclasses.replace(sc.rates, inner_hz=100, outer_hz=100))
    with pytest.raises(ConfigError) as exc:
        HostLoop(slow, mode="lockstep", real_time_factor=0.05)
    assert exc.value.field == "real_time_factor" and "at least 0.1" in exc.value.allowed
    HostLoop(slow, mode="lockstep", real_time_factor=0.1)  # 0.1 s a sample: taken (not started)
