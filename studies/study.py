"""The sampling study: inner (ESO + SMC) rate x encoder resolution on one scenario.

The paper's T = 0.01 s with beta1 = 300 puts a forward-Euler ESO at beta1 T = 3, outside
its stability region; this sweep measures where it starts to work and
how encoder quantisation (velocity from count differences) limits it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from common.errors import SimulationDiverged
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.metrics import compute_metrics
from sim.scenario import Scenario

INNER_RATES_HZ: tuple[int, ...] = (100, 200, 500, 1000, 2000)
ENCODER_CPRS: tuple[int, ...] = (4096, 16384, 65536)
StudyProgress = Callable[[str, float], None]


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x


def rate_study(
    scenario: Scenario,
    *,
    inner_rates_hz: Sequence[int] = INNER_RATES_HZ,
    encoder_cprs: Sequence[int] = ENCODER_CPRS,
    duration_s: float | None = None,
    progress: StudyProgress | None = None,
) -> list[dict[str, float | None]]:
    """One row of metrics per (inner rate, CPR), eso-smc, outer rate as in the scenario."""
    rows: list[dict[str, float | None]] = []
    for hz in inner_rates_hz:
        for cpr in encoder_cprs:
            sc = dataclasses.replace(
                scenario,
                rates=dataclasses.replace(scenario.rates, inner_hz=hz),
                drive=dataclasses.replace(scenario.drive, encoder_cpr=cpr),
                estimator=scenario.estimator.at_rate(hz),
            )
            sc.rates.validate()
            label = f"inner {hz} Hz, {cpr} CPR"
            cb = (lambda f, lab=label: progress(lab, f)) if progress is not None else None
            try:
                with np.errstate(all="ignore"):
                    res = simulate(sc, make_controller("eso-smc", sc), duration_s=duration_s, progress=cb)
            except SimulationDiverged as exc:
                if progress is not None:
                    progress(label, 1.0)
                rows.append({"inner_hz": hz, "encoder_cpr": cpr, "diverged_at_s": exc.t_s})
                continue
            m = compute_metrics(res)
            rows.append({
                "inner_hz": hz,
                "encoder_cpr": cpr,
                # None: the count-difference estimator (no bandwidth)
                "estimator_bandwidth_radps": sc.estimator.bandwidth_radps if sc.estimator.kind == "pll" else None,
                "rms_position_error_m": _finite(m.rms_position_error_m),
                "max_position_error_m": _finite(m.max_position_error_m),
                "settling_time_s": _finite(m.settling_time_s),
                "rms_velocity_error": _finite(m.rms_velocity_error),
                "rms_f0_error_v_mps2": _finite(m.rms_f0_error_v_mps2),
                "rms_f0_error_w_radps2": _finite(m.rms_f0_error_w_radps2),
                "rms_f0_v_mps2": _finite(m.rms_f0_v_mps2),
                "max_abs_voltage_v": _finite(m.max_abs_voltage_v),
                "mean_abs_du_v": _finite(m.mean_abs_du_v),
                "time_saturated_s": m.time_saturated_s,
                "wall_time_s": m.wall_time_s,
                "diverged_at_s": None,
            })
    return rows


def recommend_inner_rate(rows: Sequence[dict[str, float | None]], *, cpr: int) -> int | None:
    """Lowest inner rate at this CPR that did not diverge, keeps the position RMS below 1 mm,
    and whose ESO errors on both channels are within 1.5x of the best rate's.

    The ESO criterion matters more than the position one: the position RMS is flat over a
    wide range, while the estimate degrades both at low rates (Euler error, beta1 T) and at
    high ones (velocity from count differences gets noisier as 1/T)."""
    sel = [r for r in rows if r["encoder_cpr"] == cpr and r.get("rms_position_error_m") is not None]
    if not sel:
        return None
    best_v = min(float(r["rms_f0_error_v_mps2"] or math.inf) for r in sel)
    best_w = min(float(r["rms_f0_error_w_radps2"] or math.inf) for r in sel)
    for r in sorted(sel, key=lambda r: float(r["inner_hz"] or 0)):
        pos = float(r["rms_position_error_m"] or math.inf)
        ev = float(r["rms_f0_error_v_mps2"] or math.inf)
        ew = float(r["rms_f0_error_w_radps2"] or math.inf)
        if pos < 1e-3 and ev <= 1.5 * best_v and ew <= 1.5 * best_w:
            return int(r["inner_hz"] or 0)
    return None


def _fmt(x: float | None, scale: float = 1.0, nd: int = 3) -> str:
    return "diverged" if x is None else f"{x * scale:.{nd}f}"


def study_markdown(rows: Sequence[dict[str, float | None]], *, scenario: str, recommended: int | None, cpr: int) -> str:
    lines = [
        f"# Sampling study: {scenario}, eso-smc, outer loop 100 Hz",
        "",
        "Metrics over t >= 5 s. ESO error: RMS of x2hat_1 - f0_1 (true f0_1 RMS in brackets).",
        "",
        "| inner Hz | CPR | pos RMS [mm] | pos max [mm] | settle [s] | vel err RMS [m/s] | ESO err f0_1 [m/s^2] | ESO err f0_2 [rad/s^2] | peak V | mean abs du [V] | PLL bw [rad/s] |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        bw_v = r.get("estimator_bandwidth_radps")
        bw = "-" if bw_v is None else f"{bw_v:g}"
        if r.get("diverged_at_s") is not None:
            lines.append(f"| {r['inner_hz']} | {r['encoder_cpr']} | diverged at t = {r['diverged_at_s']:.2f} s | | | | | | | | |")
            continue
        lines.append(
            f"| {r['inner_hz']} | {r['encoder_cpr']} | {_fmt(r['rms_position_error_m'], 1e3)} | "
            f"{_fmt(r['max_position_error_m'], 1e3)} | {_fmt(r['settling_time_s'], nd=2) if r['settling_time_s'] is not None else 'never'} | "
            f"{_fmt(r['rms_velocity_error'], nd=5)} | {_fmt(r['rms_f0_error_v_mps2'])} ({_fmt(r['rms_f0_v_mps2'], nd=2)}) | "
            f"{_fmt(r['rms_f0_error_w_radps2'])} | {_fmt(r['max_abs_voltage_v'], nd=1)} | "
            f"{_fmt(r.get('mean_abs_du_v'))} | {bw} |"
        )
    lines += [
        "",
        f"Recommended inner rate at {cpr} CPR: "
        + (f"**{recommended} Hz** (lowest rate with position RMS < 1 mm and both ESO errors within "
           "1.5x of the sweep's best)." if recommended else "none met the criteria."),
        "",
    ]
    return "\n".join(lines)
