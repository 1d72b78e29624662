"""`ddmr montecarlo`: robustness over uncertain robots (thin parsing over studies.montecarlo).

Lives in hil/cli because it also runs the fixed-point firmware model (verify.montecarlo_fixed)
over the worst and a random subset of the samples.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import ConfigError
from common.jsonutil import jsonable
from common.progress import StderrProgress


def _count(flag: str, text: str, *, allow_all: bool) -> int:
    """A non-negative count, or 'all' (-> a huge number) / 'none' (-> 0)."""
    if text == "none":
        return 0
    if allow_all and text == "all":
        return sys.maxsize
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise ConfigError(flag, text, "a count >= 0" + (", all or none" if allow_all else " or none"))
    return v


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    from studies.executor import Executor
    from studies.montecarlo import report
    from studies.montecarlo.cases import dump_toml, sample_document
    from studies.montecarlo.engine import check_run_args, replay_sample, run_montecarlo
    from studies.montecarlo.spec import SAMPLING_KINDS, check_derived, load_spec
    from verify.montecarlo_fixed import aggregate, fixed_point_sample

    spec = load_spec(args.spec)
    changes: dict[str, Any] = {}
    if args.seed is not None:
        if not 0 <= args.seed < 2**63:
            raise ConfigError("--seed", args.seed, "an integer in [0, 2^63)")
        changes["seed"] = args.seed
    if args.sampling is not None:
        changes["sampling"] = args.sampling
    if args.duration is not None:
        if not 0.01 <= args.duration <= 3600.0:
            raise ConfigError("--duration", args.duration, "seconds in [0.01, 3600]")
        changes["duration_s"] = args.duration
    if changes:
        spec = dataclasses.replace(spec, **changes)
        check_derived(spec, "--duration: ")
    assert spec.sampling in SAMPLING_KINDS
    n = spec.samples if args.samples is None else args.samples
    ctls = ("eso-smc", "baseline") if args.controller == "both" else (args.controller,)
    check_run_args(n, 1 if args.chunk is None else args.chunk, ctls)
    serial = _count("--serial-check", args.serial_check, allow_all=True)
    n_fixed_worst = _count("--fixed-worst", args.fixed_worst, allow_all=False)
    n_fixed_random = _count("--fixed-random", args.fixed_random, allow_all=False)
    if not 0 <= args.worst <= 100:
        raise ConfigError("--worst", args.worst, "an integer in [0, 100] (scenario files per controller)")
    out: Path | None = None
    if args.out is not None:
        out = Path(args.out)
        try:
            (out / "worst").mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError("--out", args.out, f"a directory that can be created ({exc.strerror})") from None

    bar = StderrProgress(f"montecarlo {spec.name}: {n} samples x {len(ctls)} controller(s)")
    with Executor(args.scheduler, args.workers) as ex:
        print(f"montecarlo: {ex.label}", file=sys.stderr)
        res = run_montecarlo(spec, n=n, controllers=ctls, executor=ex, chunk=args.chunk,
                             serial_check=min(serial, n), progress=bar)
        # worst samples -> scenario files
        worst: dict[str, list[dict[str, Any]]] = {}
        docs: dict[int, dict[str, Any]] = {}

        def doc_of(i: int, label: str) -> dict[str, Any]:
            if i not in docs:
                docs[i] = sample_document(spec, res.samples.row(i), name=f"{spec.name}-sample{i}",
                                          description=f"{spec.name} sample {i} of {n} (seed {spec.seed}, {spec.sampling}); {label}")
            return docs[i]

        for c in ctls:
            figs = res.figures[c]
            rows = []
            for rank, i in enumerate(report.worst_indices(figs, max(args.worst, 1))):
                if rank >= args.worst:
                    break
                d = doc_of(i, f"worst {rank + 1} for {c}")
                fname = f"worst/{c}-{rank + 1}-sample{i}.toml"
                if out is not None:
                    header = (f"ddmr montecarlo --spec {spec.name} --samples {n}: sample {i}, worst {rank + 1} for {c}\n"
                              f"batch: position RMS {float(figs['rms_position_error_m'][i])!r} m, diverged {bool(figs['diverged'][i])}\n"
                              f"replay: ddmr sim --scenario {fname} --controller {c}")
                    (out / fname).write_text(dump_toml(d, header=header), encoding="utf-8")
                rows.append({"sample": i, "file": fname if out is not None else None,
                             "diverged": bool(figs["diverged"][i]),
                             "rms_position_error_m": float(figs["rms_position_error_m"][i]),
                             "max_abs_voltage_v": float(figs["max_abs_voltage_v"][i]),
                             "time_saturated_s": float(figs["time_saturated_s"][i]),
                             "values": res.samples.row(i)})
            worst[c] = rows
        extra: dict[str, Any] = {"worst": worst}
        # the worst case of each controller replayed by the scalar simulator
        reps = [(c, worst[c][0]) for c in ctls if worst[c]]
        if reps:
            bar2 = StderrProgress("montecarlo: replaying the worst cases (scalar simulator)")
            outs = ex.map(replay_sample, [(doc_of(w["sample"], ""), f"sample{w['sample']}", c) for c, w in reps], progress=bar2)
            bar2(1.0)
            extra["worst_replay"] = {}
            for (c, w), r in zip(reps, outs, strict=True):
                b = w["rms_position_error_m"]
                rr = r.get("rms_position_error_m")
                extra["worst_replay"][c] = {
                    "sample": w["sample"], "file": w["file"], "batch_rms_position_error_m": None if w["diverged"] else b,
                    "replay_rms_position_error_m": rr, "replay_diverged": r["diverged"],
                    "relative_difference": abs(rr - b) / b if (rr is not None and not w["diverged"] and b) else None,
                }
        # fixed point over the worst and a random subset
        if n_fixed_worst + n_fixed_random > 0 and "eso-smc" in ctls:
            fw = report.worst_indices(res.figures["eso-smc"], min(n_fixed_worst, n))
            rest = np.setdiff1d(np.arange(n), fw)
            k = min(n_fixed_random, rest.size)
            fr = sorted(int(i) for i in np.random.default_rng(spec.seed + 2).choice(rest, size=k, replace=False)) if k else []
            chosen = fw + fr
            bar3 = StderrProgress(f"montecarlo: fixed point over {len(chosen)} samples")
            fxs = ex.map(fixed_point_sample, [(doc_of(i, "fixed-point subset"), f"sample{i}") for i in chosen], progress=bar3)
            bar3(1.0)
            extra["fixed_point"] = aggregate(chosen, fxs, n_worst=len(fw), n_random=len(fr))
    res = dataclasses.replace(res, extra=extra)
    summary = jsonable(report.summary(res))
    md = report.markdown(res, summary)
    if out is not None:
        from studies.montecarlo.plots import plot_montecarlo

        (out / "montecarlo.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        (out / "montecarlo.md").write_text(md, encoding="utf-8")
        arrays = {f"sample_{k.replace('.', '_')}": v for k, v in res.samples.values.items()}
        for c in ctls:
            for key, v in res.figures[c].items():
                arrays[f"{c.replace('-', '_')}_{key}"] = v
        np.savez_compressed(out / "montecarlo.npz", allow_pickle=False, **arrays)
        files = plot_montecarlo(res, out)
        print(f"wrote {out / 'montecarlo.json'}, montecarlo.md, montecarlo.npz, "
              f"{', '.join(p.name for p in files)}, worst/*.toml", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    elif args.markdown:
        print(md, end="")
    else:
        s = summary
        print(f"{spec.name}: {n} samples x {len(ctls)} controller(s), {s['duration_s']:g} s each; {s['executor']}, "
              f"batch engine {s['batch_engine']}; wall {s['wall_time_s']:.1f} s, {s['robot_steps_per_s']:,.0f} robot-steps/s; "
              f"identical_to_serial {s['identical_to_serial']} ({s['serial_checked_samples']} checked)")
        for c, cs in s["controllers"].items():
            fr = cs["failure_rates"]
            parts = [f"{k} {v['rate'] * 100:.1f} % [{v['ci95'][0] * 100:.1f}, {v['ci95'][1] * 100:.1f}]" for k, v in fr.items()]
            top = ", ".join(f"{e['param']} {e['spearman_rho']:+.2f}" for e in cs["sensitivity"][:3])
            print(f"  {c}: " + "; ".join(parts) + f"; top sensitivities: {top}")
        for c, r in (s.get("worst_replay") or {}).items():
            print(f"  worst {c}: sample {r['sample']}, batch RMS {r['batch_rms_position_error_m']}, "
                  f"replayed RMS {r['replay_rms_position_error_m']} ({r['file'] or 'no --out: not written'})")
        fx = s.get("fixed_point")
        if fx:
            print(f"  fixed point over {fx['n_samples']} samples: min headroom {fx['min_headroom_bits']} bits "
                  f"({fx['min_headroom_signal']}), {fx['overflow_events']} overflow events, {fx['rejected']} rejected")
    if res.identical_to_serial is False:
        print(f"ddmr montecarlo: the serial re-run differs in {', '.join(res.mismatched_figures)}", file=sys.stderr)
        return 1
    return 0


def register(subparsers: Any) -> None:
    from studies.executor import SCHEDULER_HELP

    p = subparsers.add_parser(
        "montecarlo",
        help="Monte Carlo robustness over uncertain robots (batch simulator on Dask), worst cases as scenario files",
        description=(
            "Draw samples of an uncertainty spec (studies/montecarlo/specs/ or a .toml path), run them in "
            "chunks through the batch simulator on Dask (a local cluster by default), and report failure "
            "rates with 95 %% intervals, distributions, rank-correlation sensitivity, the worst samples as "
            "scenario files, their scalar replay, and fixed-point headroom over a subset."
        ),
    )
    p.add_argument("--spec", default="uncertain-robot", help="shipped spec name or a .toml path (default uncertain-robot)")
    p.add_argument("--samples", type=int, default=None, help="number of samples (default: the spec's)")
    p.add_argument("--controller", choices=("eso-smc", "baseline", "both"), default="both", help="controller(s) to run (default both)")
    p.add_argument("--scheduler", default="local", help=f"{SCHEDULER_HELP} (default local)")
    p.add_argument("--workers", type=int, default=None, help="local cluster worker processes (default: CPU count)")
    p.add_argument("--chunk", type=int, default=None,
                   help="samples per task (default: two tasks per worker, 100 to 5000); results do not depend on it")
    p.add_argument("--seed", type=int, default=None, help="override the spec's seed")
    p.add_argument("--sampling", choices=("lhs", "random"), default=None, help="override the spec's sampling")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="override the run's duration [s]")
    p.add_argument("--worst", type=int, default=3, help="worst samples written as scenario files per controller (default 3)")
    p.add_argument("--serial-check", default="200", metavar="N|all|none",
                   help="re-run N samples (default 200) in this process as one chunk and compare bit for bit")
    p.add_argument("--fixed-worst", default="5", metavar="N", help="fixed-point model over the N worst eso-smc samples (default 5)")
    p.add_argument("--fixed-random", default="15", metavar="N", help="... and N random others (default 15)")
    p.add_argument("--out", default=None, metavar="DIR", help="write montecarlo.json/.md/.npz, plots and worst/*.toml here")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--json", action="store_true", help="print one JSON object (the summary) on stdout")
    g.add_argument("--markdown", action="store_true", help="print the report as markdown")
    p.set_defaults(func=_cmd_montecarlo)
