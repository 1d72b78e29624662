"""The whole robot on this machine with its reference coming from a host: the plant emulator
and the controller node (reference "host"), each in a thread with its own python-can bus on
one channel, and a HostNode on the same channel for the caller (what `ddmr ros` drives when
no real board is on the bus).

    with HostLoop(scenario, mode="realtime") as loop:
        loop.host.follow(samples)      # or set_velocity(v, w)
        while ...: loop.host.poll(0.005)

HostNode is not thread-safe: call it from one thread. Leaving the block asks for a
controlled stop (velocity 0) and waits up to `stop_timeout_s` for the robot to be at rest
(mode idle), then stops both nodes; the controller disables the drive on its way out.
A node that failed re-raises its error on leaving the block (`error` has it meanwhile).
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from types import TracebackType
from typing import Any

import can

from common.errors import ConfigError
from hil.bus import host_filters, open_bus
from hil.controller_node import ControllerNode, ControllerNodeConfig, make_node_controller
from hil.host_link import HostLinkError
from hil.host_node import HostNode
from hil.plant_node import PlantNode, PlantNodeConfig, check_real_time_factor
from protocol.codec import DEFAULT_NODE_ID
from protocol.params import NodeTimeouts
from sim.scenario import Scenario

LOOP_CONTROLLERS: tuple[str, ...] = ("fixed", "c")


class HostLoop:
    """Plant emulator + controller node (threads) + a connected HostNode, on one bus channel."""

    def __init__(
        self, scenario: Scenario, *, mode: str = "realtime", interface: str = "virtual", channel: str | None = None,
        bitrate: int | None = None, options: dict[str, Any] | None = None, node_id: int = DEFAULT_NODE_ID,
        controller: str = "fixed", duration_s: float = 3600.0, await_reference: bool | None = None,
        connect_timeout_s: float = 10.0, stop_timeout_s: float = 5.0,
        tap: Callable[[can.Message], None] | None = None, real_time_factor: float = 0.0,
    ) -> None:
        if controller not in LOOP_CONTROLLERS:
            raise ConfigError("controller", controller, f"one of {', '.join(LOOP_CONTROLLERS)} (the host sends fixed-point words)")
        if not 0.0 < duration_s <= 86400.0:
            raise ConfigError("duration_s", duration_s, "a number of seconds in (0, 86400]")
        check_real_time_factor("real_time_factor", real_time_factor, inner_dt_s=scenario.rates.inner_dt_s)
        self.scenario = scenario
        self.mode = mode
        self.real_time_factor = real_time_factor  # lockstep pacing (PlantNodeConfig)
        self._interface, self._channel, self._bitrate = interface, channel, bitrate
        self._options = dict(options or {})
        self._vchannel = f"hostloop-{uuid.uuid4().hex[:8]}"
        self.node_id = node_id
        self.controller_kind = controller
        self.n_steps = max(1, round(duration_s * scenario.rates.inner_hz))
        self.await_reference = await_reference
        self.connect_timeout_s = connect_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self._buses: list[can.BusABC] = []
        self._tap = tap  # every frame on the loop's bus, from a Notifier thread (a recorder's)
        self._notifier: can.Notifier | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._plant_stop = threading.Event()
        self.error: BaseException | None = None
        self.host: HostNode
        self.plant: PlantNode
        self.node: ControllerNode

    def _open(self, **extra: Any) -> can.BusABC:
        bus, _ = open_bus(self._interface, self._channel, bitrate=self._bitrate, options=self._options,
                          virtual_channel=self._vchannel, **extra)
        self._buses.append(bus)
        return bus

    def _guard(self, fn: Any) -> Any:
        def body() -> None:
            try:
                fn()
            except BaseException as exc:
                self.error = exc
                self._stop.set()
        return body

    def start(self) -> HostLoop:
        sc = self.scenario
        t = NodeTimeouts.for_mode(self.mode, inner_hz=sc.rates.inner_hz)
        try:
            if self._tap is not None:  # before the nodes: the handshake is recorded too
                self._notifier = can.Notifier(self._open(), [self._tap], timeout=0.05)
            self.plant = PlantNode(sc, self._open(), PlantNodeConfig(
                mode=self.mode, node_id=self.node_id, watchdog_timeout_s=t.watchdog_timeout_s,
                controller_lost_timeout_s=t.controller_lost_timeout_s, real_time_factor=self.real_time_factor))
            self.node = ControllerNode(sc, self._open(), make_node_controller(self.controller_kind, sc), ControllerNodeConfig(
                mode=self.mode, node_id=self.node_id, n_steps=self.n_steps, reference="host",
                await_reference=self.await_reference, feedback_timeout_s=t.feedback_timeout_s,
                safe_stop_after_s=t.safe_stop_after_s, startup_timeout_s=3600.0, record=False))
            self._threads = [
                threading.Thread(target=self._guard(lambda: self.plant.run(self._plant_stop)), name="hostloop-plant", daemon=True),
                threading.Thread(target=self._guard(lambda: self.node.run(self._stop)), name="hostloop-controller", daemon=True),
            ]
            for th in self._threads:
                th.start()
            self.host = HostNode(self._open(can_filters=host_filters(self.node_id)), sc, node_id=self.node_id)
            self.host.connect(timeout_s=self.connect_timeout_s)
        except BaseException:
            self.close()
            raise
        return self

    @property
    def running(self) -> bool:
        """Both nodes are still up (the controller ends after `duration_s`, or on an error)."""
        return all(th.is_alive() for th in self._threads) and self.error is None

    def close(self) -> None:
        """A controlled stop (if a host is connected), then both nodes down, buses closed."""
        host = getattr(self, "host", None)
        if host is not None and self.running and host.connected:
            try:
                host.stop()
                t_end = time.monotonic() + self.stop_timeout_s
                while time.monotonic() < t_end and self.running:
                    host.poll(0.01)
                    st = host.state
                    if st is not None and st.mode == "idle":
                        break
            except (can.CanError, HostLinkError):  # a dead bus: no stop reaches it; the nodes go down all the same
                pass
        self._stop.set()
        if len(self._threads) > 1:
            self._threads[1].join(timeout=10.0)
        time.sleep(0.02)  # let the drive answer the DISABLE
        self._plant_stop.set()
        if self._threads:
            self._threads[0].join(timeout=10.0)
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        for bus in self._buses:
            bus.shutdown()
        self._buses = []

    def __enter__(self) -> HostLoop:
        return self.start()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
        if self.error is not None and et is None:
            raise self.error
