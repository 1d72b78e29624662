"""hil.timing's realtime policy: what it changes, that it reports what the OS granted or
refused, and that everything comes back afterwards. No timing is asserted (the bench prints
the figures); the status line of `ddmr hil controller` is checked on a real run."""

from __future__ import annotations

import gc
import os
import sys
import threading
import uuid

import pytest

from hil.timing import PeriodRecorder, RealtimePolicy, realtime_section


def _sched() -> tuple[int, int]:
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


pytestmark = pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="no POSIX scheduling API")


def test_plain_changes_nothing() -> None:
    before = (_sched(), os.sched_getaffinity(0), gc.isenabled(), sys.getswitchinterval())
    with realtime_section(RealtimePolicy.plain()) as rep:
        assert (_sched(), os.sched_getaffinity(0), gc.isenabled(), sys.getswitchinterval()) == before
    assert rep.policy == "plain" and not rep.rt_priority_granted and not rep.gc_paused and not rep.pinned
    assert rep.rt_refused == ""  # nothing was asked for


def test_tuned_applies_and_restores() -> None:
    before = (_sched(), os.sched_getaffinity(0), gc.isenabled(), sys.getswitchinterval())
    with realtime_section(RealtimePolicy()) as rep:
        assert not gc.isenabled() and rep.gc_paused
        assert sys.getswitchinterval() == pytest.approx(1e-3)
        if rep.rt_priority_granted:
            assert _sched() == (os.SCHED_FIFO, 10) and rep.sched == "SCHED_FIFO 10"
            seen: list[tuple[int, int]] = []
            t = threading.Thread(target=lambda: seen.append(_sched()))  # threads inherit it
            t.start()
            t.join()
            assert seen == [(os.SCHED_FIFO, 10)]
        else:
            assert rep.rt_refused and rep.sched == "SCHED_OTHER"
        if len(before[1]) > 1:
            assert rep.pinned and os.sched_getaffinity(0) == {max(before[1])} and rep.cpu_affinity == [max(before[1])]
        assert "gc paused" in rep.line() and "spin 300 us" in rep.line()
    assert (_sched(), os.sched_getaffinity(0), gc.isenabled(), sys.getswitchinterval()) == before


def test_a_refused_priority_is_reported_not_raised() -> None:
    before = _sched()
    with realtime_section(RealtimePolicy(rt_priority=1000, pin=False)) as rep:  # outside 1..99: EINVAL
        assert _sched() == before
    assert not rep.rt_priority_granted and rep.rt_refused
    assert "SCHED_FIFO refused" in rep.line()


def test_period_error_stats() -> None:
    p = PeriodRecorder()
    for t in (0.0, 0.001, 0.0023, 0.0031):
        p.mark(t)
    e = p.error_stats(0.001)
    assert e.count == 3 and e.max_us == pytest.approx(300.0) and e.p50_us == pytest.approx(200.0)


def test_status_line_of_a_running_controller() -> None:
    from hil.bus import open_bus
    from hil.controller_node import ControllerNode, ControllerNodeConfig, make_node_controller
    from hil.nodestatus import StatusLine
    from hil.plant_node import PlantNode, PlantNodeConfig
    from sim.scenario import load_scenario

    sc = load_scenario("paper-a")
    vch = f"ddmr-status-{uuid.uuid4().hex[:8]}"
    pb, _ = open_bus("virtual", virtual_channel=vch)
    cb, _ = open_bus("virtual", virtual_channel=vch)
    try:
        plant = PlantNode(sc, pb, PlantNodeConfig(record=False))
        node = ControllerNode(sc, cb, make_node_controller("fixed", sc), ControllerNodeConfig(n_steps=200, record=False))
        line = StatusLine(node)
        assert line().startswith("INIT") and "step 0/200" in line()
        ps = threading.Event()
        t = threading.Thread(target=plant.run, args=(ps,))
        t.start()
        node.run(threading.Event())
        ps.set()
        t.join()
        text = line()
        # the last DriveStatus the node saw before its DISABLE
        assert "step 200/200" in text and "drive RUNNING" in text and "crc 0" in text and "counter 0" in text
        u_r = node.last_mv[0] / 1000.0
        assert f"u_r {u_r:+7.3f} V" in text
    finally:
        pb.shutdown()
        cb.shutdown()


@pytest.mark.realtime
@pytest.mark.parametrize("policy", [RealtimePolicy(), RealtimePolicy.plain()])
def test_realtime_run_reports_its_policy(policy: RealtimePolicy) -> None:
    from hil.runner import HilRunConfig, run_hil

    before = (_sched(), os.sched_getaffinity(0), gc.isenabled(), sys.getswitchinterval())
    s = run_hil(HilRunConfig(bus="virtual", mode="realtime", duration_s=0.3, inprocess_reference=False,
                             realtime=policy)).summary
    assert (_sched(), os.sched_getaffinity(0), gc.isenabled(), sys.getswitchinterval()) == before
    rt = s["realtime"]
    assert rt["policy"] == ("tuned" if policy.tuned else "plain") and rt["gc_paused"] == policy.tuned
    assert 0 <= s["period_error_p50_us"] <= s["period_error_p99_us"] <= s["period_error_max_us"]
    assert s["deadline_miss_pct"] == pytest.approx(100.0 * s["deadline_misses"] / s["steps"])
    lock = run_hil(HilRunConfig(bus="virtual", mode="lockstep", duration_s=0.05, inprocess_reference=False)).summary
    assert lock["realtime"] is None  # lockstep has no wall-clock loop to schedule
