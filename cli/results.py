"""`ddmr results`: docs/RESULTS.md, the controllers against each other (thin; see verify.results)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from cli.exitcodes import OK
from common.errors import ConfigError
from common.progress import StderrProgress


def _cmd(args: argparse.Namespace) -> int:
    from verify.results import run_results, write

    out = Path(args.out)
    try:
        (out / "results").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", str(out), f"a writable directory ({exc.strerror})") from None
    res = run_results(quick=args.quick, progress=StderrProgress("results"))
    paths = write(res, out)
    for p in paths:
        print(p)
    print(f"ddmr results: {res.wall_s:.0f} s", file=sys.stderr)
    return OK


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "results",
        help="run the controller comparisons of docs/RESULTS.md and write it",
        description="eso-smc (presets paper, quiet and gao) against the baseline PI: paper-a at 65536 and 4096 "
        "counts/rev (and at 4096 with the PLL at 150 rad/s), the event scenarios, the default load sweep, the "
        "start-up tail, and the twins (fixed point, C, HIL) with the gao and quiet presets. Writes "
        "OUT/RESULTS.md and OUT/results/*.png; `--out docs` regenerates the repository's copy. Two to five "
        "minutes.",
    )
    p.add_argument("--out", default="out/results", help="directory for RESULTS.md and results/ (default %(default)s)")
    p.add_argument("--quick", action="store_true", help="short runs and a 2x2x2 sweep (seconds; for tests)")
    p.set_defaults(func=_cmd)
