"""What a Monte Carlo run says: failure rates with confidence intervals, distributions,
rank-correlation sensitivity, the worst samples, and a markdown report.

Failure criteria (per sample and controller; a diverged sample fails all three):
- `rms_above_1cm`: position RMS over the metrics window (t >= 5 s, or the whole run if
  shorter: sim.metrics) above 1 cm;
- `saturated_over_0_5s`: time at the supply limit above 0.5 s;
- `diverged`: non-finite voltages or velocities (sim.batch).
Rates carry a 95 % Wilson score interval (exact enough at 0 or N failures, unlike the
normal approximation). Sensitivity: Spearman's rank correlation of each varied parameter
with the sample's position RMS (diverged samples ranked worst), ties averaged.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from studies.montecarlo.engine import McResult
from studies.montecarlo.spec import PARAMS

F64 = NDArray[np.float64]
RMS_LIMIT_M = 0.01
SATURATION_LIMIT_S = 0.5
Z95 = 1.959963984540054
FAILURES: tuple[str, ...] = ("rms_above_1cm", "saturated_over_0_5s", "diverged", "any")
QUANTILES: tuple[float, ...] = (0.05, 0.5, 0.95, 0.99)


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # at k = 0 (k = n) the bound is exactly 0 (1); the formula leaves an ulp of rounding
    lo = 0.0 if k == 0 else max(0.0, mid - half)
    hi = 1.0 if k == n else min(1.0, mid + half)
    return (lo, hi)


def failure_masks(figs: dict[str, np.ndarray]) -> dict[str, NDArray[np.bool_]]:
    div = figs["diverged"].astype(bool)
    rms = figs["rms_position_error_m"]
    m = {
        "rms_above_1cm": div | (np.nan_to_num(rms, nan=np.inf) > RMS_LIMIT_M),
        "saturated_over_0_5s": div | (figs["time_saturated_s"] > SATURATION_LIMIT_S),
        "diverged": div,
    }
    m["any"] = m["rms_above_1cm"] | m["saturated_over_0_5s"] | m["diverged"]
    return m


def ranks(x: F64) -> F64:
    """Ranks 1..n with ties given their average rank (+inf ranks last)."""
    order = np.argsort(x, kind="stable")
    r = np.empty(x.size)
    r[order] = np.arange(1, x.size + 1, dtype=np.float64)
    _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    if np.any(counts > 1):
        sums = np.bincount(inv.reshape(-1), weights=r)
        r = sums[inv.reshape(-1)] / counts[inv.reshape(-1)]
    return r


def spearman(x: F64, y: F64) -> float:
    """Spearman's rho (NaN if either side is constant)."""
    rx, ry = ranks(x), ranks(y)
    sx, sy = rx.std(), ry.std()
    if sx == 0.0 or sy == 0.0:
        return math.nan
    return float(np.mean((rx - rx.mean()) * (ry - ry.mean())) / (sx * sy))


def error_key(figs: dict[str, np.ndarray]) -> F64:
    """Position RMS with diverged samples as +inf (what 'worst' and sensitivity rank by)."""
    return np.where(figs["diverged"].astype(bool), np.inf, np.nan_to_num(figs["rms_position_error_m"], nan=np.inf))


def worst_indices(figs: dict[str, np.ndarray], k: int) -> list[int]:
    """The k worst samples: diverged first (earliest first), then by position RMS."""
    key = error_key(figs)
    div_at = np.nan_to_num(figs["diverged_at_s"], nan=np.inf)
    order = np.lexsort((div_at, -key))  # primary -key (descending), ties: earlier divergence
    return [int(i) for i in order[:k]]


def _quantiles(x: F64) -> dict[str, float | None]:
    f = x[np.isfinite(x)]
    out: dict[str, float | None] = {f"p{round(q * 100)}": (float(np.quantile(f, q)) if f.size else None) for q in QUANTILES}
    out["max"] = float(f.max()) if f.size else None
    out["mean"] = float(f.mean()) if f.size else None
    return out


def controller_summary(res: McResult, ctl: str) -> dict[str, Any]:
    figs = res.figures[ctl]
    n = res.n
    masks = failure_masks(figs)
    rates = {}
    for name in FAILURES:
        k = int(np.count_nonzero(masks[name]))
        lo, hi = wilson(k, n)
        rates[name] = {"count": k, "rate": k / n, "ci95": [lo, hi]}
    dists = {"rms_position_error_m": _quantiles(figs["rms_position_error_m"]),
             "max_abs_voltage_v": _quantiles(figs["max_abs_voltage_v"]),
             "time_saturated_s": _quantiles(figs["time_saturated_s"])}
    if "mean_abs_du_v" in figs:
        dists["mean_abs_du_v"] = _quantiles(figs["mean_abs_du_v"])
    key = error_key(figs)
    sens: list[dict[str, Any]] = []
    for d in res.spec.varied:
        if PARAMS[d.param].kind == "name":
            continue  # a category: reported per choice below
        rho = spearman(res.samples.values[d.param], key)
        sens.append({"param": d.param, "spearman_rho": rho})
    sens.sort(key=lambda s: -abs(s["spearman_rho"]) if math.isfinite(s["spearman_rho"]) else 0.0)
    per_traj = {}
    if "trajectory.which" in res.samples.values and res.spec.trajectories:
        which = res.samples.values["trajectory.which"].astype(np.int64)
        for g, sc in enumerate(res.spec.trajectories):
            sel = which == g
            m = int(np.count_nonzero(sel))
            k = int(np.count_nonzero(masks["any"][sel]))
            per_traj[sc.name] = {"n": m, "failures_any": k, "rate": k / m if m else None,
                                 "ci95": list(wilson(k, m)) if m else None}
    return {"failure_rates": rates, "distributions": dists, "sensitivity": sens, "per_trajectory": per_traj}


def summary(res: McResult) -> dict[str, Any]:
    spec = res.spec
    return {
        "spec": spec.name,
        "spec_source": spec.source,
        "scenario": spec.scenario.name,
        "n_samples": res.n,
        "sampling": spec.sampling,
        "seed": spec.seed,
        "duration_s": spec.run_duration_s,
        "varied_parameters": [d.param for d in spec.varied],
        "executor": res.executor,
        "batch_engine": res.batch_engine,
        "n_workers": res.n_workers,
        "chunk": res.chunk,
        "n_chunks": res.n_chunks,
        "wall_time_s": res.wall_time_s,
        "robot_steps": res.robot_steps,
        "robot_steps_per_s": res.robot_steps_per_s,
        "serial_checked_samples": res.serial_checked,
        "identical_to_serial": res.identical_to_serial,
        "mismatched_figures": list(res.mismatched_figures),
        "criteria": {"rms_above_1cm": f"position RMS (sim.metrics window) > {RMS_LIMIT_M} m or diverged",
                     "saturated_over_0_5s": f"time at the supply limit > {SATURATION_LIMIT_S} s or diverged",
                     "diverged": "non-finite voltages or velocities"},
        "controllers": {c: controller_summary(res, c) for c in res.controllers},
        **res.extra,
    }


def _pct(r: dict[str, Any]) -> str:
    lo, hi = r["ci95"]
    return f"{r['rate'] * 100:.1f} % [{lo * 100:.1f}, {hi * 100:.1f}] ({r['count']})"


def _fmt(v: float | None, scale: float = 1.0, digits: int = 3) -> str:
    return "-" if v is None else f"{v * scale:.{digits}g}"


def markdown(res: McResult, s: dict[str, Any] | None = None) -> str:
    s = summary(res) if s is None else s
    lines = [
        f"Spec {s['spec']} ({res.spec.description}); base scenario {s['scenario']}, {s['n_samples']} samples "
        f"({s['sampling']}, seed {s['seed']}), {s['duration_s']:g} s each; {s['executor']} "
        f"(batch engine {s['batch_engine']}), "
        f"{s['n_chunks']} chunks of <= {s['chunk']}; wall {s['wall_time_s']:.1f} s, "
        f"{s['robot_steps_per_s']:,.0f} robot-steps/s. Identical to serial: {s['identical_to_serial']} "
        f"({s['serial_checked_samples']} samples re-run in one process).",
        "",
        "Failure rates, 95 % Wilson interval in brackets, count in parentheses:",
        "",
        "| controller | RMS > 1 cm | saturated > 0.5 s | diverged | any |",
        "|---|---|---|---|---|",
    ]
    for c, cs in s["controllers"].items():
        fr = cs["failure_rates"]
        lines.append(f"| {c} | {_pct(fr['rms_above_1cm'])} | {_pct(fr['saturated_over_0_5s'])} | "
                     f"{_pct(fr['diverged'])} | {_pct(fr['any'])} |")
    lines += ["", "Distributions over the samples that did not diverge (p5 / median / p95 / p99 / max):", "",
              "| controller | figure | p5 | p50 | p95 | p99 | max |", "|---|---|---|---|---|---|---|"]
    units = {"rms_position_error_m": ("position RMS [mm]", 1e3), "max_abs_voltage_v": ("peak abs u [V]", 1.0),
             "time_saturated_s": ("time saturated [s]", 1.0), "mean_abs_du_v": ("mean abs du [V]", 1.0)}
    for c, cs in s["controllers"].items():
        for key, q in cs["distributions"].items():
            label, sc = units[key]
            lines.append(f"| {c} | {label} | " + " | ".join(_fmt(q[k], sc) for k in ("p5", "p50", "p95", "p99", "max")) + " |")
    lines += ["", "Sensitivity: Spearman rank correlation of each parameter with the position RMS "
              "(diverged = worst), largest magnitude first:", "",
              "| parameter | " + " | ".join(s["controllers"]) + " |", "|---|" + "---|" * len(s["controllers"])]
    first = next(iter(s["controllers"].values()))
    by_ctl = {c: {e["param"]: e["spearman_rho"] for e in cs["sensitivity"]} for c, cs in s["controllers"].items()}
    for e in first["sensitivity"]:
        p = e["param"]
        lines.append(f"| {p} | " + " | ".join(_fmt(by_ctl[c].get(p), 1.0, 2) for c in s["controllers"]) + " |")
    if first["per_trajectory"]:
        lines += ["", "Failure rate (any) per trajectory:", "", "| controller | " + " | ".join(first["per_trajectory"]) + " |",
                  "|---|" + "---|" * len(first["per_trajectory"])]
        for c, cs in s["controllers"].items():
            cells = []
            for _t, v in cs["per_trajectory"].items():
                cells.append("-" if v["rate"] is None else f"{v['rate'] * 100:.1f} % [{v['ci95'][0] * 100:.1f}, {v['ci95'][1] * 100:.1f}] of {v['n']}")
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
    worst = s.get("worst")
    if worst:
        lines += ["", "Worst samples (scenario files written; replay with `ddmr sim --scenario FILE`):", "",
                  "| controller | sample | RMS [mm] | peak abs u [V] | saturated [s] | file |", "|---|---|---|---|---|---|"]
        for c, rows in worst.items():
            for w in rows:
                rms = "diverged" if w["diverged"] else _fmt(w["rms_position_error_m"], 1e3)
                lines.append(f"| {c} | {w['sample']} | {rms} | {_fmt(w['max_abs_voltage_v'])} | "
                             f"{_fmt(w['time_saturated_s'])} | {w['file']} |")
    rep = s.get("worst_replay")
    if rep:
        lines += ["", "Worst case replayed by the scalar simulator (`ddmr sim`):", "",
                  "| controller | file | batch RMS [mm] | replay RMS [mm] | relative difference |", "|---|---|---|---|---|"]
        for c, r in rep.items():
            lines.append(f"| {c} | {r['file']} | {_fmt(r['batch_rms_position_error_m'], 1e3, 6)} | "
                         f"{_fmt(r['replay_rms_position_error_m'], 1e3, 6)} | {_fmt(r['relative_difference'], 1.0, 2)} |")
    fx = s.get("fixed_point")
    if fx:
        lines += ["", f"Fixed point (firmware_model, eso-smc) over {fx['n_samples']} samples "
                  f"({fx['n_worst']} worst + {fx['n_random']} random): minimum headroom "
                  f"{fx['min_headroom_bits']} bits ({fx['min_headroom_signal']}), "
                  f"{fx['overflow_events']} overflow events in {fx['samples_with_overflow']} samples, "
                  f"{fx['rejected']} rejected by the quantizer.", "",
                  "| signal | min headroom [bits] | overflow events | sample with least headroom |", "|---|---|---|---|"]
        for sig in fx["signals"]:
            lines.append(f"| {sig['name']} | {sig['min_headroom_bits']} | {sig['saturations']} | {sig['worst_sample']} |")
    return "\n".join(lines) + "\n"
