"""`ddmr compare`: fixed point vs float on one scenario's closed loop (thin; see hil.compare)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from sim.errors import ConfigError
from sim.jsonutil import jsonable
from sim.progress import StderrProgress


def _cmd(args: argparse.Namespace) -> int:
    from hil.compare import compare, report_markdown
    from hil.compare_plots import write_report
    from sim.scenario import load_scenario

    if args.duration is not None and not (math.isfinite(args.duration) and 0.01 <= args.duration <= 3600.0):
        raise ConfigError("--duration", args.duration, "seconds in [0.01, 3600]")
    sc = load_scenario(args.scenario)
    res = compare(sc, duration_s=args.duration, progress=StderrProgress(f"compare {sc.name}"))
    out = Path(args.out) if args.out is not None else Path("out") / f"compare-{sc.name}"
    try:
        written = write_report(res, out)
    except OSError as exc:
        raise ConfigError("--out", str(out), f"a writable directory ({exc.strerror})") from None
    if args.json:
        print(json.dumps(jsonable({**res.summary(), "report": str(written[0])})))
    else:
        print(report_markdown(res).split("\n## ")[0].rstrip())
        print(f"\nreport: {written[0]}")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "compare",
        help="fixed-point firmware model vs the float controller on one scenario",
        description="Same plant, rates and encoder model; float eso-smc vs the integer firmware model. "
        "Writes compare.md and PNGs; --json prints the summary object.",
    )
    p.add_argument("--scenario", required=True, help="scenario name (sim/scenarios) or path to a .toml")
    p.add_argument("--out", help="report directory (default: out/compare-<scenario>)")
    p.add_argument("--duration", type=float, help="seconds to simulate (default: the scenario's)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the headline figures")
    p.set_defaults(func=_cmd)
