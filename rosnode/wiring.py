"""Which host the node drives: the whole HIL loop on this machine, or only the host side.

- emulator (default): hil.host_loop.HostLoop starts the plant emulator and the controller
  node on this machine (python-can's virtual bus by default, or vcan / any interface) with
  the reference coming from the host; the node drives its connected `.host`.
- board: the controller board is on a real CAN bus; only a hil.host_node.HostNode is
  opened on it and connected (the node is then the host side alone).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

from common.errors import ConfigError
from hil.bus import BusSpec, host_filters, open_spec, tap_spec
from hil.host_loop import HostLoop
from hil.host_node import HostNode
from rosnode.hostapi import HostLike
from sim.scenario import Scenario

TARGETS: tuple[str, ...] = ("emulator", "board")
MAX_LOOP_S = 86400.0  # HostLoop's longest run (its controller ends then)
CONNECT_TIMEOUT_S = 10.0
# lockstep's default pace: the simulator's real time, as a ROS user's timers (teleop, Nav2's
# controller) expect of a simulator with /clock; 0 runs as fast as the CPU goes
LOCKSTEP_REAL_TIME_FACTOR = 1.0


def check_pace(*, mode: str, target: str, real_time_factor: float | None) -> None:
    """A pace is for the emulator's lockstep loop only (realtime and a board keep the wall clock)."""
    if real_time_factor is not None and (target != "emulator" or mode != "lockstep"):
        raise ConfigError("--real-time-factor", real_time_factor,
                          "only with --mode lockstep and --target emulator (realtime and a board keep the wall clock)")


@contextlib.contextmanager
def open_host(*, scenario: Scenario, spec: BusSpec, mode: str, target: str, node_id: int,
              duration_s: float | None, tap: Callable[[Any], None] | None = None,
              real_time_factor: float | None = None) -> Iterator[tuple[HostLike, str]]:
    """(host, a line saying what runs) for the run; everything closed on exit (the loop's
    own controlled stop included). `tap`: called with every frame a handle of its own on the
    bus receives (a recorder's; on a board's bus, a second handle without filters).
    `real_time_factor`: the lockstep loop's pace (hil.plant_node.PlantNodeConfig; None:
    LOCKSTEP_REAL_TIME_FACTOR), only for the emulator in lockstep."""
    if target not in TARGETS:
        raise ConfigError("--target", target, f"one of {', '.join(TARGETS)}")
    check_pace(mode=mode, target=target, real_time_factor=real_time_factor)
    if target == "board":
        bus, desc = open_spec(spec, can_filters=host_filters(node_id))
        try:
            with tap_spec(spec, tap) if tap is not None else contextlib.nullcontext():
                host = HostNode(bus, scenario, node_id=node_id)
                host.connect(timeout_s=CONNECT_TIMEOUT_S)
                yield host, f"host side only ({desc})"
        finally:
            bus.shutdown()
        return
    # the loop's controller runs a little past the node's duration: the stop comes first
    loop_s = MAX_LOOP_S if duration_s is None else min(MAX_LOOP_S, duration_s + 30.0)
    interface = spec.interface  # auto: vcan0 when it is up, else the in-process virtual bus
    rtf = 0.0 if mode != "lockstep" else LOCKSTEP_REAL_TIME_FACTOR if real_time_factor is None else real_time_factor
    with HostLoop(scenario, mode=mode, interface=interface, channel=spec.channel, bitrate=spec.bitrate,
                  options=dict(spec.options), node_id=node_id, duration_s=loop_s, tap=tap,
                  real_time_factor=rtf) as loop:
        paced = "" if mode != "lockstep" else ", unpaced" if rtf == 0 else f", {rtf:g}x real time"
        yield loop.host, f"HIL loop on this machine ({mode}{paced}, {interface} bus)"
