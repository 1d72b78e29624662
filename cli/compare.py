"""`ddmr compare`: fixed point vs float on one scenario's closed loop (thin; see verify.compare)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from cli.exitcodes import CHECK_FAILED, OK
from common.errors import ConfigError
from common.jsonutil import jsonable
from common.progress import StderrProgress


def _cmd(args: argparse.Namespace) -> int:
    from sim.scenario import load_scenario
    from verify.compare import compare, compare_targets, report_markdown
    from verify.compare_plots import write_report

    if args.duration is not None and not (math.isfinite(args.duration) and 0.01 <= args.duration <= 3600.0):
        raise ConfigError("--duration", args.duration, "seconds in [0.01, 3600]")
    if not (math.isfinite(args.max_position_deviation_mm) and args.max_position_deviation_mm >= 0.0):
        raise ConfigError("--max-position-deviation-mm", args.max_position_deviation_mm, "a finite number >= 0")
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
    why = [f"{key}: {text}" for key, text, ok in
           compare_targets(res, max_position_deviation_m=args.max_position_deviation_mm / 1000.0) if not ok]
    if why:
        print(f"ddmr compare: check failed: {'; '.join(why)}", file=sys.stderr)
    return CHECK_FAILED if why else OK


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
    p.add_argument(
        "--max-position-deviation-mm", type=float, default=1.0, metavar="MM",
        help="target: fixed vs float max position deviation (default %(default)s; exit 1 above it, on an overflow, "
        "or with the fixed tracking RMS more than 10 %% away from the float one and farther from it than the floor "
        "run's max position deviation)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object with the headline figures")
    p.set_defaults(func=_cmd)
