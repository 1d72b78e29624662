"""`ddmr sweep`: robustness map over the load offset (thin parsing over studies.sweep)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import ConfigError
from common.jsonutil import jsonable
from common.progress import StderrProgress


def _cmd_sweep(args: argparse.Namespace) -> int:
    from studies.sweep import AXIS_LIMITS, SweepSpec, parse_range, run_sweep

    ranges = {}
    for name, flag, text in (("d_m", "--d", args.d), ("alpha_deg", "--alpha", args.alpha), ("ml_kg", "--ml", args.ml)):
        lo, hi, unit = AXIS_LIMITS[name]
        ranges[name] = parse_range(flag, text, lo, hi, unit)
    ctls = ("eso-smc", "baseline") if args.controller == "both" else (args.controller,)
    spec = SweepSpec(
        d_m=ranges["d_m"], alpha_deg=ranges["alpha_deg"], ml_kg=ranges["ml_kg"], n_per_axis=args.n,
        controllers=ctls, duration_s=args.duration, scenario=args.scenario,
    )
    spec.validate()
    out: Path | None = None
    if args.out is not None:
        out = Path(args.out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError("--out", args.out, f"a directory that can be created ({exc.strerror})") from None
    bar = StderrProgress(f"sweep {spec.n_cases} cases x {len(ctls)} controller(s)")
    if args.scheduler == "serial" and args.workers is None and args.chunk is None:
        res = run_sweep(spec, progress=bar)
    else:
        from studies.executor import Executor

        with Executor(args.scheduler, args.workers) as ex:
            print(f"sweep: {ex.label}", file=sys.stderr)
            chunk = args.chunk if args.chunk is not None else max(1, -(-spec.n_cases // max(1, ex.workers)))
            res = run_sweep(spec, progress=bar, executor=ex, chunk=chunk)
    summary = jsonable(res.summary())
    if out is not None:
        from studies.plots_sweep import plot_sweep
        from studies.sweep import cases_csv, cases_markdown, save_arrays

        (out / "sweep.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        (out / "sweep.md").write_text(res.markdown(), encoding="utf-8")
        (out / "sweep_cases.csv").write_text(cases_csv(res), encoding="utf-8")
        (out / "sweep_cases.md").write_text(cases_markdown(res), encoding="utf-8")
        np.savez_compressed(out / "sweep.npz", allow_pickle=False, **save_arrays(res))
        files = plot_sweep(res, out)
        print(f"wrote {out / 'sweep.json'}, sweep.md, sweep_cases.csv, sweep_cases.md, sweep.npz, {', '.join(p.name for p in files)}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    elif args.markdown:
        print(res.markdown(), end="")
    else:
        print(f"{spec.n_cases} cases, {res.duration_s:g} s each, {res.robot_steps_per_s:,.0f} robot-steps/s "
              f"(wall {res.wall_time_s:.1f} s)")
        for c, cs in summary["controllers"].items():
            w = cs["worst_case"]
            rms = cs["rms_position_error_m"]
            st = cs["settling_time_s"]
            print(
                f"  {c}: worst position RMS {'diverged' if rms is None else f'{rms * 1e3:.3f} mm'} at d = {w['d_m']:.3g} m, "
                f"alpha = {w['alpha_deg']:.3g} deg, m_l = {w['ml_kg']:.3g} kg; worst settling "
                f"{'never' if st is None else f'{st:.2f} s'} ({cs['n_never_settled']} never); "
                f"worst time saturated {cs['time_saturated_s']:.3f} s; {cs['n_diverged']} diverged"
            )
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="robustness map over the load offset (d, alpha, m_l): batch simulation + heatmaps",
        description=(
            "Run a grid of load cases through the vectorised batch simulator (sim.batch) and map "
            "position RMS, settling time and saturation. --n is the number of grid points per "
            "varied axis (an axis given as a single value A, or A:A, is held fixed), so the grid has "
            "n^k cases for k varied axes (default 5^3 = 125)."
        ),
    )
    p.add_argument("--scenario", default="paper-a", help="base scenario whose load is replaced (default paper-a)")
    p.add_argument("--d", default="0:0.15", metavar="A:B", help="load offset distance range [m] (default 0:0.15)")
    p.add_argument("--alpha", default="-90:90", metavar="A:B", help="load offset angle range [deg] (default -90:90; -180:180 is the whole circle, +180 not repeated)")
    p.add_argument("--ml", default="0:5", metavar="A:B", help="load mass range [kg] (default 0:5)")
    p.add_argument("--n", type=int, default=5, help="grid points per varied axis (default 5)")
    p.add_argument("--controller", choices=("eso-smc", "baseline", "both"), default="both", help="which controller(s) to sweep (default both)")
    p.add_argument("--duration", type=float, default=None, help="seconds per case (default: the scenario's)")
    p.add_argument("--out", default=None, help="write sweep.json, sweep.md, sweep_cases.csv/.md (every case), sweep.npz and heatmap PNGs here")
    p.add_argument("--scheduler", default="serial",
                   help="serial (this process, default), local (a Dask LocalCluster) or a Dask scheduler address; "
                        "the engine of ddmr montecarlo, same figures whichever")
    p.add_argument("--workers", type=int, default=None, help="local cluster worker processes (default: CPU count)")
    p.add_argument("--chunk", type=int, default=None, help="cases per task (default: the grid split evenly over the workers)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--json", action="store_true", help="print one JSON object (summary) on stdout")
    g.add_argument("--markdown", action="store_true", help="print the worst-case table as markdown")
    p.set_defaults(func=_cmd_sweep)
