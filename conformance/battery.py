"""Run the battery against one drive and report each case: result, evidence, bound."""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from common.errors import ConfigError, DdmrError
from conformance.boards import Board, BusBoard, CommandBoard, InProcessBoard, NodeFactory
from conformance.cases import CASE_NAMES, CASES, NOT_RUN_LINK, Case, Outcome
from conformance.harness import Harness
from protocol.codec import DEFAULT_NODE_ID, NODE_ID_MAX, PROTOCOL_VERSION
from protocol.params import NodeTimeouts
from sim.scenario import load_scenario

BOARDS: tuple[str, ...] = ("python", "c-kit")  # the in-process drives (--board)
PASS, FAIL, NOT_RUN = "pass", "fail", "not run"
_WATCHDOG_S = NodeTimeouts.for_mode("realtime").watchdog_timeout_s


@dataclass(frozen=True, kw_only=True)
class BatteryConfig:
    board: str = "python"  # BOARDS, or "cmd" (board_cmd) or "bus" (interface)
    board_cmd: str | None = None
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    node_id: int = DEFAULT_NODE_ID
    watchdog_ms: float = _WATCHDOG_S * 1e3  # the drive's watchdog [ms]
    period_us: int = 1000  # the drive period [us] (--board-cmd, --interface)
    scenario: str = "paper-a"  # the plant behind an in-process board or the plant link
    # the robot constants a real board must announce (DriveConstants); None: the scenario's
    counts_per_rev: int | None = None
    supply_mv: int | None = None
    quick: bool = False
    only: tuple[str, ...] = ()
    # an in-process drive other than the project's (tests plant defects with it)
    node_factory: NodeFactory | None = field(default=None, compare=False)

    def validate(self) -> None:
        if self.board not in (*BOARDS, "cmd", "bus"):
            raise ConfigError("--board", self.board, f"one of {', '.join(BOARDS)}")
        if self.board == "cmd" and not self.board_cmd:
            raise ConfigError("--board-cmd", self.board_cmd, "a command line")
        if not 0 <= self.node_id <= NODE_ID_MAX:
            raise ConfigError("--node-id", self.node_id, f"an integer in [0, {NODE_ID_MAX}]")
        if not 5.0 <= self.watchdog_ms <= 1000.0:
            raise ConfigError("--watchdog-ms", self.watchdog_ms, "a number of ms in [5, 1000]")
        if not 100 <= self.period_us <= 100_000:
            raise ConfigError("--period-us", self.period_us, "an integer in [100, 100000]")
        if self.counts_per_rev is not None and not 1 <= self.counts_per_rev <= 0xFFFFFF:
            raise ConfigError("--counts-per-rev", self.counts_per_rev, "an integer in [1, 16777215]")
        if self.supply_mv is not None and not 1 <= self.supply_mv <= 0xFFFF:
            raise ConfigError("--supply-mv", self.supply_mv, "an integer in [1, 65535]")
        for name in self.only:
            if name not in CASE_NAMES:
                raise ConfigError("--only", name, f"one of {', '.join(CASE_NAMES)}")


def make_board(cfg: BatteryConfig) -> Board:
    board = _make_board(cfg)
    sc = load_scenario(cfg.scenario)
    board.constants = (
        int(sc.drive.encoder_cpr) if cfg.counts_per_rev is None else cfg.counts_per_rev,
        round(sc.drive.supply_v * 1000.0) if cfg.supply_mv is None else cfg.supply_mv,
    )
    return board


def _make_board(cfg: BatteryConfig) -> Board:
    wd_s = cfg.watchdog_ms * 1e-3
    if cfg.board in BOARDS:
        sc = load_scenario(cfg.scenario)
        factory = cfg.node_factory
        if factory is None:
            if cfg.board == "c-kit":
                from hil.c_drive_node import CDrivePlantNode

                factory = CDrivePlantNode
            else:
                from hil.plant_node import PlantNode

                factory = PlantNode
        return InProcessBoard(cfg.board, sc, factory, node_id=cfg.node_id, watchdog_s=wd_s)
    if cfg.board == "cmd":
        assert cfg.board_cmd is not None
        return CommandBoard(cfg.board_cmd, load_scenario(cfg.scenario), node_id=cfg.node_id, watchdog_s=wd_s,
                            period_us=cfg.period_us)
    return BusBoard(interface=cfg.interface or "socketcan", channel=cfg.channel, bitrate=cfg.bitrate,
                    node_id=cfg.node_id, watchdog_s=wd_s, period_s=cfg.period_us * 1e-6)


def _missing(case: Case, board: Board) -> bool:
    have = {"plant"} if board.has_plant else set()
    if board.can_reboot:
        have.add("reboot")
    if board.can_inject:
        have.add("inject")
    return not case.needs <= have


def _row(case: Case, o: Outcome, wall_s: float) -> dict[str, Any]:
    result = NOT_RUN if o.passed is None else PASS if o.passed else FAIL
    return {"name": case.name, "result": result, "evidence": o.evidence, "bound": case.bound, "sends": case.what,
            "figures": o.figures, "wall_s": round(wall_s, 3)}


def run_battery(cfg: BatteryConfig, *, progress: Callable[[float], None] = lambda _f: None,
                board: Board | None = None) -> dict[str, Any]:
    """Every case (or cfg.only, the handshake always first) against the board; the report."""
    cfg.validate()
    t_start = time.monotonic()
    board = board or make_board(cfg)
    chosen = [c for c in CASES if not cfg.only or c.name in cfg.only or c.name == "handshake"]
    rows: list[dict[str, Any]] = []
    try:
        board.start()
        h = Harness(board, quick=cfg.quick)
        linked = True
        for i, case in enumerate(chosen):
            t0 = time.monotonic()
            if _missing(case, board):
                o = Outcome(None, NOT_RUN_LINK)
            elif not linked:
                o = Outcome(False, "not reached: no handshake with the drive")
            else:
                try:
                    o = case.run(h)
                except DdmrError as exc:
                    o = Outcome(False, f"error: {exc}")
                except Exception as exc:  # a harness fault is a failed case, with its place
                    where = traceback.extract_tb(exc.__traceback__)[-1]
                    o = Outcome(False, f"error: {type(exc).__name__}: {exc} ({where.name}:{where.lineno})")
            if case.name == "handshake" and not o.passed:
                linked = False
            rows.append(_row(case, o, time.monotonic() - t0))
            progress((i + 1) / len(chosen))
    finally:
        board.close()
    failed = sum(r["result"] == FAIL for r in rows)
    return {
        "board": cfg.board if cfg.board != "cmd" else "board-cmd",
        "board_detail": board.detail,
        "node_id": cfg.node_id,
        "watchdog_ms": cfg.watchdog_ms,
        "period_us": round(board.period_s * 1e6),
        "protocol_version": PROTOCOL_VERSION,
        "quick": cfg.quick,
        "cases": rows,
        "passed": sum(r["result"] == PASS for r in rows),
        "failed": failed,
        "not_run": [r["name"] for r in rows if r["result"] == NOT_RUN],
        "all_passed": failed == 0 and any(r["result"] == PASS for r in rows),
        "wall_s": round(time.monotonic() - t_start, 2),
    }


def report_table(report: dict[str, Any]) -> str:
    """The report as a markdown table: case, result, evidence (one line), bound."""
    lines = [
        f"ddmr conformance: {report['board_detail']}",
        f"node {report['node_id']}, watchdog {report['watchdog_ms']:g} ms, period {report['period_us']} us, "
        f"protocol {report['protocol_version']}",
        "",
        "| case | result | evidence | bound |",
        "|---|---|---|---|",
    ]
    for r in report["cases"]:
        ev = str(r["evidence"]).replace("|", "/")
        lines.append(f"| {r['name']} | {r['result']} | {ev} | {r['bound']} |")
    n = len(report["cases"])
    lines.append("")
    lines.append(f"{report['passed']} of {n} passed, {report['failed']} failed, {len(report['not_run'])} not run"
                 + (f" ({', '.join(report['not_run'])}: they do not fail the run)" if report["not_run"] else ""))
    return "\n".join(lines)
