"""`ddmr tune`: thin argument parsing over studies.tune; writes the tuned scenario and a report."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from common.errors import ConfigError, DdmrError
from common.jsonutil import jsonable
from common.progress import StderrProgress
from sim.scenario import Scenario
from studies.tune import DEFAULT_GROUPS, GROUPS, SEARCHED, GainSpec, Score, TuneResult, field_value


def quantizer_accepts(sc: Scenario) -> str | None:
    """None if the fixed-point firmware's quantizer takes the scenario's gains, else why not."""
    from firmware.fixed_controller import fixed_config

    try:
        fixed_config(sc)
    except DdmrError as exc:
        return str(exc)
    return None


def _gain_key(s: GainSpec) -> str:
    """The scenario file's key of a searched gain."""
    return f"estimator.{s.name}" if s.group == "estimator" else f"gains.{s.group}.{s.name}"


def _score_dict(prefix: str, s: Score) -> dict[str, Any]:
    return {f"rms_{prefix}_m": s.rms_m, f"mean_abs_du_{prefix}_v": s.mean_abs_du_v,
            f"time_saturated_{prefix}_s": s.time_saturated_s}


def verdicts(res: TuneResult) -> list[tuple[str, bool]]:
    """The issue's targets for a tuning run, each with pass/fail."""
    b, a = res.before, res.after
    out = [
        (f"tracking RMS at least 2x better: {b.rms_m * 1e3:.3f} -> {a.rms_m * 1e3:.3f} mm "
         f"({b.rms_m / a.rms_m:.2f}x)", a.rms_m * 2.0 <= b.rms_m),
        (f"no more chatter: mean |du| {b.mean_abs_du_v:.3f} -> {a.mean_abs_du_v:.3f} V", a.mean_abs_du_v <= b.mean_abs_du_v),
    ]
    for h in res.heldout:
        out.append((f"{h.name} no worse: {h.before.rms_m * 1e3:.3f} -> {h.after.rms_m * 1e3:.3f} mm",
                    h.after.rms_m <= h.before.rms_m))
    return out


def _validation_text(res: TuneResult) -> str:
    return ", ".join(f"{v.scenario.trajectory.kind} {v.scenario.duration_s:g} s" for v in res.validation)


def report_markdown(res: TuneResult, tuned_path: Path) -> str:
    sc = res.scenario
    rows = [("gains", "start", "tuned")]
    for s in SEARCHED:
        if s.group not in res.groups:
            continue
        rows.append((_gain_key(s), f"{field_value(sc, s):.5g}", f"{field_value(res.tuned, s):.5g}"))
    lines = [
        f"# Gain tuning: {sc.name}",
        "",
        f"`ddmr tune --scenario {sc.source or sc.name}`: {res.candidates_run} candidates in "
        f"{len(res.best_cost_per_generation)} generations on the batch simulator ({res.engine}), "
        f"{res.rejected_by_quantizer} samples rejected by the fixed-point quantizer before simulating, "
        f"{res.wall_time_s:.0f} s. Inner rate {sc.rates.inner_hz} Hz, {sc.drive.encoder_cpr} counts/rev, "
        f"{sc.drive.supply_v:g} V. Gains searched: {', '.join(res.groups)} (the others as given). "
        "Figures below from the scalar float simulator, t >= 5 s.",
        "",
        "| path | RMS start [mm] | RMS tuned [mm] | mean abs du start [V] | tuned [V] | at limit start [s] | tuned [s] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, b, a in [("training: " + sc.trajectory.kind, res.before, res.after)] + [
        (h.name + ": " + h.scenario.trajectory.kind, h.before, h.after) for h in res.validation + res.heldout
    ]:
        lines.append(f"| {name} | {b.rms_m * 1e3:.3f} | {a.rms_m * 1e3:.3f} | {b.mean_abs_du_v:.3f} | "
                     f"{a.mean_abs_du_v:.3f} | {b.time_saturated_s:.2f} | {a.time_saturated_s:.2f} |")
    if res.validation:
        lines += ["", f"From generation {res.warm_generations + 1} on, the search scored the validation paths "
                  f"({_validation_text(res)}) besides the training path: a candidate pays for tracking them worse "
                  "or chattering more than the start gains. The held-out paths it never ran."]
    lines += ["", "Targets:", ""]
    lines += [f"- {'PASS' if ok else 'FAIL'}: {text}" for text, ok in verdicts(res)]
    lines += ["", "| gain | start | tuned |", "|---|---:|---:|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows[1:]]
    lines += ["", f"Tuned scenario: `{tuned_path.name}`. Plots: xy.png, errors.png, voltages.png, convergence.png.", ""]
    return "\n".join(lines)


def _cmd_tune(args: argparse.Namespace) -> int:
    from sim.scenario import load_scenario
    from sim.template import scenario_toml
    from studies.plots_tune import plot_tune
    from studies.tune import tune

    sc = load_scenario(args.scenario)
    out = Path(args.out) if args.out is not None else Path("out") / "tune" / sc.name
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", str(out), f"a directory that can be created ({exc.strerror})") from None
    bar = StderrProgress(f"tune {sc.name}")
    res = tune(sc, accept=quantizer_accepts, population=args.population, generations=args.generations,
               seed=args.seed, groups=None if args.gains is None else tuple(g.strip() for g in args.gains.split(",") if g.strip()),
               validation=args.validation, progress=lambda lab, f: bar.relabel(f"tune {sc.name}: {lab}")(f))
    tuned_sc = replace(res.tuned, name=f"{sc.name}-tuned",
                       description=f"{sc.description} (gains from ddmr tune)")
    tuned_path = out / f"{sc.name}-tuned.toml"
    header = (
        f"Written by `ddmr tune --scenario {sc.source or sc.name} --gains {','.join(res.groups)} "
        f"--population {args.population} --generations {args.generations} --seed {args.seed}"
        f"{'' if args.validation else ' --no-validation'}`:",
        f"position RMS {res.before.rms_m * 1e3:.3f} -> {res.after.rms_m * 1e3:.3f} mm, mean |du| "
        f"{res.before.mean_abs_du_v:.3f} -> {res.after.mean_abs_du_v:.3f} V (t >= 5 s; tune.md has the held-out paths).",
    )
    tuned_path.write_text(scenario_toml(tuned_sc, header=header), encoding="utf-8")
    md = report_markdown(res, tuned_path)
    (out / "tune.md").write_text(md, encoding="utf-8")
    plot_tune(res, out)
    from sim.batch import resolve_engine

    summary = {
        "scenario": sc.name,
        **_score_dict("before", res.before),
        **_score_dict("after", res.after),
        "tuned_scenario": str(tuned_path),
        "heldout": [{"name": h.name, "trajectory": h.scenario.trajectory.kind,
                     **_score_dict("before", h.before), **_score_dict("after", h.after)} for h in res.heldout],
        "validation": [{"name": h.name, "trajectory": h.scenario.trajectory.kind, "duration_s": h.scenario.duration_s,
                        **_score_dict("before", h.before), **_score_dict("after", h.after)} for h in res.validation],
        "targets": [{"target": t, "pass": ok} for t, ok in verdicts(res)],
        "gain_groups": list(res.groups),
        "gains": [{"gain": _gain_key(s), "start": field_value(sc, s), "tuned": field_value(res.tuned, s)}
                  for s in SEARCHED if s.group in res.groups],
        "candidates_run": res.candidates_run,
        "rejected_by_quantizer": res.rejected_by_quantizer,
        "best_cost_per_generation": list(res.best_cost_per_generation),
        "warm_generations": res.warm_generations,
        "engine": res.engine,
        "batch_engine": resolve_engine("auto"),
        "wall_time_s": res.wall_time_s,
    }
    (out / "tune.json").write_text(json.dumps(jsonable(summary), indent=2) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(jsonable(summary)))
    else:
        print(md)
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("tune", help="search the controller's gains for a scenario's robot (batch simulator)")
    p.add_argument("--scenario", required=True, metavar="NAME|PATH", help="shipped scenario name or a .toml path")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="tuned scenario, tune.md, tune.json and plots (default out/tune/NAME)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--population", type=int, default=48, metavar="N", help="candidates per generation (batch lanes)")
    p.add_argument("--generations", type=int, default=10, metavar="G", help="search steps (default %(default)s)")
    p.add_argument("--seed", type=int, default=1, help="random seed of the search (default %(default)s)")
    p.add_argument("--gains", default=None, metavar="GROUPS",
                   help=f"comma-separated gain groups to search, of {','.join(GROUPS)} (default: "
                   f"{','.join(DEFAULT_GROUPS)}, plus estimator (the PLL bandwidth) when the scenario's estimator is the PLL)")
    p.add_argument("--validation", action=argparse.BooleanOptionalAction, default=True,
                   help="from the second half of the generations on, score every candidate on two validation paths "
                   "(a circle and a line, unlike the held-out ones) besides the training path: it pays for tracking them "
                   "worse or chattering more than the start gains, so the gains, the kinematic ones above all, are not "
                   "fitted to one path alone (default: on)")
    p.set_defaults(func=_cmd_tune)
