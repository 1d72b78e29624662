"""The drive under test, as the battery sees it: a bus to it, and where the harness owns
the board's world, the voltage it applied (a `Probe`), its reboots and its hardware faults.

- `InProcessBoard`: a drive node of this process on python-can's `virtual` bus: the
  emulator's own drive (hil.plant_node.PlantNode, `--board python`) or the project's C kit
  on its host port (hil.c_drive_node.CDrivePlantNode, `--board c-kit`), realtime, with the
  project's plant. Its bus is behind a `GatedBus`, the board's CAN controller: bus-off
  drops every frame it sends or receives, and the harness's injections reach the node on
  the node's own thread, between two of its receive calls (where a board reads its
  status register), never concurrently with its other calls.
- `CommandBoard`: a board's own host build as a process (`--board-cmd CMD`), speaking the
  board link: the CAN bus is a hil.unixbus hub, the plant link serves the project's plant.
- `BusBoard`: a real board on a real bus (`--interface/--channel`): frames only; the cases
  that need the plant link, a reboot or fault injection are not run.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shlex
import shutil
import subprocess
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can

from common.errors import ConfigError, DdmrError
from conformance.plantlink import Hardware, PlantLinkServer, Probe
from hil.bus import open_bus
from hil.plant_node import PLANT_COLUMNS, PlantNode, PlantNodeConfig
from hil.runlog import TrajectoryLog
from hil.unixbus import HubThread, UnixHubBus
from protocol.codec import SESSION_MAX, new_session
from protocol.e2e import CanState
from sim.plant import Plant
from sim.scenario import Scenario

NodeFactory = Callable[..., PlantNode]  # (scenario, bus, config, *, sink) -> a drive node
_U_R = PLANT_COLUMNS.index("u_r_held_mv")
_U_L = PLANT_COLUMNS.index("u_l_held_mv")


class BoardError(DdmrError):
    """The board under test could not be started or reached."""


class Board:
    """What the cases use of a drive under test."""

    kind = "board"
    has_plant = False  # the harness sees the voltage applied (probe)
    can_reboot = False
    can_inject = False  # CAN status register, hardware fault causes

    def __init__(self, *, node_id: int, period_s: float, watchdog_s: float,
                 constants: tuple[int, int] = (0, 0)) -> None:
        self.node_id = node_id
        self.period_s = period_s
        self.watchdog_s = watchdog_s
        # the robot constants the drive must announce (counts per revolution, supply [mV]):
        # the plant's behind an in-process board or the plant link, the robot's on a real bus
        self.constants = constants
        self.probe = Probe()
        self.bus: can.BusABC | None = None  # the harness's side
        self.session = 0  # the drive's current session where the harness chose it (0: unknown)
        self.detail = ""

    def start(self) -> None:
        raise NotImplementedError

    def reboot(self) -> None:
        raise BoardError(f"{self.kind}: cannot reboot the drive")

    def set_can_state(self, state: CanState, tec: int = 0, rec: int = 0) -> None:
        raise BoardError(f"{self.kind}: cannot inject a CAN controller state")

    def set_fault_causes(self, causes: int) -> bool:
        """Hardware fault causes present now; False if this board cannot be told."""
        return False

    def rx_counters(self) -> dict[str, int] | None:
        """The drive's own receive counters where the harness can read them (in-process)."""
        return None

    def close(self) -> None:
        pass


class ProbeSink(TrajectoryLog):
    """The node's record rows, kept as probe samples (the voltage held in each period)."""

    def __init__(self, probe: Probe) -> None:  # no file: nothing of TrajectoryLog's is used
        self.probe = probe
        self.columns = PLANT_COLUMNS
        self._period = 0

    def append(self, row: Sequence[float]) -> None:
        self.probe.add(self._period, int(row[_U_R]), int(row[_U_L]))
        self._period += 1

    def close(self) -> None:
        pass


class GatedBus(can.BusABC):
    """A node's bus through its CAN controller: while `off` (bus-off) every send fails with
    ENETDOWN (SocketCAN's bus-off) and every frame received is dropped. `on_poll` runs on
    the node's thread at each receive call (the harness's injections)."""

    def __init__(self, inner: can.BusABC, on_poll: Callable[[], None]) -> None:
        self.inner = inner
        self.on_poll = on_poll
        self.off = False
        self.channel_info = f"gated {inner.channel_info}"
        self._can_protocol = can.CanProtocol.CAN_20
        super().__init__(channel="gated")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.on_poll()
        msg = self.inner.recv(timeout=timeout)
        if msg is not None and self.off:
            return None, False
        return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.off:
            raise can.CanOperationError("bus-off", error_code=errno.ENETDOWN)
        self.inner.send(msg, timeout=timeout)

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


def first_session() -> int:
    return new_session()


class InProcessBoard(Board):
    """A drive node of this process (realtime) on the in-process virtual bus."""

    has_plant = True
    can_reboot = True
    can_inject = True

    def __init__(self, kind: str, scenario: Scenario, factory: NodeFactory, *, node_id: int,
                 watchdog_s: float) -> None:
        super().__init__(node_id=node_id, period_s=scenario.rates.inner_dt_s, watchdog_s=watchdog_s)
        self.kind = kind
        self.scenario = scenario
        self.factory = factory
        self.channel = f"ddmr-conformance-{uuid.uuid4().hex[:10]}"
        self.node: PlantNode | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._gate: GatedBus | None = None
        self._pending: list[Callable[[PlantNode], None]] = []
        self._lock = threading.Lock()
        self.detail = f"{kind}: in-process realtime drive at {1.0 / self.period_s:.0f} Hz on virtual '{self.channel}'"

    def _apply(self) -> None:
        with self._lock:
            todo, self._pending = self._pending, []
        node = self.node
        if node is not None:
            for fn in todo:
                fn(node)

    def _boot(self, session: int, prev: PlantNode | None) -> None:
        inner, _ = open_bus("virtual", virtual_channel=self.channel)
        gate = GatedBus(inner, self._apply)
        cfg = PlantNodeConfig(mode="realtime", node_id=self.node_id, watchdog_timeout_s=self.watchdog_s,
                              session=session, record=False)
        self.probe.boot += 0 if prev is None else 1
        node = self.factory(self.scenario, gate, cfg, sink=ProbeSink(self.probe))
        if prev is not None:
            node.inherit_physics(prev)  # the same robot: a board rebooted on it
        self.node, self._gate, self.session = node, gate, session
        self._stop = threading.Event()
        self._thread = threading.Thread(target=node.run, args=(self._stop,), name=f"drive {self.kind}", daemon=True)
        self._thread.start()

    def start(self) -> None:
        if self.bus is None:
            self.bus, _ = open_bus("virtual", virtual_channel=self.channel)
        self._boot(first_session(), None)

    def _halt(self) -> PlantNode | None:
        node = self.node
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._gate is not None:
            self._gate.shutdown()
        self._gate, self._thread = None, None
        return node

    def reboot(self) -> None:
        prev = self._halt()
        self._boot(min(self.session + 1, SESSION_MAX), prev)

    def set_can_state(self, state: CanState, tec: int = 0, rec: int = 0) -> None:
        gate = self._gate

        def apply(node: PlantNode) -> None:
            if gate is None:
                return
            if state == CanState.BUS_OFF:
                gate.off = True  # the controller leaves the bus, then the board reads its status
                node.can_status(int(state), node.clock())
            else:
                gate.off = False
                node.can_status(int(state), node.clock())

        with self._lock:
            self._pending.append(apply)

    def set_fault_causes(self, causes: int) -> bool:
        node = self.node
        fn = getattr(node, "set_fault_causes", None)
        if fn is None:
            return False
        fn(causes)  # thread-safe by the drive's contract: applied at its next period
        return True

    def rx_counters(self) -> dict[str, int] | None:
        node = self.node
        return None if node is None else node.rx_counters().as_dict()

    def close(self) -> None:
        self._halt()
        self.node = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None


def _short_tmpdir() -> Path:
    """A directory for the sockets (sun_path holds 107 bytes: not under a deep TMPDIR)."""
    base = os.environ.get("TMPDIR") or "/tmp"
    if len(base) > 60:
        base = "/tmp"
    return Path(tempfile.mkdtemp(prefix="ddmr-conf-", dir=base))


class CommandBoard(Board):
    """A board's host build as a process (`--board-cmd CMD`) behind the board link."""

    kind = "board-cmd"
    has_plant = True
    can_reboot = True
    can_inject = True

    def __init__(self, command: str, scenario: Scenario, *, node_id: int, watchdog_s: float, period_us: int,
                 connect_timeout_s: float = 15.0) -> None:
        super().__init__(node_id=node_id, period_s=period_us * 1e-6, watchdog_s=watchdog_s)
        argv = shlex.split(command)
        if not argv:
            raise ConfigError("--board-cmd", command, "a command line (the board's host build)")
        self.argv = argv
        self.period_us = period_us
        self.connect_timeout_s = connect_timeout_s
        self.dir = _short_tmpdir()
        self.hub_path = str(self.dir / "bus.sock")
        self.link_path = str(self.dir / "plant.sock")
        self.hw = Hardware()
        self.plant = Plant(scenario)
        self.supply_v = scenario.drive.supply_v
        self.hub: HubThread | None = None
        self.link: PlantLinkServer | None = None
        self.proc: subprocess.Popen[bytes] | None = None
        self.boots = 0
        self.detail = f"board-cmd: {command!r} (hub {self.hub_path}, plant link {self.link_path})"

    def _spawn(self, session: int) -> None:
        assert self.link is not None
        self.link.serve_one()
        env = dict(os.environ)
        env.update(DDMR_CAN_HUB=self.hub_path, DDMR_PLANT_LINK=self.link_path, DDMR_NODE_ID=str(self.node_id),
                   DDMR_SESSION=str(session), DDMR_PERIOD_US=str(self.period_us),
                   DDMR_COUNTS_PER_REV=str(self.constants[0]), DDMR_SUPPLY_MV=str(self.constants[1]))
        log = open(self.dir / f"board-{self.boots}.log", "wb")
        try:
            self.proc = subprocess.Popen(self.argv, env=env, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL)
        except OSError as exc:
            raise BoardError(f"--board-cmd {self.argv[0]}: cannot start it: {exc.strerror}") from None
        finally:
            log.close()
        self.session = session
        deadline = time.monotonic() + self.connect_timeout_s
        while not self.link.connected.wait(0.05):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                why = (f"exited with {self.proc.returncode}" if self.proc.poll() is not None
                       else f"did not connect to the plant link in {self.connect_timeout_s:g} s")
                raise BoardError(f"--board-cmd: the board {why}; its output: {self.board_output()!r}")
        if self.link.error is not None:
            raise BoardError(f"--board-cmd: {self.link.error}")
        if self.link.period_us != self.period_us:
            self.detail += f"; the board says period {self.link.period_us} us (DDMR_PERIOD_US {self.period_us})"
        self.boots += 1

    def board_output(self, limit: int = 400) -> str:
        p = self.dir / f"board-{self.boots}.log"
        with contextlib.suppress(OSError):
            return p.read_bytes()[-limit:].decode("utf-8", "replace").strip()
        return ""

    def start(self) -> None:
        self.hub = HubThread(self.hub_path)
        self.link = PlantLinkServer(self.link_path, self.plant, self.supply_v, self.probe, self.hw)
        self.bus = UnixHubBus(channel=self.hub_path)
        self._spawn(first_session())

    def _stop_proc(self) -> int | None:
        """End the board: close its link (it exits 0), else SIGTERM, else SIGKILL."""
        if self.link is not None:
            self.link.drop()
        p = self.proc
        if p is None:
            return None
        for step in (p.wait, p.terminate, p.kill):
            try:
                if step is p.wait:
                    return p.wait(timeout=3.0)
                step()
                return p.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                continue
        return p.poll()

    def reboot(self) -> None:
        self._stop_proc()
        self.probe.boot += 1
        self._spawn(min(self.session + 1, SESSION_MAX))

    def set_can_state(self, state: CanState, tec: int = 0, rec: int = 0) -> None:
        self.hw.tec, self.hw.rec = tec, rec
        self.hw.can_state = int(state)

    def set_fault_causes(self, causes: int) -> bool:
        self.hw.fault_causes = causes
        return True

    def close(self) -> None:
        self._stop_proc()
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
        if self.link is not None:
            self.link.close()
        if self.hub is not None:
            self.hub.close()
        shutil.rmtree(self.dir, ignore_errors=True)


class BusBoard(Board):
    """A real board on a real bus: the harness sends and receives frames, nothing more."""

    kind = "bus"

    def __init__(self, *, interface: str, channel: str | None, bitrate: int | None, node_id: int,
                 watchdog_s: float, period_s: float, options: dict[str, Any] | None = None) -> None:
        super().__init__(node_id=node_id, period_s=period_s, watchdog_s=watchdog_s)
        self.interface, self.channel, self.bitrate, self.options = interface, channel, bitrate, options or {}

    def start(self) -> None:
        # python-can's virtual bus (a drive of this process, tests) names its channel separately
        if self.interface == "virtual" and self.channel:
            self.bus, self.detail = open_bus("virtual", virtual_channel=self.channel)
        else:
            self.bus, self.detail = open_bus(self.interface, self.channel, bitrate=self.bitrate, options=self.options)

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
