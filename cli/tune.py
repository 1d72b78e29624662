"""`ddmr tune`: thin argument parsing over studies.tune; writes the tuned scenario and a report."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from common.jsonutil import jsonable
from common.progress import StderrProgress
from firmware.fixed_controller import quantizer_accepts
from sim.scenario import Scenario
from studies.tune import (
    BASELINE_DEFAULT_GROUPS,
    BASELINE_GROUPS,
    CONTROLLERS,
    DEFAULT_GROUPS,
    GROUPS,
    GainSpec,
    Score,
    TuneResult,
    field_value,
    geometry_text,
    path_geometry,
    searched_for,
)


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
    return "; ".join(f"{v.name}: {geometry_text(path_geometry(v.scenario))}" for v in res.validation)


def report_markdown(res: TuneResult, tuned_path: Path) -> str:
    sc = res.scenario
    rows = [("gains", "start", "tuned")]
    for s in searched_for(res.controller):
        if s.group not in res.groups:
            continue
        rows.append((_gain_key(s), f"{field_value(sc, s):.5g}", f"{field_value(res.tuned, s):.5g}"))
    lines = [
        f"# Gain tuning: {sc.name} ({res.controller})",
        "",
        f"`ddmr tune --scenario {sc.source or sc.name} --controller {res.controller}`: {res.candidates_run} candidates in "
        f"{len(res.best_cost_per_generation)} generations on the batch simulator ({res.engine}), "
        f"{res.rejected_by_quantizer} samples rejected by the fixed-point quantizer before simulating, "
        f"{res.wall_time_s:.0f} s. Inner rate {sc.rates.inner_hz} Hz, {sc.drive.encoder_cpr} counts/rev, "
        f"{sc.drive.supply_v:g} V. Gains searched: {', '.join(res.groups)} (the others as given). "
        f"Figures below from the scalar float simulator, {res.controller} runs, t >= 5 s.",
        "",
        "| path | geometry | RMS start [mm] | RMS tuned [mm] | mean abs du start [V] | tuned [V] "
        "| at limit start [s] | tuned [s] |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    train = f"{sc.trajectory.kind}, {sc.duration_s:g} s (the scenario's)"
    for name, geo, b, a in [("training", train, res.before, res.after)] + [
        (h.name, geometry_text(path_geometry(h.scenario)), h.before, h.after) for h in res.validation + res.heldout
    ]:
        lines.append(f"| {name} | {geo} | {b.rms_m * 1e3:.3f} | {a.rms_m * 1e3:.3f} | {b.mean_abs_du_v:.3f} | "
                     f"{a.mean_abs_du_v:.3f} | {b.time_saturated_s:.2f} | {a.time_saturated_s:.2f} |")
    lines += ["", "The validation and held-out paths start as the training run starts relative to its reference "
              "(the same offset in the reference's frame, heading error and initial velocities). \"At limit\": "
              "time with a wheel voltage at the supply within the metrics window (t >= 5 s)."]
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


def _with_header(text: str, header: tuple[str, ...]) -> str:
    return "".join(f"# {line}\n" for line in header) + "#\n" + text


def edited_copy(source: Path, values: dict[tuple[str, str], Any], header: tuple[str, ...],
                fallback: Scenario) -> tuple[str, bool]:
    """The source file's own text with `values` set (its comments kept), under `header`;
    (text, True). A layout the in-place editor cannot edit: the generated template of
    `fallback` instead, (text, False)."""
    from sim.template import scenario_toml
    from sim.toml_edit import TomlEditError, set_values

    try:
        return _with_header(set_values(source.read_text(encoding="utf-8"), values), header), True
    except (TomlEditError, OSError, UnicodeDecodeError):
        return scenario_toml(fallback, header=header), False


def _write(path: Path, text: str) -> None:
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise ConfigError("--out", str(path.parent), f"a writable directory ({exc.strerror})") from None


def _cmd_apply(args: argparse.Namespace) -> int:
    """--apply TUNED --to OTHER: TUNED's [gains.*] into a copy of OTHER (same robot only)."""
    from sim.scenario import load_scenario, scenario_path
    from studies.tune import ROBOT_SECTIONS, all_gain_values, robot_difference

    if args.to is None:
        raise ConfigError("--to", None, "the scenario file the gains of --apply go into (--apply TUNED --to OTHER.toml)")
    tuned_path, other_path = scenario_path(args.apply), scenario_path(args.to)
    tuned, other = load_scenario(tuned_path), load_scenario(other_path)
    diff = robot_difference(tuned, other)
    if diff is not None:
        raise ConfigError("--to", str(other_path),
                          f"a scenario of the same robot as {tuned_path.name} ([{'], ['.join(ROBOT_SECTIONS)}] equal): "
                          f"{diff.replace('the first', '--apply').replace('the second', '--to')}")
    values: dict[tuple[str, str], Any] = dict(all_gain_values(tuned))
    carried = sorted({t for t, _ in values})
    if tuned.estimator.kind == "pll" and other.estimator.kind == "pll":
        values[("estimator", "bandwidth_radps")] = tuned.estimator.bandwidth_radps  # a searched gain too
        carried.append("estimator.bandwidth_radps")
    name = f"{other.name}-tuned"
    values[("", "name")] = name
    values[("", "description")] = f"{other.description} (gains from {tuned_path.name})"
    out_dir = Path(args.out) if args.out is not None else other_path.parent
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", str(out_dir), f"a directory that can be created ({exc.strerror})") from None
    dest = out_dir / f"{other_path.stem}-tuned.toml"
    if dest.resolve() in (other_path.resolve(), tuned_path.resolve()):
        raise ConfigError("--out", str(out_dir), f"a directory where {dest.name} is neither --apply's nor --to's file")
    from dataclasses import replace as dc_replace

    fallback = dc_replace(other, name=name, gains=tuned.gains, description=values[("", "description")],
                          estimator=dc_replace(other.estimator, bandwidth_radps=tuned.estimator.bandwidth_radps)
                          if "estimator.bandwidth_radps" in carried else other.estimator)
    header = (f"Written by `ddmr tune --apply {args.apply} --to {args.to}`: {other_path.name} with the gains of "
              f"{tuned_path.name} ({', '.join(carried)}).",)
    text, kept = edited_copy(other_path, values, header, fallback)
    _write(dest, text)
    load_scenario(dest)  # what was written reads back as a scenario
    path = str(dest.resolve())
    if args.json:
        print(json.dumps({"applied_from": str(tuned_path.resolve()), "applied_to": str(other_path.resolve()),
                          "tuned_scenario": path, "carried": carried, "comments_kept": kept}))
    else:
        print(f"{other_path.name} with the gains of {tuned_path.name} ({', '.join(carried)}; "
              f"{'its comments kept' if kept else 'rewritten from the template: its layout could not be edited in place'})")
        print(f"tuned scenario: {path}")
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    if args.apply is not None:
        return _cmd_apply(args)
    if args.to is not None:
        raise ConfigError("--to", args.to, "only with --apply TUNED")
    from sim.scenario import load_scenario, scenario_path
    from studies.plots_tune import plot_tune
    from studies.tune import gain_values, tune

    source = scenario_path(args.scenario)
    sc = load_scenario(source)
    out = Path(args.out) if args.out is not None else Path("out") / "tune" / sc.name
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", str(out), f"a directory that can be created ({exc.strerror})") from None
    bar = StderrProgress(f"tune {sc.name}")
    res = tune(sc, accept=quantizer_accepts, population=args.population, generations=args.generations,
               seed=args.seed, groups=None if args.gains is None else tuple(g.strip() for g in args.gains.split(",") if g.strip()),
               validation=args.validation, progress=lambda lab, f: bar.relabel(f"tune {sc.name}: {lab}")(f),
               controller=args.controller)
    tuned_sc = replace(res.tuned, name=f"{sc.name}-tuned",
                       description=f"{sc.description} (gains from ddmr tune)")
    tuned_path = out / f"{sc.name}-tuned.toml"
    header = (
        f"Written by `ddmr tune --scenario {args.scenario} --controller {res.controller} "
        f"--gains {','.join(res.groups)} --population {args.population} --generations {args.generations} "
        f"--seed {args.seed}{'' if args.validation else ' --no-validation'}`:",
        f"{res.controller} position RMS {res.before.rms_m * 1e3:.3f} -> {res.after.rms_m * 1e3:.3f} mm, mean |du| "
        f"{res.before.mean_abs_du_v:.3f} -> {res.after.mean_abs_du_v:.3f} V (t >= 5 s; tune.md has the held-out paths).",
    )
    values: dict[tuple[str, str], Any] = dict(gain_values(res.tuned, res.controller, res.groups))
    values[("", "name")], values[("", "description")] = tuned_sc.name, tuned_sc.description
    text, kept = edited_copy(source, values, header, tuned_sc)
    _write(tuned_path, text)
    md = report_markdown(res, tuned_path)
    (out / "tune.md").write_text(md, encoding="utf-8")
    plot_tune(res, out)
    from sim.batch import resolve_engine

    summary = {
        "scenario": sc.name,
        "controller": res.controller,
        **_score_dict("before", res.before),
        **_score_dict("after", res.after),
        "tuned_scenario": str(tuned_path.resolve()),
        "comments_kept": kept,
        "training": {"kind": sc.trajectory.kind, "duration_s": sc.duration_s},
        "heldout": [{"name": h.name, "trajectory": h.scenario.trajectory.kind, "geometry": path_geometry(h.scenario),
                     **_score_dict("before", h.before), **_score_dict("after", h.after)} for h in res.heldout],
        "validation": [{"name": h.name, "trajectory": h.scenario.trajectory.kind, "duration_s": h.scenario.duration_s,
                        "geometry": path_geometry(h.scenario),
                        **_score_dict("before", h.before), **_score_dict("after", h.after)} for h in res.validation],
        "targets": [{"target": t, "pass": ok} for t, ok in verdicts(res)],
        "gain_groups": list(res.groups),
        "gains": [{"gain": _gain_key(s), "start": field_value(sc, s), "tuned": field_value(res.tuned, s)}
                  for s in searched_for(res.controller) if s.group in res.groups],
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
        print(f"tuned scenario: {tuned_path.resolve()}"
              + ("" if kept else " (rewritten from the template: the source's layout could not be edited in place)"))
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("tune", help="search the controller's gains for a scenario's robot (batch simulator)")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--scenario", default=None, metavar="NAME|PATH",
                      help="shipped scenario name or a .toml path to tune (this or --apply)")
    p.add_argument("--controller", choices=CONTROLLERS, default="eso-smc",
                   help="whose gains to search: eso-smc (default) or the PI baseline ([gains.baseline]; so that a "
                   "comparison with the baseline is between two tuned controllers)")
    what.add_argument("--apply", default=None, metavar="TUNED",
                   help="search nothing: carry the [gains.*] (and a PLL bandwidth) of the scenario TUNED into a "
                   "copy of --to's, refused unless both are the same robot ([motor], [robot] and [drive] equal)")
    p.add_argument("--to", default=None, metavar="OTHER.toml",
                   help="with --apply: the scenario the gains go into; written as OTHER-tuned.toml beside it (or in "
                   "--out), its comments kept")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="tuned scenario, tune.md, tune.json and plots (default out/tune/NAME)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--population", type=int, default=48, metavar="N", help="candidates per generation (batch lanes)")
    p.add_argument("--generations", type=int, default=10, metavar="G", help="search steps (default %(default)s)")
    p.add_argument("--seed", type=int, default=1, help="random seed of the search (default %(default)s)")
    p.add_argument("--gains", default=None, metavar="GROUPS",
                   help=f"comma-separated gain groups to search, of {','.join(GROUPS)} (default: "
                   f"{','.join(DEFAULT_GROUPS)}, plus estimator (the PLL bandwidth) when the scenario's estimator is "
                   f"the PLL); with --controller baseline of {','.join(BASELINE_GROUPS)} (default: "
                   f"{','.join(BASELINE_DEFAULT_GROUPS)}: kinematic and estimator are shared with eso-smc)")
    p.add_argument("--validation", action=argparse.BooleanOptionalAction, default=True,
                   help="from the second half of the generations on, score every candidate on two validation paths "
                   "(a circle and a line, unlike the held-out ones) besides the training path: it pays for tracking them "
                   "worse or chattering more than the start gains, so the gains, the kinematic ones above all, are not "
                   "fitted to one path alone (default: on)")
    p.set_defaults(func=_cmd_tune)
