"""The reference and state streams (hil.host_node, the controller node's firmware_model.refstream):
whole HIL runs on python-can's virtual bus with the reference coming from a third node, and a
host of the test's own driving a real plant emulator and controller node."""

from __future__ import annotations

import contextlib
import math
import threading
import time
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from common.errors import ConfigError
from hil.bus import host_filters, open_bus
from hil.controller_node import ControllerNode, ControllerNodeConfig, make_node_controller
from hil.host_node import LEAD_TICKS, HostNode, quantise_sample
from hil.plant_node import PlantNode, PlantNodeConfig
from hil.runner import (
    HilRunConfig,
    NodeRecords,
    compare_sequences,
    reference_samples,
    run_hil,
    run_inprocess,
)
from protocol.codec import FaultFlag
from sim.controller_api import RefSample
from sim.scenario import load_scenario


@pytest.mark.parametrize("controller", ["fixed", "c"])
def test_a_lockstep_run_with_the_hosts_reference_is_the_inprocess_run(controller: str) -> None:
    res = run_hil(HilRunConfig(scenario="figure8", bus="virtual", mode="lockstep", duration_s=1.5,
                               controller=controller, reference="host"))
    s = res.summary
    assert s["matches_inprocess"] is True and s["first_mismatch_step"] is None
    assert s["reference"] == "host"
    cs = s["controller_stats"]
    assert cs["ref_samples"] == 150 and cs["ref_missing"] == 0 and cs["ref_late"] == 0
    assert cs["state_frames"] == 4 * 150
    host = s["reference_host"]
    assert host["states"] == 150 and host["last_outer_index"] == 149 and host["rx_rejected"] == 0


def test_the_scenario_reference_run_sends_no_stream_frame() -> None:
    s = run_hil(HilRunConfig(scenario="paper-a", bus="virtual", mode="lockstep", duration_s=0.3)).summary
    assert s["reference"] == "scenario" and s["reference_host"] is None
    assert s["controller_stats"]["state_frames"] == 0


def test_only_fixed_point_controllers_take_the_hosts_reference() -> None:
    with pytest.raises(ConfigError) as exc:
        HilRunConfig(scenario="paper-a", controller="float", reference="host").validate()
    assert exc.value.field == "reference" and "fixed, c" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        HilRunConfig(scenario="paper-a", reference="planner").validate()
    assert exc.value.field == "reference"
    with pytest.raises(ConfigError) as exc:
        ControllerNodeConfig(reference="nowhere").validate()
    assert exc.value.field == "controller.reference"


def test_the_quantised_words_give_back_the_floats_the_controller_quantises() -> None:
    """The node hands the controller floats made from the words; its quantiser must return
    the words exactly, or the run could not be bit-exact."""
    rng = np.random.default_rng(7)
    for _ in range(2000):
        ref = RefSample(x_m=float(rng.uniform(-900, 900)), y_m=float(rng.uniform(-900, 900)),
                        theta_rad=float(rng.uniform(-40, 40)), v_mps=float(rng.uniform(-3, 3)),
                        w_radps=float(rng.uniform(-9, 9)))
        w = quantise_sample(ref)
        th = w[2] & 0xFFFFFFFF
        back = RefSample(x_m=math.ldexp(w[0], -20), y_m=math.ldexp(w[1], -20),
                         theta_rad=(th - (1 << 32) if th >> 31 else th) * (2.0 * math.pi / 4294967296.0),
                         v_mps=math.ldexp(w[3], -24), w_radps=math.ldexp(w[4], -24))
        assert quantise_sample(back) == w


@contextlib.contextmanager
def robot(mode: str, *, n_steps: int, await_reference: bool | None = None,
          scenario: str = "paper-a") -> Iterator[tuple[HostNode, ControllerNode, PlantNode]]:
    """A plant emulator and a controller node taking the host's reference, each in a thread
    on one virtual channel, and the test's own HostNode (connected)."""
    ch = f"hn-{uuid.uuid4().hex[:8]}"
    sc = load_scenario(scenario)
    buses = [open_bus("virtual", virtual_channel=ch)[0] for _ in range(2)]
    host_bus, _ = open_bus("virtual", virtual_channel=ch, can_filters=host_filters())
    plant = PlantNode(sc, buses[0], PlantNodeConfig(mode=mode))
    node = ControllerNode(sc, buses[1], make_node_controller("fixed", sc), ControllerNodeConfig(
        mode=mode, n_steps=n_steps, reference="host", await_reference=await_reference, startup_timeout_s=30.0))
    stop, plant_stop = threading.Event(), threading.Event()
    threads = [threading.Thread(target=plant.run, args=(plant_stop,), daemon=True),
               threading.Thread(target=node.run, args=(stop,), daemon=True)]
    for t in threads:
        t.start()
    try:
        host = HostNode(host_bus, sc)
        host.connect(timeout_s=10.0)
        yield host, node, plant
    finally:
        stop.set()
        threads[1].join(timeout=10.0)
        plant_stop.set()
        threads[0].join(timeout=10.0)
        for b in (*buses, host_bus):
            b.shutdown()


def _poll_until(host: HostNode, cond: object, timeout_s: float) -> None:
    t_end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < t_end:  # type: ignore[operator]
        host.poll(0.005)


def test_another_reference_from_the_host_gives_another_run() -> None:
    """The controller really runs on the host's samples: a reference 5 cm to the side makes
    different voltages from the in-process run's (the unshifted one gives the same: the
    lockstep run test above)."""
    n = 400
    sc = load_scenario("paper-a")
    refs = reference_samples(sc, n)
    shifted = [RefSample(x_m=r.x_m, y_m=r.y_m + 0.05, theta_rad=r.theta_rad, v_mps=r.v_mps, w_radps=r.w_radps)
               for r in refs]
    ref = run_inprocess(sc, "fixed", n)
    with robot("lockstep", n_steps=n) as (host, node, plant):
        host.follow(shifted, start_outer=0)
        _poll_until(host, lambda: node.stats.steps >= n, 60.0)
        assert node.stats.steps == n
    rec = NodeRecords(plant=plant.record_arrays(), controller=node.record_arrays(), plant_stats={}, controller_stats={})
    same, first = compare_sequences(rec, ref, n)
    assert not same and first is not None and first >= 0
    assert node.stats.ref_samples == n // 10


@pytest.mark.realtime
def test_velocity_mode_drives_the_robot_and_stop_brings_it_to_rest() -> None:
    with robot("realtime", n_steps=6000, await_reference=False) as (host, node, _plant):
        _poll_until(host, lambda: host.state is not None and host.state.outer_index >= 5, 10.0)
        st0 = host.state
        assert st0 is not None and st0.mode == "idle"
        host.set_velocity(0.3, 0.0)
        _poll_until(host, lambda: host.state is not None and host.state.outer_index >= st0.outer_index + 100, 20.0)
        st = host.state
        assert st is not None and st.mode == "velocity"
        assert math.hypot(st.x_m - st0.x_m, st.y_m - st0.y_m) > 0.1  # ~0.25 m in 1 s (ramp of 0.3 s)
        assert st.v_mps > 0.15
        host.stop()
        _poll_until(host, lambda: host.state is not None and host.state.mode == "idle", 20.0)
        assert host.state is not None and host.state.mode == "idle"
        end = host.state
        _poll_until(host, lambda: host.state is not None and host.state.outer_index >= end.outer_index + 30, 10.0)
        assert abs(host.state.v_mps) < 0.05  # at rest
        assert node.stats.ref_stops >= 1


def test_the_state_stream_reports_a_drive_fault_at_the_outer_rate() -> None:
    """StateEso's ctrl_state / drive_state / drive_fault: running, then a hardware fault the
    drive raises (an over-current cause on its board) reaches the host in the state stream."""
    with robot("realtime", n_steps=8000, await_reference=False) as (host, node, plant):
        host.set_velocity(0.1, 0.0)
        _poll_until(host, lambda: host.state is not None and host.state.mode == "velocity"
                    and host.state.drive == "running", 20.0)
        st = host.state
        assert st is not None and (st.controller, st.drive, st.drive_fault) == ("running", "running", False)
        plant.set_fault_causes(int(FaultFlag.OVERCURRENT))
        _poll_until(host, lambda: host.state is not None and host.state.drive_fault, 20.0)
        st = host.state
        assert st is not None and st.drive == "fault" and st.drive_fault
        assert node.stats.drive_fault_flags & FaultFlag.OVERCURRENT


@pytest.mark.realtime
def test_a_stream_that_stops_ends_in_a_controlled_stop() -> None:
    sc = load_scenario("paper-a")
    with robot("realtime", n_steps=8000, await_reference=True) as (host, node, _plant):
        host.follow(reference_samples(sc, 1000)[:100], start_outer=0)  # 1 s of the route, then silence
        _poll_until(host, lambda: host.state is not None and host.state.mode == "stopping", 20.0)
        assert host.state is not None and host.state.mode == "stopping" and host.state.extrapolated
        _poll_until(host, lambda: host.state is not None and host.state.mode == "idle", 20.0)
        assert host.state is not None and host.state.mode == "idle"
        assert node.stats.ref_missing >= 10 and node.stats.ref_stops == 1
        assert host.state.ref_missing >= 10
        assert node.stats.safe_stops == 0  # the drive stayed enabled: a stop on the reference, not a brake
    assert LEAD_TICKS <= 15


@pytest.mark.parametrize(("field", "ref"), [
    ("x_m", RefSample(x_m=2048.0, y_m=0.0, theta_rad=0.0, v_mps=0.0, w_radps=0.0)),
    ("y_m", RefSample(x_m=0.0, y_m=-2048.5, theta_rad=0.0, v_mps=0.0, w_radps=0.0)),
    ("v_mps", RefSample(x_m=0.0, y_m=0.0, theta_rad=0.0, v_mps=float("nan"), w_radps=0.0)),
    ("w_radps", RefSample(x_m=0.0, y_m=0.0, theta_rad=0.0, v_mps=0.0, w_radps=-16.5)),
    ("theta_rad", RefSample(x_m=0.0, y_m=0.0, theta_rad=float("inf"), v_mps=0.0, w_radps=0.0)),
])
def test_a_sample_the_words_cannot_carry_is_refused_by_name(field: str, ref: RefSample) -> None:
    with pytest.raises(ConfigError) as exc:
        quantise_sample(ref, "samples[3]")
    assert exc.value.field == f"samples[3].{field}"
