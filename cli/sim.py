"""`ddmr sim`, `ddmr paper`, `ddmr study rates`: thin argument parsing over sim's library."""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import ConfigError
from common.jsonutil import jsonable
from common.progress import StderrProgress


def _out_dir(text: str) -> Path:
    path = Path(text)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", text, f"a directory that can be created ({exc.strerror})") from None
    return path



def _cmd_sim(args: argparse.Namespace) -> int:
    from sim.closed_loop import simulate
    from sim.controllers import make_controller
    from sim.metrics import compute_metrics, result_event_metrics
    from sim.scenario import load_scenario

    if args.duration is not None and not (math.isfinite(args.duration) and 0.01 <= args.duration <= 3600.0):
        raise ConfigError("--duration", args.duration, "seconds in [0.01, 3600]")
    sc = load_scenario(args.scenario, gains_preset=args.gains_preset)
    ctl = make_controller(args.controller, sc)
    out = _out_dir(args.out) if args.out is not None else None
    res = simulate(sc, ctl, duration_s=args.duration, progress=StderrProgress(f"sim {sc.name}/{ctl.name}"))
    m = compute_metrics(res)
    from sim.feasibility import run_warnings

    warnings = run_warnings(sc, t_s=res.t_s, saturated=res.saturated, window_start_s=m.window_start_s,
                            time_current_limited_s=res.time_current_limited_s, time_slipping_s=res.time_slipping_s)
    limits = {
        "time_current_limited_r_s": res.time_current_limited_s[0],
        "time_current_limited_l_s": res.time_current_limited_s[1],
        "time_slipping_r_s": res.time_slipping_s[0],
        "time_slipping_l_s": res.time_slipping_s[1],
    }
    events = [asdict(e) for e in result_event_metrics(res)]
    summary = jsonable({**m.to_dict(), "warnings": warnings, "limits": limits, "events": events,
                        "scenario_params": asdict(sc)})
    if out is not None:
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        np.savez_compressed(out / "timeseries.npz", allow_pickle=False, **res.arrays())
        from sim.plots import plot_result

        plot_result(res, out)
    if args.json:
        print(json.dumps(summary))
    else:
        settle = f"{m.settling_time_s:.3f} s" if m.settling_time_s is not None else "never"
        print(
            f"{sc.name} / {ctl.name}: position RMS {m.rms_position_error_m * 1e3:.3f} mm, "
            f"max {m.max_position_error_m * 1e3:.3f} mm (t >= {m.window_start_s:g} s), settles {settle}, "
            f"peak {m.max_abs_voltage_v:.1f} V, mean |du| {m.mean_abs_du_v:.3f} V, wall {m.wall_time_s:.2f} s"
            + (f"; wrote {out}" if out is not None else "")
        )
        for e in events:
            print("  " + _event_line(e))
        for w in warnings:
            print(f"warning: {w}")
    return 0


def _mm(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 1e3:.3f} mm"


def _sec(x: float | None) -> str:
    return "never" if x is None else f"{x:.3f} s"


def _event_line(e: dict[str, Any]) -> str:
    """One line per event of `ddmr sim`: its rejection figures (sim.metrics.EventMetrics)."""
    head = f"event {e['index']} ({e['kind']} at {e['t_s']:g} s): "
    if e["peak_position_error_m"] is None:
        return head + "after the run's end"
    integ = e["integral_position_error_2s_m_s"]
    return (head + f"peak {_mm(e['peak_position_error_m'])}, within 1 cm after {_sec(e['recovery_1cm_s'])}, "
            f"within 1 mm after {_sec(e['recovery_1mm_s'])}, integral over 2 s {integ * 1e3:.3f} mm s")


def _cmd_paper(args: argparse.Namespace) -> int:
    from studies.paper import run_paper

    out = _out_dir(args.out)
    bar = StderrProgress("paper")
    rep = run_paper(out, progress=lambda lab, f: bar.relabel(f"paper: {lab}")(f))
    print(rep.markdown)
    print(f"wrote {', '.join(str(p) for p in rep.files)}", file=sys.stderr)
    return 0


def _cmd_study_rates(args: argparse.Namespace) -> int:
    from sim.plots import plot_rate_study
    from sim.scenario import load_scenario
    from studies.study import (
        ENCODER_CPRS,
        INNER_RATES_HZ,
        rate_study,
        recommend_inner_rate,
        study_markdown,
    )

    sc = load_scenario(args.scenario)
    rates = tuple(args.inner_hz) if args.inner_hz else INNER_RATES_HZ
    cprs = tuple(args.cpr) if args.cpr else ENCODER_CPRS
    for hz in rates:
        if hz <= 0 or hz % sc.rates.outer_hz:
            raise ConfigError("--inner-hz", hz, f"a positive multiple of the outer rate {sc.rates.outer_hz} Hz")
    for c in cprs:
        if not 16 <= c <= (1 << 22):
            raise ConfigError("--cpr", c, f"an integer in [16, {1 << 22}]")
    if args.duration is not None and not (math.isfinite(args.duration) and 0.01 <= args.duration <= 3600.0):
        raise ConfigError("--duration", args.duration, "seconds in [0.01, 3600]")
    out = _out_dir(args.out)
    bar = StderrProgress("study")
    rows = rate_study(sc, inner_rates_hz=rates, encoder_cprs=cprs, duration_s=args.duration,
                      progress=lambda lab, f: bar.relabel(f"study: {lab}")(f))
    ref_cpr = sc.drive.encoder_cpr if sc.drive.encoder_cpr in cprs else max(cprs)
    rec = recommend_inner_rate(rows, cpr=ref_cpr)
    md = study_markdown(rows, scenario=sc.name, recommended=rec, cpr=ref_cpr)
    (out / "rates.md").write_text(md, encoding="utf-8")
    (out / "rates.json").write_text(json.dumps(jsonable({"rows": rows, "recommended_inner_hz": rec}), indent=2) + "\n")
    plot_rate_study(rows, out / "rates.png", cprs=cprs)
    print(md)
    return 0


def _cmd_study_encoders(args: argparse.Namespace) -> int:
    import time

    from sim.plots import plot_encoder_study
    from sim.scenario import load_scenario
    from studies.study_encoders import (
        ENCODER_CPRS,
        INNER_RATES_HZ,
        PICK_RATE_HZ,
        SCENARIOS,
        encoder_study,
        grid,
        pick_default,
        study_markdown,
    )

    scenarios = tuple(args.scenario) if args.scenario else SCENARIOS
    outer = {load_scenario(s).rates.outer_hz for s in scenarios}  # also checks each name
    rates = tuple(args.inner_hz) if args.inner_hz else INNER_RATES_HZ
    cprs = tuple(args.cpr) if args.cpr else ENCODER_CPRS
    for hz in rates:
        if hz <= 0 or any(hz % o for o in outer):
            raise ConfigError("--inner-hz", hz, f"a positive multiple of the outer rate(s) {sorted(outer)} Hz")
    for c in cprs:
        if not 16 <= c <= (1 << 22):
            raise ConfigError("--cpr", c, f"an integer in [16, {1 << 22}]")
    if args.duration is not None and not (math.isfinite(args.duration) and 0.01 <= args.duration <= 3600.0):
        raise ConfigError("--duration", args.duration, "seconds in [0.01, 3600]")
    for bw in args.pll_bw or ():
        if not (math.isfinite(bw) and 0.0 < bw <= 1e5):
            raise ConfigError("--pll-bw", bw, "rad/s in (0, 100000]")
    if not 1 <= args.jobs <= 64:
        raise ConfigError("--jobs", args.jobs, "an integer in [1, 64]")
    out = _out_dir(args.out)
    cells = grid(scenarios=scenarios, encoder_cprs=cprs, inner_rates_hz=rates,
                 estimators=tuple(args.estimator) if args.estimator else ("count-difference", "pll"),
                 controllers=tuple(args.controller) if args.controller else ("eso-smc", "baseline"),
                 pll_bandwidths_radps=tuple(args.pll_bw) if args.pll_bw else (None,), duration_s=args.duration)
    bar = StderrProgress("encoders")
    t0 = time.perf_counter()
    rows = encoder_study(cells, jobs=args.jobs,
                         progress=lambda i, n, lab: bar.relabel(f"encoders: {i}/{n} done ({lab})")(i / n))
    wall = time.perf_counter() - t0
    chosen, score = pick_default(rows)
    md = study_markdown(rows, chosen=chosen, score=score, wall_time_s=wall, jobs=args.jobs)
    (out / "encoders.md").write_text(md, encoding="utf-8")
    (out / "encoders.json").write_text(json.dumps(jsonable(
        {"rows": rows, "chosen_estimator": chosen, "score": score, "wall_time_s": wall, "jobs": args.jobs}),
        indent=2) + "\n", encoding="utf-8")
    plot_encoder_study(rows, out / "encoders.png", inner_hz=PICK_RATE_HZ if PICK_RATE_HZ in rates else rates[0])
    print(md)
    return 0


def register(subparsers: Any) -> None:
    from sim.controllers import CONTROLLER_NAMES
    from sim.params import GAIN_PRESETS

    p = subparsers.add_parser("sim", help="simulate one scenario with one float controller")
    p.add_argument("--scenario", required=True, metavar="NAME|PATH", help="shipped scenario name (e.g. paper-a) or a .toml path")
    p.add_argument("--controller", choices=CONTROLLER_NAMES, default="eso-smc", help="eso-smc: the paper's; baseline: PI cascade")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="override the scenario's duration [s]")
    p.add_argument("--gains-preset", choices=tuple(GAIN_PRESETS), default=None, metavar="P",
                   help=f"override the scenario's [gains] preset ({', '.join(GAIN_PRESETS)}; its own gain tables still win)")
    p.add_argument("--out", default=None, metavar="DIR", help="write summary.json, timeseries.npz and PNGs here")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=_cmd_sim)

    p = subparsers.add_parser("paper", help="regenerate the paper's Fig. 4 and a metrics table")
    p.add_argument("--out", required=True, metavar="DIR", help="write the Fig. 4 PNGs and paper_metrics.md here")
    p.set_defaults(func=_cmd_paper)

    p = subparsers.add_parser("study", help="parameter studies of the float reference")
    sub = p.add_subparsers(dest="study", required=True, parser_class=type(p))
    q = sub.add_parser("rates", help="inner-loop rate x encoder CPR sweep (ESO and tracking error)")
    q.add_argument("--out", required=True, metavar="DIR", help="write rates.md, rates.json and rates.png here")
    q.add_argument("--scenario", default="paper-a", metavar="NAME|PATH", help="base scenario (default paper-a)")
    q.add_argument("--inner-hz", type=int, nargs="+", default=None, metavar="HZ", help="inner rates to try (default 100 200 500 1000 2000)")
    q.add_argument("--cpr", type=int, nargs="+", default=None, help="encoder counts per wheel revolution to try (default 4096 16384 65536)")
    q.add_argument("--duration", type=float, default=None, metavar="S", help="seconds per run (default: the scenario's)")
    q.set_defaults(func=_cmd_study_rates)
    from sim.velocity import ESTIMATOR_KINDS

    q = sub.add_parser("encoders", help="encoder CPR x inner rate x velocity estimator x controller, picks the estimator")
    q.add_argument("--out", required=True, metavar="DIR", help="directory for encoders.md, encoders.json and plots")
    q.add_argument("--scenario", nargs="+", default=None, help="default: paper-a paper-b figure8")
    q.add_argument("--cpr", type=int, nargs="+", default=None, help="default: 1024 4096 16384 65536")
    q.add_argument("--inner-hz", type=int, nargs="+", default=None, metavar="HZ", help="default: 500 1000 2000")
    q.add_argument("--estimator", nargs="+", choices=ESTIMATOR_KINDS, default=None,
                   help="velocity estimators to compare (default: all)")
    q.add_argument("--controller", nargs="+", choices=CONTROLLER_NAMES, default=None,
                   help="controllers to compare (default: all)")
    q.add_argument("--duration", type=float, default=None, metavar="S", help="seconds per run (default: the scenario's)")
    q.add_argument("--pll-bw", type=float, nargs="+", default=None, metavar="RAD_S",
                   help="PLL bandwidths to compare (default: the scenario's)")
    q.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    q.set_defaults(func=_cmd_study_encoders)
