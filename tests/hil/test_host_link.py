"""The host link and the parameter service (hil.host_link, hil.param_service, the controller
node's side): a real HostLink on python-can's virtual bus against a real ControllerNode
(no drive: the node waits in its start-up), and whole HIL runs whose gains come over CAN."""

from __future__ import annotations

import contextlib
import threading
import uuid
from collections.abc import Iterator

import can
import pytest
from paramcases import check_refusals

from firmware.fixed_controller import fixed_config
from firmware_model.params import PARAM_IDS, config_to_words, params_crc
from hil.bus import host_filters, open_bus
from hil.controller_node import ControllerNode, ControllerNodeConfig, make_node_controller
from hil.host_link import HostLink, HostLinkError
from hil.plant_node import PlantNode, PlantNodeConfig
from hil.runner import HilRunConfig, compare_sequences, factory_config, run_hil, run_inprocess
from protocol.codec import (
    CmdId,
    ControllerState,
    ParamOp,
    ParamRequest,
    ParamStatus,
    encode_param_request,
    frame_id,
)
from protocol.e2e import E2EReceiver, RxStatus
from sim.scenario import load_scenario

TUNED = "sim/scenarios/examples/box-12v-tuned.toml"  # gains, supply and robot unlike paper-a's


@contextlib.contextmanager
def waiting_controller(kind: str = "fixed") -> Iterator[tuple[ControllerNode, HostLink]]:
    """A controller node booted on the factory set, in its start-up (no drive on the bus),
    and a connected host on its host link."""
    ch = f"hl-{uuid.uuid4().hex[:8]}"
    sc = load_scenario("paper-a")
    ctrl_bus, _ = open_bus("virtual", virtual_channel=ch)
    host_bus, _ = open_bus("virtual", virtual_channel=ch, can_filters=host_filters())
    ctl = make_node_controller(kind, sc)
    node = ControllerNode(sc, ctrl_bus, ctl, ControllerNodeConfig(startup_timeout_s=60.0, heartbeat_period_s=0.02))
    stop = threading.Event()
    t = threading.Thread(target=node.run, args=(stop,), daemon=True)
    t.start()
    try:
        link = HostLink(host_bus)
        link.connect(timeout_s=10.0)
        yield node, link
    finally:
        stop.set()
        t.join(timeout=10.0)
        ctrl_bus.shutdown()
        host_bus.shutdown()


def test_the_host_reads_the_factory_set_and_its_signature() -> None:
    with waiting_controller() as (node, link):
        words = config_to_words(fixed_config(load_scenario("paper-a")))
        assert link.read_all() == words
        assert link.discard() == params_crc(words) == node.params.stats.signature
        deadline = threading.Event()
        for _ in range(100):  # ControllerStatus comes with the heartbeat (20 ms here)
            link._poll(0.05)
            if link.status is not None:
                break
            deadline.wait(0.01)
        assert link.status is not None
        assert link.status.param_signature == params_crc(words)
        assert link.status.state == ControllerState.INIT and link.status.cfg_err == 0


def test_every_refusal_is_an_answer_with_its_reason() -> None:
    with waiting_controller() as (node, link):
        active = link.read_all()
        check_refusals(link, active)
        assert node.params.stats.commits == 0
        assert link.discard() == params_crc(active)
        assert link.read_all(staged=True) == active


def test_a_pushed_set_is_bound_and_a_replayed_request_is_not_taken_twice() -> None:
    with waiting_controller() as (node, link):
        want = config_to_words(fixed_config(load_scenario(TUNED)))
        res = link.push(want)
        assert res.signature == params_crc(want) and res.written > 0
        assert node.controller.config == fixed_config(load_scenario(TUNED))  # type: ignore[attr-defined]
        assert node.stats.param_signature == params_crc(want)
        assert node.stats.host_sessions == 1  # one host, learnt once
        # a replay of the last request frame (same counter, same CRC) is counted, not executed
        n = link.rx.take_n(CmdId.PARAM_REQUEST)
        assert n is not None
        frame = encode_param_request(ParamRequest(n & 0xF, int(ParamOp.WRITE), PARAM_IDS["k1_q21"], 12345),
                                     fv=link.rx.fv(n))
        msg = can.Message(arbitration_id=frame_id(1, CmdId.PARAM_REQUEST), data=frame, is_extended_id=False)
        before = node.params.stats.requests
        for _ in range(2):
            link.bus.send(msg)
        for _ in range(50):
            if node.rx_host.counters.counter_repeat >= 1:
                break
            threading.Event().wait(0.01)
        assert node.params.stats.requests == before + 1
        assert node.rx_host.counters.counter_repeat == 1


def test_a_host_says_hello_again_to_a_rebooted_controller() -> None:
    """The controller reboots (a new node, a new session, on the same bus): it knows no host
    and stays silent on the host link; the host's next request finds it silent for SILENT_S,
    says hello with a new session, and is answered."""
    import time

    from hil.host_link import SILENT_S

    ch = f"hl-{uuid.uuid4().hex[:8]}"
    sc = load_scenario("paper-a")
    host_bus, _ = open_bus("virtual", virtual_channel=ch, can_filters=host_filters())
    link = HostLink(host_bus)
    try:
        for boot in range(2):
            bus, _ = open_bus("virtual", virtual_channel=ch)
            node = ControllerNode(sc, bus, make_node_controller("fixed", sc),
                                  ControllerNodeConfig(startup_timeout_s=60.0, heartbeat_period_s=0.02))
            stop = threading.Event()
            t = threading.Thread(target=node.run, args=(stop,), daemon=True)
            t.start()
            try:
                first = link.session
                assert link.read(PARAM_IDS["k1_q21"]) == config_to_words(factory_config())[PARAM_IDS["k1_q21"]]
                assert link.rx.peer_s == node.session
                if boot:
                    assert link.session > first  # a new hello after the reboot
            finally:
                stop.set()
                t.join(timeout=10.0)
                bus.shutdown()
            time.sleep(SILENT_S + 0.1)  # the rebooting board says nothing
    finally:
        host_bus.shutdown()


def test_a_float_controller_has_no_parameter_set() -> None:
    with waiting_controller("float") as (_node, link):
        assert link.request(ParamOp.READ, 0).result == ParamStatus.NO_PARAMS
        with pytest.raises(HostLinkError, match="NO_PARAMS"):
            link.read(0)


def test_the_drive_never_takes_a_host_frame() -> None:
    rx = E2EReceiver.for_drive(session=5)
    arb = frame_id(1, CmdId.PARAM_REQUEST)
    res = rx.classify(arb, encode_param_request(ParamRequest(0, 0, 0, 0)))
    assert res.status is RxStatus.UNKNOWN_ID and rx.counters.unknown_id == 1


@pytest.mark.parametrize("kind", ["fixed", "c"])
def test_pushed_gains_change_the_run_to_the_scenarios(kind: str) -> None:
    res = run_hil(HilRunConfig(scenario=TUNED, duration_s=0.5, controller=kind, bus="virtual", push_gains=True))
    s = res.summary
    assert s["complete"] and s["gains_pushed"]
    want = params_crc(config_to_words(fixed_config(load_scenario(TUNED))))
    assert s["param_signature"] == s["param_push"]["signature"] == want
    assert s["matches_inprocess"] is True  # the in-process run has the scenario's gains


def test_without_the_push_the_factory_set_runs_and_differs() -> None:
    """The control of the test above: the same boot without a host runs the paper's gains,
    and the sequence is not the scenario's (paper-b: the supply of paper-a, its own gains,
    so the drive takes the factory set's commands too)."""
    sc = load_scenario("paper-b")
    assert config_to_words(fixed_config(sc)) != config_to_words(factory_config())
    n = 300
    ch = f"hl-{uuid.uuid4().hex[:8]}"
    plant_bus, _ = open_bus("virtual", virtual_channel=ch)
    ctrl_bus, _ = open_bus("virtual", virtual_channel=ch)
    try:
        plant = PlantNode(sc, plant_bus, PlantNodeConfig(mode="lockstep"))
        ctl = make_node_controller("fixed", sc)
        ctl.bind_config(factory_config())  # type: ignore[attr-defined]
        node = ControllerNode(sc, ctrl_bus, ctl, ControllerNodeConfig(mode="lockstep", n_steps=n))
        pstop, stop = threading.Event(), threading.Event()
        tp = threading.Thread(target=plant.run, args=(pstop,), daemon=True)
        tp.start()
        try:
            stats = node.run(stop)
        finally:
            pstop.set()
            tp.join(timeout=5.0)
        assert stats.steps == n and stats.param_signature == params_crc(config_to_words(factory_config()))
        from hil.runner import NodeRecords

        rec = NodeRecords(plant=plant.record_arrays(), controller=node.record_arrays(), plant_stats={},
                          controller_stats={})
        same, first = compare_sequences(rec, run_inprocess(sc, "fixed", n), n)
        assert not same and first is not None
    finally:
        plant_bus.shutdown()
        ctrl_bus.shutdown()


def test_a_commit_while_the_drive_runs_is_refused() -> None:
    sc = load_scenario("paper-a")
    ch = f"hl-{uuid.uuid4().hex[:8]}"
    buses = [open_bus("virtual", virtual_channel=ch)[0] for _ in range(2)]
    host_bus, _ = open_bus("virtual", virtual_channel=ch, can_filters=host_filters())
    try:
        plant = PlantNode(sc, buses[0], PlantNodeConfig(mode="lockstep"))
        node = ControllerNode(sc, buses[1], make_node_controller("fixed", sc),
                              ControllerNodeConfig(mode="lockstep", n_steps=3000, heartbeat_period_s=0.02))
        pstop, stop = threading.Event(), threading.Event()
        threads = [threading.Thread(target=plant.run, args=(pstop,), daemon=True),
                   threading.Thread(target=node.run, args=(stop,), daemon=True)]
        for t in threads:
            t.start()
        try:
            link = HostLink(host_bus)
            link.connect(timeout_s=10.0)
            for _ in range(500):
                if node.stats.steps > 10:
                    break
                threading.Event().wait(0.01)
            assert 10 < node.stats.steps < 3000
            words = link.read_all()
            resp = link.request(ParamOp.COMMIT, 0, params_crc(words))
            assert resp.result == ParamStatus.NOT_DISABLED
            assert node.params.stats.commits == 0
        finally:
            stop.set()
            threads[1].join(timeout=10.0)
            pstop.set()
            threads[0].join(timeout=5.0)
    finally:
        for b in (*buses, host_bus):
            b.shutdown()


def test_push_gains_needs_a_controller_with_a_parameter_set() -> None:
    from common.errors import ConfigError

    with pytest.raises(ConfigError, match="push_gains"):
        HilRunConfig(controller="float", push_gains=True).validate()
