"""`ddmr conformance`: the battery against one drive (thin; see conformance.battery)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from cli.argtypes import in_range, node_id
from common.errors import ConfigError
from common.jsonutil import jsonable
from common.progress import StderrProgress


def _cmd(args: argparse.Namespace) -> int:
    from conformance.battery import BatteryConfig, report_table, run_battery

    if args.board_cmd is not None:
        board = "cmd"
    elif args.interface is not None:
        board = "bus"
    else:
        board = args.board or "python"
    cfg = BatteryConfig(
        board=board, board_cmd=args.board_cmd, interface=args.interface, channel=args.channel, bitrate=args.bitrate,
        node_id=args.node_id, watchdog_ms=args.watchdog_ms, period_us=int(args.period_us), quick=args.quick,
        only=tuple(args.only or ()), counts_per_rev=args.counts_per_rev, supply_mv=args.supply_mv,
    )
    if args.interface is None:
        for flag, value in (("--counts-per-rev", args.counts_per_rev), ("--supply-mv", args.supply_mv)):
            if value is not None:
                raise ConfigError(flag, value, "only with --interface (a board-cmd or in-process drive has the "
                                  "harness's plant, whose constants it is given)")
    if args.interface is None:
        for flag, value in (("--channel", args.channel), ("--bitrate", args.bitrate)):
            if value is not None:
                raise ConfigError(flag, value, "only with --interface (a real board on a real bus)")
    cfg.validate()
    report = run_battery(cfg, progress=StderrProgress("conformance"))
    if args.json:
        print(json.dumps(jsonable(report), sort_keys=True))
    else:
        print(report_table(report))
    return 0 if report["all_passed"] else 1


def _bitrate(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer number of bit/s") from None
    if not 10_000 <= v <= 1_000_000:
        raise argparse.ArgumentTypeError(f"{text!r} must be bit/s in [10000, 1000000]")
    return v


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "conformance", help="run the conformance battery against one drive (docs/CONFORMANCE.md)",
        description="The controller side of the bus crafts every frame itself and checks what the drive does "
        "with it: handshake and version, enable/disable, watchdog timing, brake on expiry, replayed, stale, "
        "repeated, corrupted, wrong-DLC and foreign frames, counter wrap, reboots, bus-off, error-passive, "
        "fault classes, identity. Exit 0 only if every case that ran passed; cases a real bus cannot run are "
        "reported 'not run' and do not fail it.",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--board", choices=("python", "c-kit"), default=None,
                   help="an in-process drive: python (the emulator's own, default) or c-kit (the project's C kit "
                        "on its host port)")
    g.add_argument("--board-cmd", default=None, metavar="CMD",
                   help="a board's host build as a process speaking the board link (a Unix-socket CAN hub and "
                        "the plant link; docs/CONFORMANCE.md)")
    g.add_argument("--interface", default=None, metavar="NAME",
                   help="a real board on a real bus through this python-can interface (socketcan, pcan, ...)")
    p.add_argument("--channel", default=None, help="the interface's channel (with --interface)")
    p.add_argument("--bitrate", type=_bitrate, default=None, metavar="BIT/S", help="with --interface")
    p.add_argument("--node-id", type=node_id, default=1, help="the drive's node ID (default 1)")
    p.add_argument("--watchdog-ms", type=in_range(5, 1000, unit="ms"), default=50.0, metavar="MS",
                   help="the drive's watchdog (default 50, the protocol's)")
    p.add_argument("--period-us", type=in_range(100, 100_000, unit="us", integer=True), default=1000, metavar="US",
                   help="the drive period (--board-cmd: DDMR_PERIOD_US; default 1000)")
    p.add_argument("--counts-per-rev", type=in_range(1, 0xFFFFFF, unit="counts", integer=True), default=None, metavar="N",
                   help="with --interface: the encoder counts per wheel revolution the board must announce "
                   "(default: the paper-a robot's)")
    p.add_argument("--supply-mv", type=in_range(1, 0xFFFF, unit="mV", integer=True), default=None, metavar="MV",
                   help="with --interface: the supply the board must announce (default: the paper-a robot's)")
    p.add_argument("--quick", action="store_true",
                   help="shorter steady-state windows (watchdog: 0.15 s instead of 0.4 s of commands before the "
                        "trip; error-passive: 0.15 s instead of 0.3 s)")
    p.add_argument("--only", action="append", metavar="NAME",
                   help="run only this case (repeatable; the handshake always runs first; docs/CONFORMANCE.md "
                        "lists them)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(func=_cmd)
