"""The encoder study: counts per revolution x inner rate x velocity estimator x controller.

For each scenario (paper-a, paper-b, figure8 by default) every combination is simulated
with the scalar closed loop (sim.closed_loop): the study's axes (encoder, rate, estimator,
controller, and scenarios that differ in robot and trajectory) are not load cases, which
is all sim.batch vectorises over, so the runs are spread over worker processes instead.
Where the PLL's bandwidth exceeds the forward-Euler guard inner_hz / 2 the guard's value is
used (EstimatorParams.at_rate) and recorded in the row.

`pick_default` chooses the estimator (a PLL bandwidth being a variant of its own): the one
whose eso-smc runs at 1 kHz meet the issue's
targets (position RMS <= 1 mm and mean |du| <= 1 V) on the most (scenario, CPR) cells,
ties broken by the lower median mean |du| there.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from common.errors import SimulationDiverged
from sim.closed_loop import simulate
from sim.controllers import CONTROLLER_NAMES, make_controller
from sim.metrics import compute_metrics
from sim.scenario import load_scenario
from sim.velocity import ESTIMATOR_KINDS

SCENARIOS: tuple[str, ...] = ("paper-a", "paper-b", "figure8")
ENCODER_CPRS: tuple[int, ...] = (1024, 4096, 16384, 65536)
INNER_RATES_HZ: tuple[int, ...] = (500, 1000, 2000)
PICK_RATE_HZ = 1000
PICK_RMS_M = 1e-3
PICK_DU_V = 1.0

Row = dict[str, object]
StudyProgress = Callable[[int, int, str], None]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Cell:
    """One run of the study."""

    scenario: str
    encoder_cpr: int
    inner_hz: int
    estimator: str
    controller: str
    pll_bandwidth_radps: float | None = None  # None: the scenario's
    duration_s: float | None = None

    @property
    def label(self) -> str:
        bw = "" if self.pll_bandwidth_radps is None or self.estimator != "pll" else f" {self.pll_bandwidth_radps:g}"
        return f"{self.scenario} {self.controller} {self.estimator}{bw} {self.encoder_cpr} CPR {self.inner_hz} Hz"


def grid(
    *,
    scenarios: Sequence[str] = SCENARIOS,
    encoder_cprs: Sequence[int] = ENCODER_CPRS,
    inner_rates_hz: Sequence[int] = INNER_RATES_HZ,
    estimators: Sequence[str] = ESTIMATOR_KINDS,
    controllers: Sequence[str] = CONTROLLER_NAMES,
    pll_bandwidths_radps: Sequence[float | None] = (None,),
    duration_s: float | None = None,
) -> list[Cell]:
    """Every combination; the PLL once per bandwidth (None: the scenario's)."""
    variants = [(e, bw) for e in estimators for bw in (pll_bandwidths_radps if e == "pll" else (None,))]
    return [
        Cell(scenario=s, encoder_cpr=c, inner_hz=hz, estimator=e, controller=k, pll_bandwidth_radps=bw,
             duration_s=duration_s)
        for s in scenarios for c in encoder_cprs for hz in inner_rates_hz for e, bw in variants for k in controllers
    ]


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def run_cell(cell: Cell) -> Row:
    """Simulate one cell and return its row of metrics (diverged runs: metrics None)."""
    sc0 = load_scenario(cell.scenario)
    est = dataclasses.replace(sc0.estimator, kind=cell.estimator)
    if cell.pll_bandwidth_radps is not None and cell.estimator == "pll":
        est = dataclasses.replace(est, bandwidth_radps=cell.pll_bandwidth_radps)
    est.validate()
    est = est.at_rate(cell.inner_hz)
    sc = dataclasses.replace(
        sc0,
        rates=dataclasses.replace(sc0.rates, inner_hz=cell.inner_hz),
        drive=dataclasses.replace(sc0.drive, encoder_cpr=cell.encoder_cpr),
        estimator=est,
    )
    sc.rates.validate()
    row: Row = {
        "scenario": cell.scenario, "encoder_cpr": cell.encoder_cpr, "inner_hz": cell.inner_hz,
        "estimator": cell.estimator, "controller": cell.controller,
        "pll_bandwidth_radps": est.bandwidth_radps if est.kind == "pll" else None,
        # the variant's name: "count-difference" or "pll <bw asked for>" (before the guard)
        "variant": cell.estimator if cell.estimator != "pll" else f"pll {cell.pll_bandwidth_radps or sc0.estimator.bandwidth_radps:g}",
    }
    try:
        with np.errstate(all="ignore"):
            res = simulate(sc, make_controller(cell.controller, sc), duration_s=cell.duration_s)
    except SimulationDiverged as exc:
        return {**row, "diverged_at_s": exc.t_s, "rms_position_error_m": None, "mean_abs_du_v": None,
                "rms_f0_error_v_mps2": None, "rms_f0_error_w_radps2": None, "max_abs_voltage_v": None,
                "settling_time_s": None, "wall_time_s": None}
    m = compute_metrics(res)
    return {
        **row,
        "diverged_at_s": None,
        "rms_position_error_m": _finite(m.rms_position_error_m),
        "mean_abs_du_v": _finite(m.mean_abs_du_v),
        "rms_f0_error_v_mps2": _finite(m.rms_f0_error_v_mps2),
        "rms_f0_error_w_radps2": _finite(m.rms_f0_error_w_radps2),
        "max_abs_voltage_v": _finite(m.max_abs_voltage_v),
        "settling_time_s": _finite(m.settling_time_s),
        "wall_time_s": m.wall_time_s,
    }


def _results(cells: Sequence[Cell], jobs: int) -> Iterator[Row]:
    if jobs <= 1:
        yield from map(run_cell, cells)
        return
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        yield from pool.map(run_cell, cells)


def encoder_study(cells: Sequence[Cell], *, jobs: int = 2, progress: StudyProgress | None = None) -> list[Row]:
    """Run every cell (in `jobs` worker processes); rows in the order of `cells`."""
    rows: list[Row] = []
    for i, row in enumerate(_results(cells, jobs)):
        rows.append(row)
        if progress is not None:
            progress(i + 1, len(cells), cells[i].label)
    return rows


def _num(row: Row, key: str) -> float | None:
    v = row.get(key)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def pick_default(rows: Sequence[Row]) -> tuple[str | None, dict[str, tuple[int, float]]]:
    """(chosen variant, {variant: (cells meeting the targets, median mean |du| [V])}); a
    variant is "count-difference" or "pll <bw>"."""
    score: dict[str, tuple[int, float]] = {}
    for est in sorted({str(r["variant"]) for r in rows}):
        sel = [r for r in rows if r["variant"] == est and r["controller"] == "eso-smc" and r["inner_hz"] == PICK_RATE_HZ]
        if not sel:
            continue
        met = 0
        dus = []
        for r in sel:
            rms, du = _num(r, "rms_position_error_m"), _num(r, "mean_abs_du_v")
            if rms is not None and du is not None:
                dus.append(du)
                met += int(rms <= PICK_RMS_M and du <= PICK_DU_V)
        score[est] = (met, statistics.median(dus) if dus else math.inf)
    if not score:
        return None, score
    best = min(score, key=lambda e: (-score[e][0], score[e][1]))
    return best, score


def _f(x: float | None, scale: float = 1.0, nd: int = 3) -> str:
    return "diverged" if x is None else f"{x * scale:.{nd}f}"


def study_markdown(rows: Sequence[Row], *, chosen: str | None, score: dict[str, tuple[int, float]],
                   wall_time_s: float, jobs: int) -> str:
    lines = [
        "# Encoder study: counts per revolution x inner rate x velocity estimator x controller",
        "",
        "Metrics over t >= 5 s: position RMS, mean |u[k] - u[k-1]| over both wheels (chatter), ESO",
        "estimate error RMS of x2hat - f0 per channel (eso-smc only). PLL bandwidth: the scenario's,",
        "lowered to the forward-Euler guard inner_hz / 2 where it exceeds it.",
        "",
        "| scenario | controller | estimator | CPR | inner Hz | PLL bw [rad/s] | pos RMS [mm] | mean abs du [V] | ESO err f0_1 [m/s^2] | ESO err f0_2 [rad/s^2] | peak V |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        bw = _num(r, "pll_bandwidth_radps")
        if r.get("diverged_at_s") is not None:
            lines.append(
                f"| {r['scenario']} | {r['controller']} | {r['estimator']} | {r['encoder_cpr']} | {r['inner_hz']} | "
                f"{'-' if bw is None else f'{bw:g}'} | diverged at t = {_num(r, 'diverged_at_s'):.2f} s | | | | |"
            )
            continue
        f1, f2 = _num(r, "rms_f0_error_v_mps2"), _num(r, "rms_f0_error_w_radps2")
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {r['estimator']} | {r['encoder_cpr']} | {r['inner_hz']} | "
            f"{'-' if bw is None else f'{bw:g}'} | {_f(_num(r, 'rms_position_error_m'), 1e3)} | "
            f"{_f(_num(r, 'mean_abs_du_v'))} | {'-' if f1 is None else f'{f1:.3f}'} | "
            f"{'-' if f2 is None else f'{f2:.3f}'} | {_f(_num(r, 'max_abs_voltage_v'), nd=1)} |"
        )
    lines += [
        "",
        f"Default pick (eso-smc at {PICK_RATE_HZ} Hz: cells with position RMS <= {PICK_RMS_M * 1e3:g} mm and mean "
        f"abs du <= {PICK_DU_V:g} V, then the lower median mean abs du):",
        "",
        "| estimator (PLL bandwidth asked for) | cells meeting both | median mean abs du [V] |",
        "|---|---:|---:|",
    ]
    for est, (met, med) in sorted(score.items()):
        n = sum(1 for r in rows if r["variant"] == est and r["controller"] == "eso-smc" and r["inner_hz"] == PICK_RATE_HZ)
        lines.append(f"| {est} | {met} of {n} | {med:.3f} |")
    lines += ["", f"Chosen default: **{chosen}**." if chosen else "No estimator was run at the pick rate.", "",
              f"{len(rows)} runs in {wall_time_s:.0f} s wall ({jobs} worker process{'es' if jobs != 1 else ''}).", ""]
    return "\n".join(lines)
