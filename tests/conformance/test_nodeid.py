"""`ddmr protocol set-node-id` against the project's drives on a Unix-socket hub (real frames,
the CLI as a process): the drive in READY stores the new ID and reboots on it, and the tool
sees that boot; a drive that cannot store one and no drive at all each exit 1 naming why; bad
arguments exit 2 naming the flag."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from hil.c_drive_node import CDrivePlantNode
from hil.plant_node import PlantNode, PlantNodeConfig
from hil.unixbus import HubThread, default_path
from sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
NODES = {"python": PlantNode, "c": CDrivePlantNode}


class Board:
    """A drive on the hub that reboots on the node ID it stores (a board's NVM and reset)."""

    def __init__(self, hub: str, kind: str, node_id: int, *, can_store: bool = True) -> None:
        self.hub, self.kind, self.can_store = hub, kind, can_store
        self.stored: list[int] = []
        self.sessions: list[int] = []
        self.nodes: list[tuple[PlantNode, threading.Event, threading.Thread, can.BusABC]] = []
        self.boot(node_id, 1000)

    def boot(self, node_id: int, session: int) -> None:
        bus = can.Bus(interface="unix_hub", channel=self.hub)
        cfg = PlantNodeConfig(mode="lockstep", node_id=node_id, session=session, record=False)
        node = NODES[self.kind](load_scenario("paper-a"), bus, cfg,
                                store_node_id=self._store if self.can_store else None)
        stop = threading.Event()
        th = threading.Thread(target=node.run, args=(stop,), daemon=True)
        th.start()
        self.nodes.append((node, stop, th, bus))
        self.sessions.append(session)

    def _store(self, node_id: int) -> bool:
        # runs on the drive's own thread: the board resets once the NVM write is done
        self.stored.append(node_id)
        _node, stop, _th, _bus = self.nodes[-1]
        stop.set()
        threading.Thread(target=self.boot, args=(node_id, self.sessions[-1] + 1), daemon=True).start()
        return True

    def close(self) -> None:
        for _node, stop, th, bus in self.nodes:
            stop.set()
            th.join(timeout=5)
            bus.shutdown()


@pytest.fixture
def hub() -> Iterator[str]:
    with tempfile.TemporaryDirectory(prefix="ddmr-nid-") as d, HubThread(default_path(d)) as h:
        yield str(h.path)


def _tool(hub: str, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cli.main", "protocol", "set-node-id", "--interface", "unix_hub",
                           "--channel", hub, *argv], cwd=REPO, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("kind", ["python", "c"])
def test_the_drive_moves_to_the_new_id(hub: str, kind: str) -> None:
    b = Board(hub, kind, 1)
    try:
        res = _tool(hub, "--node-id", "1", "--new-node-id", "5", "--json")
        assert res.returncode == 0, res.stdout + res.stderr
        out: dict[str, Any] = json.loads(res.stdout)
        assert out["changed"] and out["new_node_id"] == 5 and out["new_session"] == 1001 and out["requests_sent"] == 1
        assert b.stored == [5]
    finally:
        b.close()


def test_a_board_that_cannot_store_an_id_exits_1(hub: str) -> None:
    b = Board(hub, "python", 1, can_store=False)
    try:
        res = _tool(hub, "--node-id", "1", "--new-node-id", "5", "--wait", "1.5")
        assert res.returncode == 1, res.stdout + res.stderr
        assert "no boot on node 5 within 1.5 s" in res.stdout and b.stored == []
    finally:
        b.close()


def test_no_drive_exits_1_naming_why(hub: str) -> None:
    res = _tool(hub, "--node-id", "3", "--new-node-id", "4", "--timeout", "0.5")
    assert res.returncode == 1 and "no drive answered on node 3 within 0.5 s" in res.stdout, res.stdout


@pytest.mark.parametrize(("argv", "flag"), [
    (["--node-id", "64", "--new-node-id", "1"], "--node-id"),
    (["--node-id", "1", "--new-node-id", "-1"], "--new-node-id"),
    (["--node-id", "1", "--new-node-id", "2", "--wait", "0"], "--wait"),
])
def test_bad_arguments_exit_2(hub: str, argv: list[str], flag: str) -> None:
    res = _tool(hub, *argv)
    assert res.returncode == 2 and flag in res.stderr and "Traceback" not in res.stderr, res.stderr
