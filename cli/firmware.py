"""`ddmr firmware build|report`: thin CLI over verify.firmware_report (docs/FIRMWARE.md)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def _build(args: argparse.Namespace) -> int:
    from hil.c_node import ensure_built
    from verify.firmware_report import build_all

    art = build_all()
    ensure_built()  # the SocketCAN controller node, on the protocol C of `ddmr protocol export`
    for p in (art.host_lib, art.host_replay, art.host_replay_san, art.m4_elf, art.m4_replay_elf, art.m4_bench_elf,
              art.socketcan_node):
        print(p)
    return 0


def _report(args: argparse.Namespace) -> int:
    from verify.firmware_report import firmware_report

    rep = firmware_report()
    if args.json:
        print(json.dumps(rep))
    else:
        for k, v in rep.items():
            print(f"{k}: {v}")
    if rep["c_bit_exact"] and rep["m4_bit_exact"]:
        return 0
    print("ddmr firmware report: check failed: the C is not bit-exact with firmware_model "
          f"(c_bit_exact {rep['c_bit_exact']}, m4_bit_exact {rep['m4_bit_exact']})", file=sys.stderr)
    return 1


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("firmware", help="C firmware: build every variant, report bit-exactness, size, cycles")
    sub = p.add_subparsers(dest="firmware_command", required=True)
    b = sub.add_parser("build", help="host library and trace runners, blank port, Cortex-M4 images (QEMU mps2-an386)")
    b.set_defaults(func=_build)
    r = sub.add_parser("report", help="bit-exact checks (host, QEMU), M4 sizes, symbols, instructions, cycles")
    r.add_argument("--json", action="store_true", help="one JSON object on stdout")
    r.set_defaults(func=_report)
