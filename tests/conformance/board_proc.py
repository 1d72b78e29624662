"""A board process for `ddmr conformance --board-cmd` tests: the project's Python drive
(hil.plant_node.PlantNode, realtime) behind the board link, as a board's host build is.

Its CAN is the hub at DDMR_CAN_HUB (dropped both ways while the link says bus-off, as a
controller off the bus); its plant is the harness's, over DDMR_PLANT_LINK: after every
period it sends 'P' with the voltage it holds for the next one and takes the encoder
counts, the CAN status and the power stage from the 'E' answer. DDMR_TEST_DEFECT=no-brake
plants a defect (the watchdog faults without braking) so a test can see the CLI fail.
A closed link or hub: exit 0."""

from __future__ import annotations

import os
import socket
import sys
import threading
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import can

from conformance.boards import GatedBus
from conformance.plantlink import pack_boot, pack_period, unpack_env
from hil.plant_node import PlantNode, PlantNodeConfig
from hil.unixbus import UnixHubBus
from protocol.codec import FaultFlag
from protocol.e2e import CanState
from sim.scenario import load_scenario


class LinkPlant:
    """The plant as the board sees it: the encoder counters the harness last reported."""

    def __init__(self) -> None:
        self.counts = (0, 0)

    def advance(self, u_r_v: float, u_l_v: float, duration_s: float) -> None:
        pass  # the harness integrates the physics

    def encoder_counts(self) -> tuple[int, int]:
        return self.counts


class LinkedDrive(PlantNode):
    def __init__(self, *args: Any, link: socket.socket, host: GatedBus, defect: str, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.link = link
        self.host = host
        self.defect = defect
        self.plant = LinkPlant()  # type: ignore[assignment]

    def _fault(self, flag: FaultFlag, now_s: float) -> None:
        super()._fault(flag, now_s)
        if self.defect == "no-brake" and flag == FaultFlag.WATCHDOG and self._segments:
            self._segments.pop()  # the H-bridge keeps the last command

    def _period_elapsed(self, due_s: float, now_s: float) -> None:
        super()._period_elapsed(due_s, now_s)
        held = self._segments[-1][1] if self._segments else self.u_mv
        try:
            self.link.send(pack_period(self.ticks, held[0], held[1]))
            packet = self.link.recv(64)
        except OSError:
            packet = b""
        if not packet:
            assert self._stop is not None
            self._stop.set()
            return
        env = unpack_env(packet)
        self.plant.counts = (env.enc_r, env.enc_l)  # type: ignore[attr-defined]
        # every period, as the kit's ddmr_drive_board_faults (and the node's own loop keeps to it)
        self.set_fault_causes(env.fault_causes)
        self.board_faults(env.fault_causes, now_s)
        if env.can_state != self.can_state:
            off = env.can_state == CanState.BUS_OFF
            if off:
                self.host.off = True
            self.can_status(env.can_state, now_s)
            if not off:
                self.host.off = False


def main() -> int:
    env = os.environ
    link = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    link.connect(env["DDMR_PLANT_LINK"])
    period_us = int(env.get("DDMR_PERIOD_US", "1000"))
    link.send(pack_boot(period_us))
    # the host layer's CAN controller on the hub: off the bus, nothing goes out or in
    host = GatedBus(UnixHubBus(channel=env["DDMR_CAN_HUB"]), lambda: None)
    cfg = PlantNodeConfig(mode="realtime", node_id=int(env["DDMR_NODE_ID"]), session=int(env["DDMR_SESSION"]),
                          record=False)
    node = LinkedDrive(load_scenario("paper-a"), host, cfg, link=link, host=host,
                       defect=env.get("DDMR_TEST_DEFECT", ""))
    stop = threading.Event()
    try:
        node.run(stop)
    except can.CanOperationError:
        pass  # the hub closed
    finally:
        host.shutdown()
        link.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
