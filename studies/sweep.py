"""Robustness map over the load offset (d, alpha, m_l): a grid of cases run by sim.batch.

Grid: `n_per_axis` evenly spaced points on each axis whose range has lo < hi (both ends
included); an axis with lo == hi is held at that one value. alpha is an angle: a range
spanning the whole circle (-180:180) leaves out its upper end, which is the lower end
again, so no case runs twice. The grid therefore has
n_per_axis^k cases, k = number of varied axes (3 by default: `--n 5` -> 125 cases).
Every case runs the base scenario (default paper-a) with its load replaced; the cases of
one controller run in chunks through sim.batch.run_batch on a studies.executor
(in this process by default, or a Dask cluster: the engine of `ddmr montecarlo`); the
per-case figures do not depend on the chunking (every batch operation is elementwise).

The result carries per-case metrics shaped (n_d, n_alpha, n_ml); studies.plots_sweep draws
the heatmaps and `summary()` is what `ddmr sweep --json` prints.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.errors import ConfigError
from sim.batch import BatchResult, LoadCases, run_batch
from sim.controllers import CONTROLLER_NAMES
from sim.scenario import Scenario, load_scenario
from studies.executor import Executor

F64 = NDArray[np.float64]
ProgressFn = Callable[[float], None]

# Allowed ranges: those of sim.params.LoadOffset (alpha in degrees, as in scenario files).
AXIS_LIMITS: dict[str, tuple[float, float, str]] = {
    "d_m": (0.0, 1.0, "m"),
    "alpha_deg": (-180.0, 180.0, "deg"),
    "ml_kg": (0.0, 1000.0, "kg"),
}
AXIS_FLAGS: dict[str, str] = {"d_m": "--d", "alpha_deg": "--alpha", "ml_kg": "--ml"}
MAX_PER_AXIS = 100
MAX_CASES = 100_000  # ~1 kB of live numpy state per case in sim.batch: ~100 MB at the limit
METRICS: tuple[str, ...] = ("rms_position_error_m", "settling_time_s", "time_saturated_s")


def parse_range(flag: str, text: str, lo: float, hi: float, unit: str) -> tuple[float, float]:
    """"A:B" (lo <= A <= B <= hi) or "A" (a fixed value) -> (A, B); ConfigError otherwise."""
    allowed = f"A:B or A with {lo:g} <= A <= B <= {hi:g} [{unit}]"
    parts = text.split(":")
    if len(parts) not in (1, 2):
        raise ConfigError(flag, text, allowed)
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(flag, text, allowed) from None
    a, b = vals[0], vals[-1]
    if not all(math.isfinite(v) and lo <= v <= hi for v in vals) or a > b:
        raise ConfigError(flag, text, allowed)
    return a, b


@dataclass(frozen=True, kw_only=True)
class SweepSpec:
    """What to sweep. Ranges are inclusive (lo, hi) pairs; lo == hi holds the axis fixed."""

    d_m: tuple[float, float] = (0.0, 0.15)
    alpha_deg: tuple[float, float] = (-90.0, 90.0)
    ml_kg: tuple[float, float] = (0.0, 5.0)
    n_per_axis: int = 5
    controllers: tuple[str, ...] = CONTROLLER_NAMES
    duration_s: float | None = None  # None: the scenario's
    scenario: str = "paper-a"

    def validate(self) -> None:
        for name, (lo, hi, unit) in AXIS_LIMITS.items():
            a, b = getattr(self, name)
            if not (math.isfinite(a) and math.isfinite(b) and lo <= a <= b <= hi):
                raise ConfigError(AXIS_FLAGS[name], f"{a:g}:{b:g}", f"A:B with {lo:g} <= A <= B <= {hi:g} [{unit}]")
        n = self.n_per_axis
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_PER_AXIS:
            raise ConfigError("--n", n, f"an integer in [1, {MAX_PER_AXIS}] (grid points per varied axis)")
        total = self.n_cases
        if total > MAX_CASES:
            k = self.n_varied_axes
            allowed = f"n^{k} <= {MAX_CASES} cases for {k} varied axes, i.e. n <= {int(MAX_CASES ** (1.0 / k) + 1e-9)}"
            raise ConfigError("--n", n, allowed)
        if not self.controllers or any(c not in CONTROLLER_NAMES for c in self.controllers):
            raise ConfigError("--controller", ",".join(self.controllers), f"one of {', '.join(CONTROLLER_NAMES)} or both")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and 0.01 <= self.duration_s <= 3600.0):
            raise ConfigError("--duration", self.duration_s, "seconds in [0.01, 3600]")

    @property
    def n_varied_axes(self) -> int:
        return sum(1 for name in AXIS_LIMITS if getattr(self, name)[0] < getattr(self, name)[1])

    @property
    def n_cases(self) -> int:
        return int(self.n_per_axis**self.n_varied_axes)

    def axis_values(self, name: str) -> F64:
        a, b = getattr(self, name)
        if a == b:
            return np.array([a])
        if name == "alpha_deg" and b - a >= 360.0:
            # the whole circle: +180 is -180 again
            return np.linspace(a, b, self.n_per_axis, endpoint=False)
        return np.linspace(a, b, self.n_per_axis)

    @property
    def shape(self) -> tuple[int, int, int]:
        d, al, ml = (self.axis_values(n).size for n in AXIS_LIMITS)
        return d, al, ml

    def cases(self) -> LoadCases:
        """The grid flattened in C order over (d, alpha, m_l)."""
        d, al, ml = np.meshgrid(
            self.axis_values("d_m"), self.axis_values("alpha_deg"), self.axis_values("ml_kg"), indexing="ij"
        )
        return LoadCases(d_m=d.ravel().copy(), alpha_rad=np.radians(al.ravel()), ml_kg=ml.ravel().copy())


@dataclass(frozen=True, kw_only=True)
class SweepResult:
    spec: SweepSpec
    scenario: Scenario
    duration_s: float
    results: dict[str, BatchResult]
    wall_time_s: float

    @property
    def axes(self) -> dict[str, F64]:
        return {name: self.spec.axis_values(name) for name in AXIS_LIMITS}

    def grid(self, controller: str, metric: str) -> F64:
        """A per-case metric shaped (n_d, n_alpha, n_ml); NaN = diverged (or never settles)."""
        arr: F64 = getattr(self.results[controller], metric)
        return arr.reshape(self.spec.shape)

    @property
    def robot_steps(self) -> int:
        return sum(r.robot_steps for r in self.results.values())

    @property
    def robot_steps_per_s(self) -> float:
        sim_wall = sum(r.wall_time_s for r in self.results.values())
        return self.robot_steps / sim_wall if sim_wall > 0 else math.inf

    @property
    def scenario_case(self) -> dict[str, float]:
        """The base scenario's own load (marked on the heatmaps)."""
        ld = self.scenario.load
        return {"d_m": ld.d_m, "alpha_deg": math.degrees(ld.alpha_rad), "ml_kg": ld.ml_kg}

    def _case(self, i: int) -> dict[str, float]:
        c = self.results[next(iter(self.results))].cases
        return {"d_m": float(c.d_m[i]), "alpha_deg": math.degrees(float(c.alpha_rad[i])), "ml_kg": float(c.ml_kg[i])}

    def controller_summary(self, controller: str) -> dict[str, Any]:
        """Worst case over the map of each metric, where it happens, and counts of failures."""
        r = self.results[controller]
        rms = r.rms_position_error_m
        settle = r.settling_time_s
        out: dict[str, Any] = {"n_diverged": int(np.count_nonzero(r.diverged))}
        if np.any(r.diverged):
            out["rms_position_error_m"] = None  # unbounded: some case diverged
            out["worst_case"] = self._case(int(np.argmax(r.diverged)))
        else:
            i = int(np.argmax(rms))
            out["rms_position_error_m"] = float(rms[i])
            out["worst_case"] = self._case(i)
        finite = rms[np.isfinite(rms)]
        out["median_rms_position_error_m"] = float(np.median(finite)) if finite.size else None
        out["best_rms_position_error_m"] = float(finite.min()) if finite.size else None
        never = ~np.isfinite(settle)
        out["n_never_settled"] = int(np.count_nonzero(never))
        out["settling_time_s"] = None if np.any(never) else float(settle.max())  # worst
        out["time_saturated_s"] = float(r.time_saturated_s.max())  # worst
        out["n_cases_saturating"] = int(np.count_nonzero(r.time_saturated_s > 0.0))
        out["max_abs_voltage_v"] = float(r.max_abs_voltage_v.max())
        du = r.mean_abs_du_v[np.isfinite(r.mean_abs_du_v)]
        out["mean_abs_du_v"] = float(du.max()) if du.size else None  # worst case
        out["median_mean_abs_du_v"] = float(np.median(du)) if du.size else None
        du2 = r.du_rms_v[np.isfinite(r.du_rms_v)]
        out["du_rms_v"] = float(du2.max()) if du2.size else None  # worst case
        out["median_du_rms_v"] = float(np.median(du2)) if du2.size else None
        out["robot_steps_per_s"] = r.robot_steps_per_s
        out["wall_time_s"] = r.wall_time_s
        return out

    def summary(self) -> dict[str, Any]:
        s = self.spec
        return {
            "n": s.n_cases,
            "n_per_axis": s.n_per_axis,
            "grid_shape": list(s.shape),
            "grid": {name: vals.tolist() for name, vals in self.axes.items()},
            "scenario": self.scenario.name,
            "scenario_case": self.scenario_case,
            "duration_s": self.duration_s,
            "metrics_window_start_s": next(iter(self.results.values())).window_start_s,
            "robot_steps": self.robot_steps,
            "robot_steps_per_s": self.robot_steps_per_s,
            "wall_time_s": self.wall_time_s,
            "controllers": {c: self.controller_summary(c) for c in self.results},
        }

    def markdown(self) -> str:
        """A table of the worst cases per controller (what docs/PERFORMANCE.md shows)."""
        s = self.spec
        ax = self.axes
        lines = [
            f"Grid: d {s.d_m[0]:g}..{s.d_m[1]:g} m x alpha {s.alpha_deg[0]:g}..{s.alpha_deg[1]:g} deg x "
            f"m_l {s.ml_kg[0]:g}..{s.ml_kg[1]:g} kg, {s.n_per_axis} points per varied axis = "
            f"{s.n_cases} cases ({ax['d_m'].size} x {ax['alpha_deg'].size} x {ax['ml_kg'].size}); "
            f"scenario {self.scenario.name}, {self.duration_s:g} s each; RMS over "
            f"t >= {next(iter(self.results.values())).window_start_s:g} s.",
            "",
            "| controller | worst RMS [mm] | at (d m, alpha deg, m_l kg) | median RMS [mm] | worst settling [s] | never settled | worst time saturated [s] | peak abs u [V] | mean abs du median / worst [V] | diverged | robot-steps/s |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]

        def mm(v: float | None) -> str:
            return "diverged" if v is None else f"{v * 1e3:.3f}"

        def du(v: float | None) -> str:
            return "-" if v is None else f"{v:.3f}"

        for c in self.results:
            cs = self.controller_summary(c)
            w = cs["worst_case"]
            st = cs["settling_time_s"]
            lines.append(
                f"| {c} | {mm(cs['rms_position_error_m'])} | ({w['d_m']:.3g}, {w['alpha_deg']:.3g}, {w['ml_kg']:.3g}) "
                f"| {mm(cs['median_rms_position_error_m'])} | {'never' if st is None else f'{st:.2f}'} "
                f"| {cs['n_never_settled']} | {cs['time_saturated_s']:.3f} | {cs['max_abs_voltage_v']:.1f} "
                f"| {du(cs['median_mean_abs_du_v'])} / {du(cs['mean_abs_du_v'])} | {cs['n_diverged']} | {cs['robot_steps_per_s']:,.0f} |"
            )
        return "\n".join(lines) + "\n"


_CASE_FIGURES: tuple[str, ...] = (
    "rms_position_error_m", "max_position_error_m", "settling_time_s", "max_abs_voltage_v",
    "time_saturated_s", "diverged", "diverged_at_s", "mean_abs_du_v", "du_rms_v",
)


def _sweep_chunk(sc: Scenario, cases: LoadCases, controller: str, duration_s: float) -> dict[str, Any]:
    r = run_batch(sc, cases, controller=controller, duration_s=duration_s)
    out: dict[str, Any] = {k: getattr(r, k) for k in _CASE_FIGURES}
    out.update(n_ticks=r.n_ticks, dt_s=r.dt_s, window_start_s=r.window_start_s, wall_time_s=r.wall_time_s)
    return out


def _slice(c: LoadCases, lo: int, hi: int) -> LoadCases:
    return LoadCases(d_m=c.d_m[lo:hi].copy(), alpha_rad=c.alpha_rad[lo:hi].copy(), ml_kg=c.ml_kg[lo:hi].copy())


def run_sweep(
    spec: SweepSpec, *, progress: ProgressFn | None = None, executor: Executor | None = None, chunk: int | None = None
) -> SweepResult:
    """Validate `spec`, then run every controller over the whole grid: in one batch per
    controller here, or in chunks of `chunk` cases on `executor` (entered)."""
    spec.validate()
    sc = load_scenario(spec.scenario)
    dur = sc.duration_s if spec.duration_s is None else spec.duration_s
    cases = spec.cases()
    t0 = time.perf_counter()
    results: dict[str, BatchResult] = {}
    n_ctl = len(spec.controllers)
    if executor is None:
        for j, ctl in enumerate(spec.controllers):

            def sub(f: float, j: int = j) -> None:
                # one bar over all controllers; 100 % (the bar's last line) only once, at the end
                if progress is not None:
                    progress(min((j + f) / n_ctl, 0.999))

            results[ctl] = run_batch(sc, cases, controller=ctl, duration_s=dur, progress=sub if progress else None)
    else:
        size = cases.n if chunk is None else chunk
        if isinstance(size, bool) or not isinstance(size, int) or not 1 <= size <= MAX_CASES:
            raise ConfigError("--chunk", size, f"an integer in [1, {MAX_CASES}] (cases per task)")
        bounds = [(lo, min(lo + size, cases.n)) for lo in range(0, cases.n, size)]
        jobs = [(ctl, lo, hi) for ctl in spec.controllers for lo, hi in bounds]
        parts = executor.map(_sweep_chunk, [(sc, _slice(cases, lo, hi), ctl, dur) for ctl, lo, hi in jobs],
                             weights=[hi - lo for _c, lo, hi in jobs], progress=progress)
        for ctl in spec.controllers:
            mine = [p for (c, _lo, _hi), p in zip(jobs, parts, strict=True) if c == ctl]
            first = mine[0]
            a = {k: np.concatenate([p[k] for p in mine]) for k in _CASE_FIGURES}
            results[ctl] = BatchResult(
                scenario=sc, controller=ctl, cases=cases, n_ticks=first["n_ticks"], dt_s=first["dt_s"],
                window_start_s=first["window_start_s"], wall_time_s=sum(p["wall_time_s"] for p in mine),
                rms_position_error_m=a["rms_position_error_m"], max_position_error_m=a["max_position_error_m"],
                settling_time_s=a["settling_time_s"], max_abs_voltage_v=a["max_abs_voltage_v"],
                time_saturated_s=a["time_saturated_s"], diverged=a["diverged"], diverged_at_s=a["diverged_at_s"],
                mean_abs_du_v=a["mean_abs_du_v"], du_rms_v=a["du_rms_v"],
            )
    if progress is not None:
        progress(1.0)
    return SweepResult(spec=spec, scenario=sc, duration_s=dur, results=results, wall_time_s=time.perf_counter() - t0)


CSV_COLUMNS: tuple[str, ...] = (
    "rms_position_error_m", "max_position_error_m", "settling_time_s", "max_abs_voltage_v", "time_saturated_s", "diverged",
)


def case_rows(result: SweepResult) -> tuple[list[str], list[list[str]]]:
    """One row per case: the load (d, alpha deg, m_l) then each controller's figures
    (empty cell: diverged, or never settles)."""
    c = result.results[next(iter(result.results))].cases
    header = ["case", "d_m", "alpha_deg", "ml_kg"]
    for ctl in result.results:
        header += [f"{ctl}.{m}" for m in CSV_COLUMNS]
    rows = []
    for i in range(c.n):
        row = [str(i), repr(float(c.d_m[i])), repr(math.degrees(float(c.alpha_rad[i]))), repr(float(c.ml_kg[i]))]
        for r in result.results.values():
            for m in CSV_COLUMNS:
                v = getattr(r, m)[i]
                if m == "diverged":
                    row.append("1" if bool(v) else "0")
                else:
                    row.append("" if not math.isfinite(float(v)) else repr(float(v)))
        rows.append(row)
    return header, rows


def cases_csv(result: SweepResult) -> str:
    header, rows = case_rows(result)
    return "\n".join(",".join(r) for r in [header, *rows]) + "\n"


def cases_markdown(result: SweepResult) -> str:
    """Every case as a markdown table (RMS in mm; '-': diverged / never settles)."""
    ctls = list(result.results)
    c = result.results[ctls[0]].cases
    head = "| case | d [m] | alpha [deg] | m_l [kg] | " + " | ".join(
        f"{k} RMS [mm] | {k} settling [s] | {k} saturated [s] | {k} peak abs u [V]" for k in ctls) + " |"
    lines = [head, "|" + "---|" * (4 + 4 * len(ctls))]
    for i in range(c.n):
        cells = [str(i), f"{c.d_m[i]:.4g}", f"{math.degrees(float(c.alpha_rad[i])):.4g}", f"{c.ml_kg[i]:.4g}"]
        for k in ctls:
            r = result.results[k]
            rms, st = float(r.rms_position_error_m[i]), float(r.settling_time_s[i])
            cells += ["diverged" if r.diverged[i] else f"{rms * 1e3:.3f}", "-" if not math.isfinite(st) else f"{st:.2f}",
                      f"{r.time_saturated_s[i]:.3f}", f"{r.max_abs_voltage_v[i]:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def save_arrays(result: SweepResult) -> dict[str, np.ndarray]:
    """Everything per case, for .npz: the grid axes and each controller's metric grids."""
    out: dict[str, np.ndarray] = {f"axis_{k}": v for k, v in result.axes.items()}
    for c, r in result.results.items():
        key = c.replace("-", "_")
        for m in (*METRICS, "max_position_error_m", "max_abs_voltage_v", "mean_abs_du_v", "diverged"):
            out[f"{key}_{m}"] = np.asarray(getattr(r, m)).reshape(result.spec.shape)
    return out
