"""One node (drive emulator or controller) as its own OS process, for the matrix's
process faults: `python -m hil.faults.procnode plant|controller CONFIG.json`.

The matrix starts it with subprocess, kills it with SIGKILL (no handler, no goodbye frame,
no flush: what a crashed board or a pulled plug looks like) and starts a fresh one. The
bus is a real python-can bus that crosses processes: `socketcan` on vcan0 (native, or in
the VM via `ddmr vcan run`) or, on the host, the Unix-socket hub of hil.unixbus (the
session runs the hub; frames never reach a network). The config names the scenario, mode, steps, timeouts, session and where
the node writes its stats (JSON, at a normal exit only).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from dataclasses import asdict
from pathlib import Path
from typing import Any

import can


def open_cross_process_bus(spec: dict[str, Any]) -> can.BusABC:
    """`{"interface": "socketcan", "channel": "vcan0"}` or `{"interface": "unix_hub",
    "channel": SOCKET_PATH}`: buses that cannot leave the host."""
    if spec["interface"] == "unix_hub":
        from hil.unixbus import UnixHubBus

        return UnixHubBus(spec["channel"])
    if spec["interface"] != "socketcan":
        raise ValueError(f"cross-process bus {spec['interface']!r}: socketcan or unix_hub")
    return can.Bus(interface="socketcan", channel=spec["channel"])


def run(role: str, cfg: dict[str, Any]) -> int:
    from hil.controller_node import ControllerNode, ControllerNodeConfig, make_node_controller
    from hil.plant_node import PlantNode, PlantNodeConfig
    from sim.scenario import load_scenario

    sc = load_scenario(cfg["scenario"])
    if cfg.get("on_reference"):
        from hil.faults.scenario import fault_scenario

        sc = fault_scenario(cfg["scenario"])
    bus = open_cross_process_bus(cfg["bus"])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        if role == "plant":
            cls: Any = PlantNode
            if cfg.get("drive") == "c":  # the C drive-side kit behind the same physics
                from hil.c_drive_node import CDrivePlantNode

                cls = CDrivePlantNode
            node: Any = cls(sc, bus, PlantNodeConfig(
                mode=cfg["mode"], watchdog_timeout_s=cfg["watchdog_timeout_s"],
                controller_lost_timeout_s=cfg["controller_lost_timeout_s"], session=cfg["session"], record=False,
            ))
            stats: Any = node.run(stop)
        else:
            node = ControllerNode(sc, bus, make_node_controller("fixed", sc), ControllerNodeConfig(
                mode=cfg["mode"], n_steps=cfg["n_steps"], feedback_timeout_s=cfg["feedback_timeout_s"],
                safe_stop_after_s=cfg["safe_stop_after_s"], session=cfg["session"], record=False,
                startup_timeout_s=cfg.get("startup_timeout_s", 10.0),
            ))
            stats = node.run(stop)
        Path(cfg["stats_path"]).write_text(json.dumps(asdict(stats), default=str), encoding="utf-8")
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(run(sys.argv[1], json.loads(Path(sys.argv[2]).read_text(encoding="utf-8"))))
