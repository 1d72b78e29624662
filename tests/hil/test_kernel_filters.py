"""Kernel-side acceptance filtering on real SocketCAN vcan0: the nodes install python-can
`can_filters` for their own IDs, the kernel holds them (CAN_RAW_FILTER), and foreign
traffic (other IDs, 29-bit IDs, another node's IDs, the other direction) never reaches
the node's socket, while an unfiltered bus on the same channel sees every frame.

"Never reaches Python" is checked below python-can: the node's raw socket is read with
`socket.recv`, so python-can's software filter (its fallback when the kernel refuses a
filter) cannot hide a frame the kernel delivered. Marked vcan: skipped where vcan0 is
down (run them with `ddmr vcan run -- python -m pytest -m vcan`)."""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from collections.abc import Iterator

import can
import pytest
from v3peer import V3Peer

from hil.bus import open_bus, to_can_message, vcan_is_up
from hil.controller_node import ControllerNode, ControllerNodeConfig, make_node_controller
from hil.plant_node import PlantNode, PlantNodeConfig
from protocol.codec import (
    CONTROLLER_HOST_TX_CMDS,
    CONTROLLER_TX_CMDS,
    DEFAULT_NODE_ID,
    DRIVE_TX_CMDS,
    HOST_TX_CMDS,
    PROTOCOL_VERSION,
    CmdId,
    ControllerHeartbeat,
    ControllerSession,
    DriveDiagnostics,
    DriveSession,
    DriveStatus,
    EncoderFeedback,
    HostSession,
    Message,
    WheelVoltageCmd,
    frame_id,
)
from sim.scenario import Scenario, load_scenario

pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up (`ddmr vcan run -- python -m pytest -m vcan`)"),
]

CHANNEL = "vcan0"
NODE = DEFAULT_NODE_ID
OTHER_NODE = 2
_CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame: id (+EFF/RTR flags), len, pad, data
_EFF_FLAG = 0x80000000
_RTR_FLAG = 0x40000000
_SOL_CAN_RAW = 101  # linux/can/raw.h (the socket module has these only where built with CAN)
_CAN_RAW_FILTER = 1
RECV_TIMEOUT_S = 2.0  # generous: Python under QEMU TCG is ~15x slower than a host


def _own_ids(role: str) -> list[int]:
    cmds = CONTROLLER_TX_CMDS if role == "drive" else DRIVE_TX_CMDS | HOST_TX_CMDS
    return sorted(frame_id(NODE, c) for c in cmds)


def own_frames(role: str) -> list[can.Message]:
    """One valid frame on each ID the role receives (distinct payloads, in ID order)."""
    v = PROTOCOL_VERSION
    msgs: dict[str, list[Message]] = {
        "drive": [WheelVoltageCmd(1, True, 0, 100, -100), ControllerSession(1, v, 7)],
        "controller": [
            EncoderFeedback(1, 0, 10, 20), DriveStatus(1, v, 5, 1, 0, 0), DriveDiagnostics(1, 0, 0, 0, 0, 0),
            DriveSession(1, v, 5), HostSession(1, v, 9),
        ],
    }
    frames = [to_can_message(m) for m in msgs[role]]
    if role == "drive":
        frames.append(to_can_message(ControllerHeartbeat(1, v, 7, 1, 0, 0)))
        frames.append(can.Message(arbitration_id=frame_id(NODE, CmdId.DRIVE_CONTROL), data=bytes(8), is_extended_id=False))
    else:
        frames.append(can.Message(arbitration_id=frame_id(NODE, CmdId.PARAM_REQUEST), data=bytes(8), is_extended_id=False))
    return sorted(frames, key=lambda m: m.arbitration_id)


def foreign_frames(role: str) -> list[can.Message]:
    """Traffic the role must never see: the other direction of its own node, the same
    messages of another node, IDs outside the protocol, and 29-bit frames whose low 11
    bits equal its own IDs (a babbling extended-ID device)."""
    mine = set(_own_ids(role))
    out: list[can.Message] = []
    for cmd in sorted(CONTROLLER_TX_CMDS | DRIVE_TX_CMDS | HOST_TX_CMDS | CONTROLLER_HOST_TX_CMDS):
        fid = frame_id(NODE, cmd)
        if fid not in mine:  # the other direction
            out.append(can.Message(arbitration_id=fid, data=bytes([cmd]) * 8, is_extended_id=False))
        out.append(can.Message(arbitration_id=frame_id(OTHER_NODE, cmd), data=bytes([cmd]) * 8, is_extended_id=False))
    for fid in (0x000, 0x123, frame_id(NODE, 0x1F), 0x7FF):  # not ours: unused cmd 0x1F, protocol-free IDs
        out.append(can.Message(arbitration_id=fid, data=b"\xee" * 8, is_extended_id=False))
    for fid in [*sorted(mine), 0x1FFFFFFF]:
        out.append(can.Message(arbitration_id=fid, data=b"\xef" * 8, is_extended_id=True))
    return out


def kernel_filters(bus: can.BusABC) -> list[tuple[int, int]]:
    """The (can_id, can_mask) pairs the kernel holds for this bus's raw socket."""
    raw = bus.socket.getsockopt(_SOL_CAN_RAW, _CAN_RAW_FILTER, 64 * 8)  # type: ignore[attr-defined]
    return [struct.unpack_from("=II", raw, i) for i in range(0, len(raw), 8)]


def drain_raw(bus: can.BusABC, *, quiet_s: float = 0.3) -> list[tuple[int, bytes]]:
    """Read the bus's raw socket below python-can until it stays quiet for quiet_s:
    (can_id with the EFF/RTR flag bits, data) of every frame the kernel delivered."""
    sock: socket.socket = bus.socket  # type: ignore[attr-defined]
    out: list[tuple[int, bytes]] = []
    while select.select([sock], [], [], quiet_s)[0]:
        can_id, length, data = _CAN_FRAME.unpack(sock.recv(_CAN_FRAME.size))
        out.append((can_id, data[:length]))
    return out


def drain(bus: can.BusABC, *, quiet_s: float = 0.3) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=quiet_s)) is not None:
        out.append(msg)
    return out


def _key(m: can.Message) -> tuple[int, bytes]:
    flags = (_EFF_FLAG if m.is_extended_id else 0) | (_RTR_FLAG if m.is_remote_frame else 0)
    return m.arbitration_id | flags, bytes(m.data)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario("paper-a")


def _make_node(role: str, scenario: Scenario, bus: can.BusABC) -> object:
    if role == "drive":
        return PlantNode(scenario, bus, PlantNodeConfig())
    ctrl = make_node_controller("fixed", scenario)
    return ControllerNode(scenario, bus, ctrl, ControllerNodeConfig(n_steps=10))


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC, can.BusABC]]:
    """(sender, unfiltered monitor, the node's bus), all SocketCAN on vcan0."""
    opened: list[can.BusABC] = []
    try:
        for _ in range(3):
            bus, _desc = open_bus("socketcan", CHANNEL)
            opened.append(bus)
        yield opened[0], opened[1], opened[2]
    finally:
        for bus in opened:
            bus.shutdown()


@pytest.mark.parametrize("role", ["drive", "controller"])
def test_node_installs_its_filters_in_the_kernel(
    role: str, scenario: Scenario, buses: tuple[can.BusABC, can.BusABC, can.BusABC]
) -> None:
    _, monitor, node_bus = buses
    assert kernel_filters(monitor) == [(0, 0)]  # python-can's default: pass everything
    _make_node(role, scenario, node_bus)
    # one exact 11-bit match per own ID; the EFF bit in the mask keeps 29-bit frames out
    assert kernel_filters(node_bus) == [(fid, 0x7FF | _EFF_FLAG) for fid in _own_ids(role)]


@pytest.mark.parametrize("role", ["drive", "controller"])
def test_foreign_traffic_is_not_delivered_to_a_filtered_node(
    role: str, scenario: Scenario, buses: tuple[can.BusABC, can.BusABC, can.BusABC]
) -> None:
    sender, monitor, node_bus = buses
    _make_node(role, scenario, node_bus)
    foreign, own = foreign_frames(role), own_frames(role)
    # own frames interleaved with the foreign ones, so an order slip would show too
    seq = foreign[: len(foreign) // 2] + own[:1] + foreign[len(foreign) // 2 :] + own[1:]
    for m in seq:
        sender.send(m)
    delivered = drain_raw(node_bus)
    seen = drain(monitor)
    assert delivered == [_key(m) for m in own]
    assert [_key(m) for m in seen] == [_key(m) for m in seq]  # every foreign frame was on the wire
    # the node's other 17 / 11 messages (drive: all but its 4; controller: all but its 6 drive
    # and 4 host ones), the 21 of another node, 4 protocol-free IDs, the role's own 4 / 10 IDs
    # as 29-bit ones and 0x1FFFFFFF
    assert len(foreign) == 47


@pytest.mark.parametrize("install_filters", [True, False])
def test_running_drive_classifies_only_its_own_frames(scenario: Scenario, install_filters: bool) -> None:
    """A live drive (lockstep, its own thread) on vcan0: with its filters it handles exactly
    the frames addressed to it, so its E2E receiver counts no unknown_id; without them
    (install_filters=False) every foreign frame reaches Python and is counted unknown_id.
    A remote frame on its command ID passes the kernel filter (the filter matches IDs,
    not the RTR bit) and is rejected by the E2E layer as not_data."""
    sender, _ = open_bus("socketcan", CHANNEL)
    node_bus, _ = open_bus("socketcan", CHANNEL)
    stop = threading.Event()
    try:
        node = PlantNode(scenario, node_bus, PlantNodeConfig(
            mode="lockstep", install_filters=install_filters, controller_lost_timeout_s=None, record=False,
        ))
        t = threading.Thread(target=node.run, args=(stop,), daemon=True)
        t.start()
        peer = V3Peer(sender, "Controller", 7)
        peer.handshake(timeout_s=10 * RECV_TIMEOUT_S)  # the drive takes no data frame before it
        t_end = time.monotonic() + 10 * RECV_TIMEOUT_S
        while node.rx.peer_s != 7 and time.monotonic() < t_end:
            time.sleep(0.01)
        time.sleep(0.3)  # the handshake's last answers handled
        base = node.stats.frames_received
        ok0 = node.rx.counters.ok
        foreign = foreign_frames("drive")
        n_hb = 5
        remote = can.Message(arbitration_id=frame_id(NODE, CmdId.WHEEL_VOLTAGE_CMD), is_remote_frame=True, dlc=8, is_extended_id=False)
        sender.send(remote)
        for k in range(n_hb):
            for m in foreign:
                sender.send(m)
            peer.send(ControllerHeartbeat(k, PROTOCOL_VERSION, 7, 1, 0, 0))  # sealed for the pair, RUNNING
        expected = base + 1 + n_hb + (0 if install_filters else n_hb * len(foreign))
        t_end = time.monotonic() + 10 * RECV_TIMEOUT_S
        while node.stats.frames_received < expected and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(0.3)  # anything beyond `expected` would arrive now
    finally:
        stop.set()
        t.join(timeout=10.0)
        node_bus.shutdown()
        sender.shutdown()
    rx = node.rx.counters
    assert node.stats.frames_received == expected == rx.received
    assert rx.ok == ok0 + n_hb and rx.not_data == 1 and node.controller_state == 1
    assert rx.unknown_id == (0 if install_filters else n_hb * len(foreign))
    assert rx.bad_crc == rx.wrong_dlc == rx.counter_errors == 0
