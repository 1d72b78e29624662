"""A drive that reboots mid-run (`ddmr faults`' drive_reboot), with either drive (the Python
emulator's protocol logic or the C drive kit behind the same physics), realtime on a real
virtual bus.

After a reboot the controller is already running: it answers the new drive's READY
feedback with commands, so a command can be accepted between the ENABLE and the drive's
next period (its t = 0). That command is the voltage the drive holds from t = 0 on; the
physics must integrate it, not the 0 V of before the ENABLE (the C kit's node once kept
0 V until the kit's voltage changed: a saturated controller repeating one command then
stopped the robot for good).

The rebooted board is handed the robot's physics, and the robot's time does not stop for
the outage (it once did: the robot stood frozen mid-motion until the new boot's ENABLE and
then went on at its old speed, while the controller's reference ran on with the clock).
"""

from __future__ import annotations

import threading
import time
import uuid

import can
import pytest

from hil.bus import open_bus
from hil.plant_node import PlantNode, PlantNodeConfig
from protocol.codec import (
    PROTOCOL_VERSION,
    CmdId,
    ControllerHeartbeat,
    ControllerSession,
    DriveControl,
    DriveRequest,
    DriveState,
    VoltageMode,
    WheelVoltageCmd,
    encode_controller_heartbeat,
    encode_controller_session,
    encode_drive_control,
    encode_wheel_voltage_cmd,
    frame_id,
)
from sim.scenario import load_scenario

DRIVE_SESSION = 5
CONTROLLER_SESSION = 7


def _drive_cls(drive: str) -> type[PlantNode]:
    if drive == "c":
        from hil.c_drive_node import CDrivePlantNode

        return CDrivePlantNode
    return PlantNode


def _send(bus: can.BusABC, cmd: CmdId, data: bytes) -> None:
    bus.send(can.Message(arbitration_id=frame_id(1, cmd), data=data, is_extended_id=False))


@pytest.mark.realtime
@pytest.mark.parametrize("drive", ["python", "c"])
def test_a_command_accepted_before_t0_is_held_from_t0(drive: str) -> None:
    """The controller's session (folded with the drive's, as the answer to its hello),
    heartbeat, ENABLE and one 6 V command are queued before the drive's first period
    (deterministic: the node handles queued frames before its first tick); no further
    command comes (the watchdog is generous). Every period from t = 0 on holds 6 V and the
    robot, at rest before, moves."""
    sc = load_scenario("paper-a")
    vch = f"ddmr-test-{uuid.uuid4().hex[:10]}"
    test_bus, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    node_bus, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    stop = threading.Event()
    th: threading.Thread | None = None
    try:
        node = _drive_cls(drive)(sc, node_bus, PlantNodeConfig(
            mode="realtime", session=DRIVE_SESSION, watchdog_timeout_s=5.0, controller_lost_timeout_s=None,
        ))
        fv = (0, CONTROLLER_SESSION, DRIVE_SESSION)
        _send(test_bus, CmdId.CONTROLLER_SESSION, encode_controller_session(
            ControllerSession(0, PROTOCOL_VERSION, CONTROLLER_SESSION), fv=fv))
        _send(test_bus, CmdId.CONTROLLER_HEARTBEAT, encode_controller_heartbeat(
            ControllerHeartbeat(0, PROTOCOL_VERSION, CONTROLLER_SESSION & 0xFF, 1, 0, 0), fv=fv))
        _send(test_bus, CmdId.DRIVE_CONTROL, encode_drive_control(
            DriveControl(0, int(DriveRequest.ENABLE), 0), fv=fv))
        _send(test_bus, CmdId.WHEEL_VOLTAGE_CMD, encode_wheel_voltage_cmd(
            WheelVoltageCmd(0, True, int(VoltageMode.VOLTAGE), 6000, 6000), fv=fv))
        th = threading.Thread(target=node.run, args=(stop,), daemon=True)
        th.start()
        deadline = time.monotonic() + 10.0
        while len(node.rows) < 30 and time.monotonic() < deadline:
            time.sleep(0.005)
        stop.set()
        th.join(timeout=5.0)
        rows = node.record_arrays()
        assert node.stats.commands_applied == 1
        assert rows["t_s"].size >= 30
        assert rows["state"][0] == float(DriveState.RUNNING)
        # the voltage held through each period (the row of t_k: the period ending at t_k)
        assert set(rows["u_r_held_mv"][1:].tolist()) == {6000.0}, rows["u_r_held_mv"][:10]
        assert set(rows["u_l_held_mv"][1:].tolist()) == {6000.0}, rows["u_l_held_mv"][:10]
        assert rows["v_mps"][-1] > 0.0 and rows["enc_r"][-1] > 0.0
    finally:
        stop.set()
        if th is not None:
            th.join(timeout=5.0)
        test_bus.shutdown()
        node_bus.shutdown()


@pytest.mark.realtime
@pytest.mark.parametrize("drive", ["python", "c"])
def test_a_board_booted_on_a_moving_robot_does_not_stop_its_time(drive: str) -> None:
    """A drive restarted or rebooted mid-run gets the robot's physics (inherit_physics):
    the robot's time runs through the outage (integrated at 0 V before the new boot) and
    on from the boot (READY: 0 V, every period recorded); the new boot's counts start at 0
    after the outage. The previous drive here: the Python emulator, its physics running up
    to 30 ms ago, the robot at 0.4 m/s (the fault matrix's scenario, on its reference)."""
    from hil.faults.scenario import fault_scenario

    sc = fault_scenario()
    vch = f"ddmr-test-{uuid.uuid4().hex[:10]}"
    old_bus, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    node_bus, _ = open_bus("virtual", "vcan0", virtual_channel=vch)
    stop = threading.Event()
    th: threading.Thread | None = None
    try:
        cfg = PlantNodeConfig(mode="realtime", session=DRIVE_SESSION, watchdog_timeout_s=5.0, controller_lost_timeout_s=None)
        prev = PlantNode(sc, old_bus, cfg)
        prev.started = True
        prev._period_start_s = time.perf_counter() - 0.030
        t_prev, v_prev = prev.plant.t_s, prev.plant.v
        node = _drive_cls(drive)(sc, node_bus, cfg)
        node.inherit_physics(prev)
        t0 = time.perf_counter()
        th = threading.Thread(target=node.run, args=(stop,), daemon=True)
        th.start()
        deadline = time.monotonic() + 10.0
        while len(node.rows) < 40 and time.monotonic() < deadline:
            time.sleep(0.005)
        stop.set()
        th.join(timeout=5.0)
        rows = node.record_arrays()
        assert node.plant is prev.plant and rows["t_s"].size >= 40
        # the first row is the boot's sample: the outage (>= 30 ms) already integrated,
        # counts from 0 there; the drive stays READY (nobody enables it): 0 V, braking
        assert rows["t_s"][0] - t_prev >= 0.030 - 1e-9
        assert (rows["enc_r"][0], rows["enc_l"][0]) == (0.0, 0.0)
        assert set(rows["state"].tolist()) == {float(DriveState.READY)}
        assert set(rows["u_r_held_mv"].tolist()) == {0.0} and set(rows["u_l_held_mv"].tolist()) == {0.0}
        assert 0.0 <= rows["v_mps"][-1] < rows["v_mps"][0] < v_prev
        # the robot's time kept up with the clock since the previous drive's last period (less
        # any host stall: the emulator's schedule slips, its time pauses with it); the clock
        # from there, not from after the new node was made: making the C kit's node checks its
        # build, which can take most of a second on a loaded host, and the robot's time runs
        # through that too
        assert rows["t_s"][-1] - t_prev <= time.perf_counter() - prev._period_start_s + 0.002
        assert node.stats.samples == 0  # its run has not started (no ENABLE)
        # every row carries the time it was recorded, though none went out as a frame (no
        # controller session known: no feedback); the fault matrix maps rows by these times
        times = node.row_times
        assert len(times) == rows["t_s"].size
        assert t0 <= times[0] and times == sorted(times)
        fb_ids = set()
        while (m := old_bus.recv(timeout=0.0)) is not None:
            fb_ids.add(m.arbitration_id)
        assert 0x029 not in fb_ids  # no EncoderFeedback before a handshake
    finally:
        stop.set()
        if th is not None:
            th.join(timeout=5.0)
        old_bus.shutdown()
        node_bus.shutdown()


@pytest.mark.realtime
@pytest.mark.parametrize("drive", ["python", "c"])
def test_drive_reboot_case_recovers_with_either_drive(drive: str) -> None:
    """The matrix case end to end: every check holds (the first ENABLE after the reboot is
    accepted: the controller's heartbeat went first), the robot tracks again (a robot left
    braked by the new drive reads ~330 mm here), and the odometry error the outage leaves
    (the motion in it, in no count) is reported."""
    from hil.faults.matrix import CASES, MatrixConfig, _Ctx, fault_scenario

    ctx = _Ctx(cfg=MatrixConfig(bus="virtual", quick=True, drive=drive), kind="virtual", scenario=fault_scenario(),
               nominal_rms_m=1e-4, inprocess_rms_m=1e-4)
    r = CASES["drive_reboot"](ctx)
    print(r.as_dict())
    assert r.checks and all(r.checks.values()), r.checks
    f = r.figures
    # one re-enable for the reboot, one more per drive FAULT (a stall past the watchdog on a
    # loaded host), never one for a refused ENABLE
    assert f["reenables"] == 1 + f["drive_faults_seen"] and f["new_drive_requests_refused"] == 0
    assert f["silent_ms"] >= 20.0
    assert r.tracking_rms_mm is not None and r.tracking_rms_mm < 50.0
    assert f["odometry_error_mm"] is not None and f["odometry_heading_error_mrad"] is not None
