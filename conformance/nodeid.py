"""`ddmr protocol set-node-id`: give a drive on a bus a new node ID (DriveControl SET_NODE_ID).

The tool is the controller side of the drive's current node ID: the session handshake, then,
with the drive READY, one DriveControl SET_NODE_ID naming the new ID in cmd_next. The drive
hands it to its NVM (the C kit's port.store_node_id) and reboots on it; the tool watches for
that boot's DriveSession hello on the new ID, which is the only proof the drive took it (the
protocol carries no acknowledgement: a drive that cannot store an ID simply goes on as it was).
A RUNNING drive is not asked (the request is accepted in READY only); a drive in INIT or FAULT
neither (its state is named).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import can

from conformance.peer import Controller
from protocol.codec import (
    NODE_ID_MAX,
    CmdId,
    DriveControl,
    DriveRequest,
    DriveState,
    frame_id,
    new_session,
)
from protocol.e2e import E2EReceiver

RETRY_S = 1.0  # the request again if the old node still talks this long after it (lost on the bus)
RETRIES = 3


@dataclass(frozen=True)
class NodeIdResult:
    node_id: int
    new_node_id: int
    changed: bool  # a DriveSession hello of a boot on the new ID was seen
    requests_sent: int
    new_session: int | None  # the session of that boot
    reason: str  # what happened, one line
    wall_s: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def set_node_id(bus: can.BusABC, *, node_id: int, new_node_id: int, timeout_s: float = 5.0,
                wait_s: float = 10.0) -> NodeIdResult:
    """Ask the drive on `node_id` to move to `new_node_id`; wait up to `wait_s` for its boot
    there. `timeout_s`: how long to wait for the drive's handshake and status first."""
    for name, v in (("node_id", node_id), ("new_node_id", new_node_id)):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= NODE_ID_MAX:
            from common.errors import ConfigError

            raise ConfigError(name, v, f"an integer in [0, {NODE_ID_MAX}]")
    t0 = time.monotonic()
    ctl = Controller(bus, node_id=node_id, session=new_session())
    hello_id = frame_id(new_node_id, CmdId.DRIVE_SESSION)
    new_rx = E2EReceiver.for_monitor(node_id=new_node_id)
    seen: list[int] = []  # the session of a hello on the new ID

    def serve(until_s: float, done: Any) -> bool:
        while time.monotonic() < until_s:
            ctl.housekeeping(time.monotonic())
            msg = bus.recv(timeout=0.01)
            if msg is not None:
                if msg.arbitration_id == hello_id and not msg.is_extended_id and new_node_id != node_id:
                    res = new_rx.classify(msg.arbitration_id, bytes(msg.data[: msg.dlc]))
                    if res.message is not None:
                        seen.append(int(getattr(res.message, "session", 0)))
                else:
                    ctl.handle(msg)
            if done():
                return True
        return done()

    def result(changed: bool, sent: int, reason: str) -> NodeIdResult:
        return NodeIdResult(node_id, new_node_id, changed, sent, seen[0] if seen else None, reason,
                            round(time.monotonic() - t0, 3))

    if new_node_id == node_id:
        return result(False, 0, f"the drive is on node {node_id} already: nothing asked")
    ctl.send_session()
    if not serve(t0 + timeout_s, lambda: ctl.drive_session != 0 and ctl.drive_state() is not None):
        return result(False, 0, f"no drive answered on node {node_id} within {timeout_s:g} s (no handshake and "
                      "DriveStatus)")
    state = ctl.drive_state()
    if state != DriveState.READY:
        name = DriveState(state).name if state is not None else "unknown"
        hint = "DISABLE it first" if state == DriveState.RUNNING else "bring it to READY first"
        return result(False, 0, f"the drive on node {node_id} is {name}: SET_NODE_ID is accepted in READY only "
                      f"({hint})")
    sent = 0
    end = time.monotonic() + wait_s
    while time.monotonic() < end and not seen:
        if sent < RETRIES:
            ctl.send(DriveControl(0, int(DriveRequest.SET_NODE_ID), new_node_id))
            sent += 1
        serve(min(end, time.monotonic() + RETRY_S), lambda: bool(seen))
    if seen:
        return result(True, sent, f"the drive booted on node {new_node_id} (session {seen[0]})")
    return result(False, sent, f"no boot on node {new_node_id} within {wait_s:g} s of the request: the drive did "
                  "not store the ID (a board without NVM for it, or one that needs a power cycle: power-cycle it "
                  f"and look for its DriveSession on node {new_node_id})")
