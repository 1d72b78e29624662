"""`ddmr firmware build|report`: thin CLI over verify.firmware_report (docs/FIRMWARE.md)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from cli.argtypes import in_range


def _build(args: argparse.Namespace) -> int:
    from hil.c_node import ensure_built
    from verify.firmware_report import build_all

    art = build_all()
    ensure_built()  # the SocketCAN controller node, on the protocol C of `ddmr protocol export`
    kit = art.build_dir / "host" / "libddmr_drive.so"
    opt = [art.host_replay_at(lv) for lv in ("O0", "Os", "O3")]
    for p in (art.host_lib, art.host_replay, *opt, art.host_replay_san, kit, art.m4_elf, art.m4_replay_elf,
              art.m4_bench_elf, art.socketcan_node):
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
    failed = [f"{k} false" for k in ("c_bit_exact", "m4_bit_exact", "sanitizers_clean") if not rep[k]]
    missing = [lv for lv in rep["opt_levels_checked"] if lv not in rep["opt_levels_bit_exact"]]
    if missing:
        failed.append(f"not bit-exact at -{', -'.join(missing)}")
    for key in ("misra_findings", "misra_stale_deviations"):
        if rep[key]:
            failed.append(f"{key} {rep[key]} (python3 -m firmware.misra lists them)")
    if rep["eva_alarms"]:
        failed.append(f"eva_alarms {rep['eva_alarms']} (firmware.eva.run_eva lists them)")
    if not failed:
        return 0
    print(f"ddmr firmware report: check failed: {'; '.join(failed)}", file=sys.stderr)
    return 1


def _cycles(args: argparse.Namespace) -> int:
    from sim.scenario import list_scenarios
    from verify.firmware_cycles import PRESETS, all_cycles, summary

    names = args.scenario or list_scenarios()
    presets = args.preset or list(PRESETS)

    def progress(r: Any, done: int, total: int) -> None:
        print(f"[{done}/{total}] {r.scenario} ({r.preset}): inner worst {r.inner_worst_cycles:,} "
              f"(tick {r.inner_worst_tick}), outer worst {r.outer_worst_cycles:,}"
              f"{'' if r.bit_exact else ' NOT BIT-EXACT'}", file=sys.stderr, flush=True)

    print(f"ddmr firmware cycles: {len(names) * len(presets)} whole runs, {args.jobs} at a time "
          "(a model run, a build, a QEMU replay each)", file=sys.stderr, flush=True)
    rep = summary(all_cycles(names, presets, jobs=args.jobs, progress=progress))
    if args.json:
        print(json.dumps(rep))
    else:
        print("| scenario | preset | ticks | inner worst (tick) | inner mean | outer worst (tick) | outer mean |")
        print("|---|---|---|---|---|---|---|")
        for r in rep["runs"]:
            print(f"| {r['scenario']} | {r['preset']} | {r['ticks']:,} | {r['inner_worst_cycles']:,} "
                  f"({r['inner_worst_tick']}) | {r['inner_mean_cycles']:,.1f} | {r['outer_worst_cycles']:,} "
                  f"({r['outer_worst_tick']}) | {r['outer_mean_cycles']:,.1f} |")
        at = rep["inner_tick_worst_at"]
        print(f"worst inner tick: {rep['inner_tick_cycles_worst']:,} cycles ({at['scenario']}, {at['preset']}, "
              f"tick {at['tick']}); worst outer tick: {rep['outer_tick_cycles_worst']:,}")
    if rep["all_bit_exact"]:
        return 0
    print("ddmr firmware cycles: check failed: a replay was not bit-exact with firmware_model", file=sys.stderr)
    return 1


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("firmware", help="C firmware: build every variant, report bit-exactness, size, cycles")
    sub = p.add_subparsers(dest="firmware_command", required=True)
    b = sub.add_parser("build", help="host library and trace runners (-O0/-O2/-Os/-O3, sanitizers), blank port, "
                                     "drive kit, Cortex-M4 images (QEMU mps2-an386)")
    b.set_defaults(func=_build)
    r = sub.add_parser("report", help="bit-exact checks (host at every -O level, sanitizers, QEMU), M4 sizes, "
                                      "symbols, instructions, cycles, stack")
    r.add_argument("--json", action="store_true", help="one JSON object on stdout")
    r.set_defaults(func=_report)
    c = sub.add_parser("cycles", help="estimated Cortex-M4 cycles of every tick of whole runs of the shipped "
                                      "scenarios (minutes: a QEMU replay of each)")
    from sim.scenario import list_scenarios

    c.add_argument("--scenario", action="append", choices=list_scenarios(), metavar="NAME",
                   help="a shipped scenario (repeatable; default: every one)")
    c.add_argument("--preset", action="append", choices=("default", "paper"),
                   help="the scenario's own gains (default) or Table 1's (paper); repeatable, default both")
    c.add_argument("--jobs", type=in_range(1, 16, unit="runs", integer=True), default=2,
                   help="runs at a time, 1..16 (default 2)")
    c.add_argument("--json", action="store_true", help="one JSON object on stdout")
    c.set_defaults(func=_cycles)
