"""One HIL session with faults: plant emulator + controller node, each on its own bus
behind a FaultyBus, one thread each, with kill / restart of either node mid-run.

The nodes are the real ones (hil.plant_node, or with `drive="c"` the C drive-side kit behind
the same emulator, hil.c_drive_node; hil.controller_node) on real python-can buses: `virtual` (in-process) or `socketcan` (each node its own CAN_RAW socket, so the
acceptance filters are the kernel's). Threads, so that the matrix can sever a node at a
chosen step, inject faults on its bus and read its state; what a killed node looks like on
the bus (silence, no goodbye frame) is what `FaultyBus.sever()` produces. The matrix's
`*_process_kill` cases run the nodes as real processes instead (hil.faults.procnode) and
kill them with SIGKILL.
"""

from __future__ import annotations

import contextlib
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import numpy as np

from common.errors import DdmrError
from hil.bus import open_bus
from hil.controller_node import ControllerNode, ControllerNodeConfig, make_node_controller
from hil.faults.bus import DirectionFaults, FaultyBus
from hil.faults.stall import StallingBus, StallPlan
from hil.faults.tracking import TrackingReceiver, install_tracking
from hil.plant_node import PLANT_COLUMNS, PlantNode, PlantNodeConfig, PlantStats
from hil.timing import gc_frozen
from protocol.codec import CmdId, DriveState, frame_id, new_session
from protocol.e2e import E2EReceiver, RxCounters
from protocol.params import NodeTimeouts
from sim.scenario import Scenario

NODE_ID = 1
ID_CMD = frame_id(NODE_ID, CmdId.WHEEL_VOLTAGE_CMD)
ID_FB = frame_id(NODE_ID, CmdId.ENCODER_FEEDBACK)
ID_STATUS = frame_id(NODE_ID, CmdId.DRIVE_STATUS)
ID_CONTROL = frame_id(NODE_ID, CmdId.DRIVE_CONTROL)
ID_CTRL_HB = frame_id(NODE_ID, CmdId.CONTROLLER_HEARTBEAT)
ID_DIAG = frame_id(NODE_ID, CmdId.DRIVE_DIAGNOSTICS)
ID_DRIVE_SESSION = frame_id(NODE_ID, CmdId.DRIVE_SESSION)
ID_CTRL_SESSION = frame_id(NODE_ID, CmdId.CONTROLLER_SESSION)
ID_IDENTITY = frame_id(NODE_ID, CmdId.DRIVE_IDENTITY)
ID_CONSTANTS = frame_id(NODE_ID, CmdId.DRIVE_CONSTANTS)
TRACE_IDS = frozenset({ID_CMD, ID_FB, ID_STATUS, ID_CONTROL})


# the drive under test: the Python emulator's protocol logic, or the C drive-side kit
DRIVES: tuple[str, ...] = ("python", "c")


class DriveNode(Protocol):
    """What the matrix reads of a drive node (hil.plant_node.PlantNode and
    hil.c_drive_node.CDrivePlantNode): its counters (`stats`, `rx_counters()`), its state
    and session, its FAULT entries (`stats.fault_log`: node-clock time and flags, stamped
    once the drive is in FAULT: after every frame it sent before), its record, and the
    physics a restarted board inherits (`plant`, handed over by `inherit_physics`).
    `track_rx` hands it the harness's accounting receiver; `set_fault_causes` is the board's
    fault monitor (thread-safe)."""

    session: int
    state: DriveState
    stats: PlantStats
    rows: list[tuple[float, ...]]
    row_times: list[float]  # the node clock (perf_counter) when each row was recorded
    plant: Any

    def run(self, stop: threading.Event) -> PlantStats: ...

    def handle(self, msg: can.Message, now_s: float) -> None: ...

    def track_rx(self, tracker: E2EReceiver) -> None: ...

    def inherit_physics(self, prev: Any) -> None: ...

    @property
    def physics_running(self) -> bool: ...

    @property
    def physics_until_s(self) -> float: ...

    def rx_counters(self) -> RxCounters: ...

    def set_fault_causes(self, causes: int) -> None: ...


@dataclass(frozen=True, kw_only=True)
class NodeFaults:
    tx: DirectionFaults | None = None
    rx: DirectionFaults | None = None


@dataclass(frozen=True, kw_only=True)
class SessionConfig:
    scenario: Scenario
    mode: str = "lockstep"
    n_steps: int = 1000
    bus: str = "virtual"  # resolved interface: "virtual", "socketcan" or another python-can one
    channel: str = "vcan0"
    bitrate: int | None = None  # [bit/s] for adapters that take one from python-can
    seed: int = 0
    plant: NodeFaults = field(default_factory=NodeFaults)
    controller: NodeFaults = field(default_factory=NodeFaults)
    install_filters: bool = True
    auto_reenable: bool = True
    timeouts: NodeTimeouts | None = None  # None: NodeTimeouts.for_mode(mode)
    controller_kind: str = "fixed"
    drive: str = "python"  # DRIVES
    # host stalls: a blocking sleep in that node's own loop (hil.faults.stall)
    plant_stall: StallPlan | None = None
    controller_stall: StallPlan | None = None


class _Worker:
    """A node's thread; exceptions are kept for the session to re-raise."""

    def __init__(self, name: str, fn: Callable[[threading.Event], object]) -> None:
        self.stop = threading.Event()
        self.error: BaseException | None = None

        def body() -> None:
            try:
                fn(self.stop)
            except BaseException as exc:
                self.error = exc

        self.thread = threading.Thread(target=body, name=name, daemon=True)
        self.thread.start()

    def halt(self, timeout_s: float = 5.0) -> None:
        self.stop.set()
        self.thread.join(timeout=timeout_s)


class Session:
    """Use as a context manager: buses are closed on exit whatever happened."""

    def __init__(self, cfg: SessionConfig) -> None:
        self.cfg = cfg
        self.timeouts = cfg.timeouts or NodeTimeouts.for_mode(cfg.mode, inner_hz=cfg.scenario.rates.inner_hz)
        self.vchannel = f"ddmr-faults-{uuid.uuid4().hex[:10]}"
        self._buses: list[can.BusABC] = []
        self.plant_bus = self._faulty(cfg.plant, "plant")
        self.ctrl_bus = self._faulty(cfg.controller, "controller")
        # one set for both: a frame the plant's bus corrupts on send is checked at the controller
        self.suspects = self.plant_bus.suspects
        self.ctrl_bus.suspects = self.suspects
        self.replay_log = self.plant_bus.replay_log
        self.ctrl_bus.replay_log = self.replay_log
        self.plants: list[DriveNode] = []
        self._sessions: dict[str, int] = {}  # role -> the session of its latest boot
        self._last_session = 0
        self.plant_rx: list[TrackingReceiver] = []
        self.ctrls: list[ControllerNode] = []
        self.ctrl_rx: list[TrackingReceiver] = []
        self._plant_w: _Worker | None = None
        self._ctrl_w: _Worker | None = None
        self.events: list[tuple[float, str]] = []  # (time, what the session did)
        # host stalls: the wrapper each stalled node talks through (kept across restarts), and
        # a hook called in the stalled node's thread just before it sleeps (role, frame, s)
        self.stallers: dict[str, StallingBus] = {}
        self.on_stall: Callable[[str, int, float], None] | None = None
        self._gc = contextlib.ExitStack()

    def _faulty(self, nf: NodeFaults, role: str) -> FaultyBus:
        inner, _ = open_bus(self.cfg.bus, self.cfg.channel, bitrate=self.cfg.bitrate, virtual_channel=self.vchannel)
        try:
            fb = FaultyBus(inner, tx=nf.tx, rx=nf.rx, seed=f"{self.cfg.seed}-{role}", trace_ids=TRACE_IDS)
        except BaseException:
            inner.shutdown()
            raise
        self._buses.append(fb)
        return fb

    def _node_bus(self, role: str, bus: FaultyBus, plan: StallPlan | None) -> can.BusABC:
        """The bus the node talks to: its FaultyBus, behind a StallingBus if it is to stall."""
        if plan is None:
            return bus
        if role not in self.stallers:
            def hook(frame: int, stall_s: float) -> None:
                if self.on_stall is not None:
                    self.on_stall(role, frame, stall_s)

            self.stallers[role] = StallingBus(bus, plan, on_stall=hook)
            self._buses.append(self.stallers[role])  # closed with the session (the FaultyBus too)
        return self.stallers[role]

    def __enter__(self) -> Session:
        if self.cfg.mode == "lockstep":  # its nodes time out on a wall clock (hil.timing.gc_frozen)
            self._gc.enter_context(gc_frozen())
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for w in (self._ctrl_w, self._plant_w):
            if w is not None:
                w.halt()
        for b in self._buses:
            b.shutdown()
        self._buses.clear()
        self._gc.close()

    # --- nodes ---------------------------------------------------------------------

    def next_session(self, role: str) -> int:
        """A session for the next boot of `role`: strictly greater than every one this Session
        handed out, by at least 2^16 (a controller renews its own by + 1; a reboot after
        renewals must still be greater). Every boot after the first of either node is a
        reboot for the replay history of both buses (FaultyBus.mark_reboot)."""
        prev = self._sessions.get(role, 0)
        s = new_session(max(prev, self._last_session) + 0xFFFF)
        if prev:
            self.plant_bus.mark_reboot()
            self.ctrl_bus.mark_reboot()
        self._sessions[role] = s
        self._last_session = s
        return s

    def start_plant(self, *, keep_physics: bool = True) -> DriveNode:
        """Start a drive emulator (cfg.drive's protocol logic) on the plant bus; after a
        kill, a fresh board (INIT -> READY, counters zero) on the same robot: the physics
        carries on (keep_physics; realtime, through the outage at 0 V and from the new
        boot on, PlantNode.inherit_physics)."""
        t = self.timeouts
        cls: type[PlantNode] = PlantNode
        if self.cfg.drive == "c":
            from hil.c_drive_node import CDrivePlantNode

            cls = CDrivePlantNode
        node = cls(self.cfg.scenario, self._node_bus("plant", self.plant_bus, self.cfg.plant_stall), PlantNodeConfig(
            mode=self.cfg.mode, node_id=NODE_ID, watchdog_timeout_s=t.watchdog_timeout_s,
            controller_lost_timeout_s=t.controller_lost_timeout_s, install_filters=self.cfg.install_filters,
            session=self.next_session("plant"),  # a reboot's session is strictly greater
        ))
        if keep_physics and self.plants:
            node.inherit_physics(self.plants[-1])  # realtime: the robot's time runs through the outage
        self.plant_rx.append(install_tracking(node, self.suspects, self.replay_log))
        self.plants.append(node)
        self.plant_bus.heal()
        self._plant_w = _Worker("faults-plant", node.run)
        self.events.append((time.perf_counter(), "plant started"))
        return node

    def start_controller(self) -> ControllerNode:
        t = self.timeouts
        sc = self.cfg.scenario
        bus = self._node_bus("controller", self.ctrl_bus, self.cfg.controller_stall)
        node = ControllerNode(sc, bus, make_node_controller(self.cfg.controller_kind, sc), ControllerNodeConfig(
            mode=self.cfg.mode, node_id=NODE_ID, n_steps=self.cfg.n_steps,
            feedback_timeout_s=t.feedback_timeout_s, safe_stop_after_s=t.safe_stop_after_s,
            auto_reenable=self.cfg.auto_reenable, install_filters=self.cfg.install_filters,
            session=self.next_session("controller"),
        ))
        self.ctrl_rx.append(install_tracking(node, self.suspects, self.replay_log))
        self.ctrls.append(node)
        self.ctrl_bus.heal()
        self._ctrl_w = _Worker("faults-controller", node.run)
        self.events.append((time.perf_counter(), "controller started"))
        return node

    def kill_plant(self) -> float:
        """The drive goes silent at once (no goodbye frame); returns the kill time."""
        t = time.perf_counter()
        self.plant_bus.sever()
        if self._plant_w is not None:
            self._plant_w.halt()
            self._raise(self._plant_w)
        self.events.append((t, "plant killed"))
        return t

    def kill_controller(self) -> float:
        """The controller goes silent at once: its DISABLE on the way out never reaches the bus."""
        t = time.perf_counter()
        self.ctrl_bus.sever()
        if self._ctrl_w is not None:
            self._ctrl_w.halt()
            self._raise(self._ctrl_w)
        self.events.append((t, "controller killed"))
        return t

    @property
    def ctrl(self) -> ControllerNode:
        return self.ctrls[-1]

    @property
    def plant(self) -> DriveNode:
        return self.plants[-1]

    def wait_steps(self, n: int, timeout_s: float = 60.0) -> None:
        """Block until the current controller has run n steps (or it ended, or timeout)."""
        t_end = time.perf_counter() + timeout_s
        while self.ctrl.stats.steps < n:
            w = self._ctrl_w
            if w is not None and not w.thread.is_alive():
                self._raise(w)
                return
            if time.perf_counter() > t_end:
                raise DdmrError(f"fault session: controller stuck at step {self.ctrl.stats.steps} < {n}")
            time.sleep(0.002)

    def finish(self, timeout_s: float = 120.0) -> None:
        """Wait for the controller to complete its steps, let the drive see the DISABLE, stop it."""
        w = self._ctrl_w
        if w is not None:
            w.thread.join(timeout=timeout_s)
            if w.thread.is_alive():
                w.halt()
            self._raise(w)
        time.sleep(0.03)
        if self._plant_w is not None:
            self._plant_w.halt()
            self._raise(self._plant_w)

    @staticmethod
    def _raise(w: _Worker) -> None:
        if w.error is not None:
            raise w.error

    # --- results -------------------------------------------------------------------

    def plant_rows(self) -> dict[str, np.ndarray]:
        """Every plant sample of every drive instance, in order."""
        rows = [r for p in self.plants for r in p.rows]
        data = np.asarray(rows, dtype=float).reshape(-1, len(PLANT_COLUMNS))
        return {n: data[:, i].copy() for i, n in enumerate(PLANT_COLUMNS)}

    def counts(self) -> dict[str, Any]:
        return {"plant_bus": self.plant_bus.counts(), "controller_bus": self.ctrl_bus.counts()}
