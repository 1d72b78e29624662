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


@contextlib.contextmanager
def open_host(*, scenario: Scenario, spec: BusSpec, mode: str, target: str, node_id: int,
              duration_s: float | None, tap: Callable[[Any], None] | None = None) -> Iterator[tuple[HostLike, str]]:
    """(host, a line saying what runs) for the run; everything closed on exit (the loop's
    own controlled stop included). `tap`: called with every frame a handle of its own on the
    bus receives (a recorder's; on a board's bus, a second handle without filters)."""
    if target not in TARGETS:
        raise ConfigError("--target", target, f"one of {', '.join(TARGETS)}")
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
    with HostLoop(scenario, mode=mode, interface=interface, channel=spec.channel, bitrate=spec.bitrate,
                  options=dict(spec.options), node_id=node_id, duration_s=loop_s, tap=tap) as loop:
        yield loop.host, f"HIL loop on this machine ({mode}, {interface} bus)"
