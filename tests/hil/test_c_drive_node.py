"""`ddmr hil run --drive c`: the plant emulator with the C drive kit as its protocol logic
(hil.c_drive_node) closes the loop with the controller node over a real python-can bus and
gives the same run as the emulator's own Python protocol logic and the in-process run; both
drives stamp a fault as the fault harness reads it (hil.faults.session.DriveNode)."""

from __future__ import annotations

import json
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from v3peer import V3Peer

from cli.main import main
from common.errors import ConfigError
from hil.c_drive_node import CDrivePlantNode
from hil.plant_node import PlantNode, PlantNodeConfig
from hil.runner import HilRunConfig, run_hil
from protocol.codec import (
    PROTOCOL_VERSION,
    CmdId,
    ControllerHeartbeat,
    DriveControl,
    DriveRequest,
    DriveState,
    decode_drive_status,
    frame_id,
)
from sim.scenario import load_scenario


def test_hil_run_drive_c_matches_inprocess_and_the_python_drive() -> None:
    runs = {
        d: run_hil(HilRunConfig(scenario="paper-a", bus="virtual", mode="lockstep", duration_s=0.5, drive=d))
        for d in ("c", "python")
    }
    s = runs["c"].summary
    assert s["drive"] == "c" and s["complete"] is True
    ps = s["plant_stats"]
    assert s["matches_inprocess"] is True, (s.get("first_mismatch_step"), ps, s["controller_stats"])
    assert ps["commands_applied"] == 500 and ps["samples"] == 501 and ps["rx"]["rejected"] == 0
    assert ps["rx"]["ok"] == ps["frames_received"]
    # the C drive's run is the Python drive's, sample for sample
    a, b = runs["c"].result, runs["python"].result
    assert a is not None and b is not None
    for col in ("t_s", "x_m", "y_m", "theta_rad", "v_meas_mps", "w_meas_radps"):
        np.testing.assert_array_equal(getattr(a, col), getattr(b, col), err_msg=col)


@pytest.mark.realtime
def test_hil_run_drive_c_realtime_on_the_kits_own_clock() -> None:
    """Realtime: the kit runs on the host port's CLOCK_MONOTONIC, the node loop is its period
    timer; the run completes with every command applied and tracks as the in-process run."""
    r = run_hil(HilRunConfig(scenario="paper-a", bus="virtual", mode="realtime", duration_s=1.0, drive="c"))
    s = r.summary
    assert s["drive"] == "c" and s["mode"] == "realtime" and s["complete"] is True, s.get("end_reason")
    ps = s["plant_stats"]
    assert ps["watchdog_trips"] == 0 and ps["fault_log"] == [] and ps["final_state"] == "READY"
    assert ps["rx"]["rejected"] == 0 and ps["send_errors"] == 0
    # one sample per period from t = 0, each command applied once (the kit's counts): one per
    # step, plus the one a controller re-sends at each feedback timeout (HOLD) on a busy host
    cs = s["controller_stats"]
    assert s["steps"] == 1000 and ps["commands_applied"] == s["steps"] + cs["fb_timeouts"], (ps, cs)
    assert ps["samples"] >= 1000 and ps["tick_period"]["count"] >= 1000
    # paper-a starts off its reference: the realtime loop follows the in-process run's error
    assert abs(s["rms_position_error_m"] - s["inprocess_rms_position_error_m"]) < 0.1 * s["inprocess_rms_position_error_m"]


def test_drive_name_checked() -> None:
    with pytest.raises(ConfigError, match="drive"):
        HilRunConfig(drive="rust").validate()


def test_cli_drive_c(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["hil", "run", "--drive", "c", "--bus", "virtual", "--duration", "0.2", "--out", str(tmp_path), "--json"]
    assert main(argv) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["drive"] == "c" and s["matches_inprocess"] is True


@pytest.mark.parametrize("kind", ["python", "c"])
def test_a_fault_is_stamped_after_every_frame_the_drive_sent_before_it(kind: str) -> None:
    """`stats.fault_log` (what the fault matrix anchors "RUNNING only after ENABLE" on)
    stands after every frame the drive sent before it faulted. One call may send first and
    fault after: a poll whose status is due sends it (RUNNING) and then trips the watchdog.
    A stamp taken before that call put the RUNNING status after the FAULT (the matrix's
    controller_reboot failed so under a CPU hog, about 1 run in 9). Driven in one thread:
    one turn of the drive's own loop (`_poll`), whose `now` is read before that turn's
    status goes out."""
    ch = f"ddmr-stamp-{uuid.uuid4().hex[:10]}"
    node_bus = can.Bus(interface="virtual", channel=ch)
    test_bus = can.Bus(interface="virtual", channel=ch)
    sent: list[tuple[float, int, bytes]] = []
    inner_send = node_bus.send

    def send(msg: can.Message, timeout: float | None = None) -> None:
        inner_send(msg, timeout)
        sent.append((time.perf_counter(), msg.arbitration_id, bytes(msg.data)))  # once it went out

    node_bus.send = send  # type: ignore[method-assign]
    kinds = {"python": PlantNode, "c": CDrivePlantNode}
    cfg = PlantNodeConfig(mode="lockstep", session=0x1234, record=False, watchdog_timeout_s=0.05,
                          controller_lost_timeout_s=None)
    node = kinds[kind](load_scenario("paper-a"), node_bus, cfg)
    peer = V3Peer(test_bus, "Controller", 0x5678)
    try:
        node.boot(time.perf_counter())

        def exchange() -> None:
            for _ in range(4):
                while (m := node_bus.recv(timeout=0.0)) is not None:
                    node.handle(m, time.perf_counter())
                peer.pump()

        peer.send_session()
        exchange()
        assert peer.rx.peer_s == node.session, "no handshake"
        peer.send(ControllerHeartbeat(0, PROTOCOL_VERSION, peer.session & 0xFF, 1, 0, 0))
        peer.send(DriveControl(0, int(DriveRequest.ENABLE), peer.rx.next_n(CmdId.WHEEL_VOLTAGE_CMD)))
        exchange()
        assert node.state == DriveState.RUNNING
        # one turn of the drive's own loop past the watchdog's timeout and the status period:
        # it sends the status that is due (RUNNING), then trips the watchdog
        time.sleep(0.25)
        node._poll(time.perf_counter(), threading.Event())
        assert node.state == DriveState.FAULT and len(node.stats.fault_log) == 1, node.stats.fault_log
        t_fault = node.stats.fault_log[0][0]
        id_status = frame_id(1, CmdId.DRIVE_STATUS)
        states = [(t, decode_drive_status(data).state) for t, aid, data in sent if aid == id_status]
        t_running = [t for t, st in states if st == DriveState.RUNNING]
        assert t_running and states[-1][1] == DriveState.FAULT, states
        assert max(t_running) <= t_fault, (max(t_running), t_fault)
    finally:
        node_bus.shutdown()
        test_bus.shutdown()
