"""`ddmr bench`: thin argument parsing over verify.bench (figures printed, nothing asserted)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from common.jsonutil import jsonable
from common.progress import StderrProgress


def _cmd_bench(args: argparse.Namespace) -> int:
    from verify.bench import REQUIRED_KEYS, BenchConfig, markdown, run_bench

    changes: dict[str, Any] = {"scenario": args.scenario, "vcan_vm": args.vcan_vm}
    if args.repeats is not None:
        changes["repeats"] = args.repeats
    cfg = BenchConfig.quick_config(**changes) if args.quick else BenchConfig(**changes)
    cfg.validate()
    from sim.scenario import load_scenario

    load_scenario(args.scenario)  # a typo is the user's error (exit 2), not a "missing" section
    if args.markdown_out is not None and not Path(args.markdown_out).parent.is_dir():
        # fail before minutes of measuring, not after
        raise ConfigError("--markdown-out", args.markdown_out, "a file in an existing directory")
    bar = StderrProgress("bench")
    rep = run_bench(cfg, progress=lambda label, f: bar.relabel(f"bench: {label}")(f))
    if args.markdown_out is not None:
        path = Path(args.markdown_out)
        try:
            path.write_text(splice_markdown(path, markdown(rep)), encoding="utf-8")
        except OSError as exc:
            raise ConfigError("--markdown-out", args.markdown_out, f"a writable file path ({exc.strerror})") from None
        print(f"wrote {path}", file=sys.stderr)
    if args.json:
        print(json.dumps(jsonable(rep.as_dict())))
    elif args.markdown:
        print(markdown(rep), end="")
    else:
        f = rep.figures
        m = f["machine"]
        print(f"{m['cpu_model']}, {m['cpu_cores']} cores, load {m['load_average_1_5_15']}; "
              f"Python {m['python']}, numpy {m['numpy']}" + ("  [--quick]" if cfg.quick else ""))
        for k in REQUIRED_KEYS:
            v = f.get(k)
            print(f"  {k:32s} {'null (' + rep.missing.get(k, '') + ')' if v is None else f'{v:,.3f}'}")
        for k, v in f.items():
            if k not in REQUIRED_KEYS and k not in ("machine", "quick"):
                print(f"  {k:32s} {v if not isinstance(v, float) else f'{v:,.3f}'}")
        for k, v in rep.missing.items():
            print(f"  missing {k}: {v}", file=sys.stderr)
    return 0


BEGIN = "<!-- ddmr bench --markdown: begin -->"
END = "<!-- ddmr bench --markdown: end -->"


def splice_markdown(path: Path, md: str) -> str:
    """The file's text with the block between BEGIN and END replaced by md (docs/PERFORMANCE.md
    keeps its prose around the generated tables); the whole file is md when it has no markers."""
    try:
        old = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return md
    if BEGIN not in old or END not in old:
        return md
    head, rest = old.split(BEGIN, 1)
    return f"{head}{BEGIN}\n\n{md.strip()}\n\n{END}{rest.split(END, 1)[1]}"


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "bench",
        help="benchmarks: firmware/float step, codec vs cantools, HIL lockstep/realtime, bus load, batch sim",
        description=(
            "Measure on this machine (medians over repeats) and print: firmware model and float "
            "controller step cost, codec vs cantools, HIL lockstep cycles/s (virtual bus; vcan0 when "
            "native, or in the QEMU VM with --vcan-vm), realtime loop period, period error and deadline "
            "misses at 1x and 2x the inner rate (20 s each), plain and tuned scheduling in the same run, "
            "and whether SCHED_FIFO was granted, bus load vs classic CAN at 500 kbit/s and 1 Mbit/s, batch "
            "simulator throughput. A piece that cannot run is reported as null with the reason."
        ),
    )
    p.add_argument("--scenario", default="paper-a", help="scenario for the step/HIL/batch runs (default paper-a)")
    p.add_argument("--quick", action="store_true", help="short runs and few repeats (seconds, for CI)")
    p.add_argument("--repeats", type=int, default=None, help="repeats per figure (default 7, --quick 3)")
    p.add_argument("--vcan-vm", action="store_true",
                   help="boot the QEMU VM (hil.vcan) for the vcan lockstep figure when vcan0 is not native")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--json", action="store_true", help="print one JSON object")
    g.add_argument("--markdown", action="store_true", help="print the figures as markdown tables (docs/PERFORMANCE.md)")
    p.add_argument("--markdown-out", default=None, metavar="FILE",
                   help="also write the markdown tables of this run to FILE (into its marked block if it has one)")
    p.set_defaults(func=_cmd_bench)
