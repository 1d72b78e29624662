"""docs/RESULTS.md: the controllers against each other, every figure from one command.

`ddmr results --out DIR` runs everything below and writes DIR/RESULTS.md and its plots
(DIR/results/*.png); `ddmr results --out docs` regenerates the repository's copy. Each
table names the gains it ran (the scenario's `[gains] preset`, sim.params.GAIN_PRESETS)
and the targets of issue 25 are judged from the same numbers, met or not.

- paper-a, 65536 and 4096 counts/rev (the latter also with the PLL's bandwidth matched to
  that encoder, 150 rad/s): tracking, peak voltage, chatter (mean |du|, du RMS) and the
  strongest line of the voltage-step spectrum (sim.metrics.du_spectrum);
- the event scenarios (a pick-up, two pushes, a ramp, a robot held back at the voltage limit): each event's peak deviation,
  recovery to 1 cm and 1 mm, and the integral of the error over the 2 s after it;
- the default load sweep (sim.batch, 125 cases on paper-a): cases each controller wins;
- the start-up tail: the sweep's window (t >= 5 s) measures the shared outer loop's
  convergence from paper-a's 0.2 m start offset, which a slower inner loop shortens (the
  baseline's PI at 0.5x to 4x its gains shows it), and the outer loop alone
  (verify.outer_loop) with a perfect inner loop and with lagged ones, over paper-a and the
  sweep;
- tuned against tuned: `ddmr tune`'s search for each inner loop (eso-smc's ESO and SMC
  gains from the default, the gao preset; the PI's kp and ki), the kinematic law left as it is, on
  the push scenario, then both tuned runs measured as above;
- the presets: paper (Table 1), quiet (the SMC's boundary layer and wider fal zone) and
  gao (the default: quiet with the ESO in Gao's bandwidth form); issue 25's targets judged
  for gao and quiet;
- the twins with the gao and the quiet presets: fixed point against float (verify.compare), the C
  against the model word for word (firmware.c_controller), the HIL loop over the virtual
  bus against the in-process run (`matches_inprocess`).
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sim.closed_loop import ProgressFn, SimResult, simulate
from sim.controller_api import RefSample
from sim.controllers import EsoSmcController, make_controller
from sim.metrics import Metrics, compute_metrics, line_amplitudes_v, result_event_metrics
from sim.params import DEFAULT_GAIN_PRESET, GAIN_PRESETS
from sim.scenario import (
    Scenario,
    parse_scenario,
    read_toml,
    scenario_path,
    started_on_reference,
    with_gains_preset,
)

COMMAND = "ddmr results --out docs"
PRESETS: tuple[str, ...] = ("paper", "quiet", "gao")
EVENT_SCENARIOS: tuple[str, ...] = ("warehouse-pickup", "warehouse-push", "warehouse-ramp", "warehouse-blocked")
# (label, controller, preset): the rows of every comparison; the baseline takes no SMC gain,
# so its preset changes nothing and it runs once
CONFIGS: tuple[tuple[str, str, str], ...] = (
    ("eso-smc, paper", "eso-smc", "paper"),
    ("eso-smc, quiet", "eso-smc", "quiet"),
    ("eso-smc, gao", "eso-smc", "gao"),
    ("baseline PI", "baseline", "paper"),
)
# the presets issue 25's targets are judged for (the default, and the one it replaced)
JUDGED: tuple[str, ...] = ("eso-smc, gao", "eso-smc, quiet")
TWIN_PRESETS: tuple[str, ...] = ("gao", "quiet")
# paper-a's runs: (title, encoder counts/rev, PLL bandwidth [rad/s] or None for the scenario's)
PAPER_A_RUNS: tuple[tuple[str, int, float | None], ...] = (
    ("65536 counts/rev", 65536, None),
    ("4096 counts/rev", 4096, None),
    # the estimator matched to the coarse encoder: the count quantisation's idle tones pass the
    # PLL with its bandwidth squared; 150 rad/s is the floor (at 125 a 13 Hz line starts)
    ("4096 counts/rev, PLL bandwidth 150 rad/s", 4096, 150.0),
)
TAIL_SCALES: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
# the outer loop alone (verify.outer_loop): V = V_p, and V_p through the lag the baseline PI
# shows over paper-a's 1-5 s (18.8 ms: its velocity error against dV_p/dt) and a longer one
OUTER_LOOP_LAGS: tuple[tuple[str, float], ...] = (
    ("perfect inner loop (V = V_p)", 0.0), ("V_p through a 19 ms lag", 0.0188), ("V_p through a 60 ms lag", 0.06))
TUNE_SCENARIO = "warehouse-push"
# (label, controller, preset, groups): each inner loop's own gains, the shared kinematic law kept
TUNE_RUNS: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    ("eso-smc, gao", "eso-smc", "gao", ("eso", "smc")),
    ("baseline PI", "baseline", "paper", ("baseline",)),
)
# issue 25's targets
TARGET_SWEEP_WINS = 0.9  # eso-smc better than the baseline in >= 90 % of the default sweep
TARGET_DU_RATIO = 1.5  # mean |du| within 1.5x the baseline's (sweep median, paper-a)
TARGET_LINE_V = 0.05  # no line of the voltage-step spectrum above 0.05 V
TARGET_RMS_4096_M = 0.25e-3  # paper-a at 4096 counts/rev
TARGET_PEAK_V = 12.0  # paper-a


def preset_scenario(name_or_path: str | Path, preset: str, *, encoder_cpr: int | None = None,
                    pll_bandwidth_radps: float | None = None) -> Scenario:
    """A scenario file loaded with `[gains] preset` set (its own gain tables still override)."""
    path = scenario_path(name_or_path)
    doc = with_gains_preset(read_toml(path), preset)
    if encoder_cpr is not None:
        doc["drive"] = {**doc.get("drive", {}), "encoder_cpr": encoder_cpr}
    if pll_bandwidth_radps is not None:
        doc["estimator"] = {**doc.get("estimator", {}), "bandwidth_radps": pll_bandwidth_radps}
    return parse_scenario(doc, path.name, base_dir=path.parent)


def preset_file(name_or_path: str | Path, preset: str, where: Path) -> Path:
    """The same as a file (for the HIL nodes, which load their scenario themselves)."""
    path = scenario_path(name_or_path)
    out = where / f"{path.stem}-{preset}.toml"
    out.write_text(path.read_text(encoding="utf-8") + f'\n[gains]\npreset = "{preset}"\n', encoding="utf-8")
    return out


@dataclass(frozen=True, kw_only=True)
class Run:
    label: str
    controller: str
    preset: str
    metrics: Metrics
    events: list[Any]
    result: SimResult
    smc_integral_peak: float | None = None  # eso-smc: the larger |I| of the two channels over the run


class _IntegralPeak(EsoSmcController):
    """eso-smc, keeping the larger |I| of its two SMC integrals after every tick."""

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        self.peak = 0.0

    def step(self, enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        u = super().step(enc_r, enc_l, ref)
        self.peak = max(self.peak, abs(self.smc_v.integral), abs(self.smc_w.integral))
        return u


@dataclass(kw_only=True)
class Results:
    quick: bool
    paper_a: dict[str, list[Run]] = field(default_factory=dict)  # by PAPER_A_RUNS' title
    events: dict[str, list[Run]] = field(default_factory=dict)
    sweep: dict[str, dict[str, Any]] = field(default_factory=dict)  # by config label
    sweep_cases: int = 0
    sweep_on_reference: dict[str, dict[str, Any]] = field(default_factory=dict)  # the same, started on the reference
    tail: list[tuple[str, float]] = field(default_factory=list)
    # the outer loop alone (verify.outer_loop): paper-a's window RMS by inner-loop model, and
    # the perfect inner loop over the sweep against the baseline PI's runs
    outer_loop: list[tuple[str, float]] = field(default_factory=list)
    outer_loop_sweep: dict[str, Any] = field(default_factory=dict)
    sweep_baseline_rms: Any = None  # the baseline PI's window RMS per sweep case (the ideal's yardstick)
    tuned: list[dict[str, Any]] = field(default_factory=list)
    twins: dict[str, dict[str, Any]] = field(default_factory=dict)  # by preset
    wall_s: float = 0.0


def _run(sc: Scenario, label: str, controller: str, preset: str, duration_s: float | None) -> Run:
    ctl = _IntegralPeak(sc) if controller == "eso-smc" else make_controller(controller, sc)
    r = simulate(sc, ctl, duration_s=duration_s)
    return Run(label=label, controller=controller, preset=preset, metrics=compute_metrics(r),
               events=result_event_metrics(r), result=r,
               smc_integral_peak=ctl.peak if isinstance(ctl, _IntegralPeak) else None)


def _sweep(quick: bool, duration_s: float | None, *, from_reference: bool = False) -> tuple[dict[str, dict[str, Any]], int]:
    from sim.batch import run_batch
    from studies.sweep import SweepSpec

    spec = SweepSpec(n_per_axis=2 if quick else 5)
    cases = spec.cases()
    out: dict[str, dict[str, Any]] = {}
    rms: dict[str, np.ndarray] = {}
    for label, ctl, preset in CONFIGS:
        sc = preset_scenario("paper-a", preset)
        br = run_batch(started_on_reference(sc) if from_reference else sc, cases, controller=ctl, duration_s=duration_s)
        rms[label] = br.rms_position_error_m
        out[label] = {"median_rms_m": float(np.nanmedian(br.rms_position_error_m)),
                      "median_du_v": float(np.nanmedian(br.mean_abs_du_v)),
                      "worst_du_v": float(np.nanmax(br.mean_abs_du_v)),
                      "median_du_rms_v": float(np.nanmedian(br.du_rms_v)),
                      "peak_v": float(np.max(br.max_abs_voltage_v)),
                      "diverged": int(np.count_nonzero(br.diverged))}
    base = rms["baseline PI"]
    out["baseline PI"]["rms_m"] = base
    for label, ctl, _ in CONFIGS:
        if ctl == "eso-smc":
            r = rms[label]
            out[label]["wins"] = int(np.count_nonzero(r < base))
            out[label]["median_ratio"] = float(np.nanmedian(r / base))
    return out, cases.n


def _twins(quick: bool, tmp: Path, preset: str) -> dict[str, Any]:
    from firmware.c_controller import FirmwareUnavailable, LockstepController
    from hil.runner import HilRunConfig, run_hil
    from verify.compare import compare

    dur = 2.0 if quick else 20.0
    sc = preset_scenario("paper-a", preset)
    out: dict[str, Any] = {"duration_s": dur}
    cr = compare(sc, duration_s=dur)
    out["compare"] = {"max_dev_m": cr.max_position_deviation_m, "rms_dev_m": cr.rms_position_deviation_m,
                      "float_rms_m": cr.float_rms_position_error_m, "fixed_rms_m": cr.fixed_rms_position_error_m,
                      "float_du_v": cr.float_mean_abs_du_v, "fixed_du_v": cr.fixed_mean_abs_du_v,
                      "overflow_events": cr.overflow_events}
    try:
        lc = LockstepController(sc)
        simulate(sc, lc, duration_s=dur)
        out["c"] = {"ticks": lc.ticks, "mismatched_ticks": lc.mismatched_ticks}
    except FirmwareUnavailable as exc:  # no compiler here: said in the table, the rest still runs
        out["c"] = {"error": f"{type(exc).__name__}: {exc}"}
    hil_dur = 1.0 if quick else 5.0
    res = run_hil(HilRunConfig(scenario=preset_file("paper-a", preset, tmp), bus="virtual", duration_s=hil_dur))
    out["hil"] = {"duration_s": hil_dur, "matches_inprocess": bool(res.summary.get("matches_inprocess")),
                  "steps": res.summary.get("controller_stats", {}).get("steps")}
    return out


def _tuned(quick: bool) -> list[dict[str, Any]]:
    from firmware.fixed_controller import quantizer_accepts
    from studies.tune import gain_values, tune

    out: list[dict[str, Any]] = []
    for label, ctl, preset, groups in TUNE_RUNS:
        sc = preset_scenario(TUNE_SCENARIO, preset)
        tr = tune(sc, accept=quantizer_accepts, controller=ctl, groups=groups,
                  population=8 if quick else 48, generations=2 if quick else 10, seed=1)
        before = _run(sc, label, ctl, preset, None)
        after = _run(tr.tuned, label, ctl, preset, None)
        gains = {f"{g.removeprefix('gains.')}.{k}": v for (g, k), v in gain_values(tr.tuned, ctl, groups).items()}
        out.append({"label": label, "groups": groups, "before": before, "after": after, "gains": gains,
                    "candidates": tr.candidates_run, "wall_s": tr.wall_time_s})
    return out


def run_results(*, quick: bool = False, progress: ProgressFn | None = None) -> Results:
    """Every run of docs/RESULTS.md (quick: short runs and a 2x2x2 sweep, for tests)."""
    t0 = time.perf_counter()
    res = Results(quick=quick)
    dur = 6.0 if quick else None
    steps: list[tuple[str, Callable[[], None]]] = []
    for title, cpr, bw in PAPER_A_RUNS:
        def pa(title: str = title, cpr: int = cpr, bw: float | None = bw) -> None:
            res.paper_a[title] = [_run(preset_scenario("paper-a", pre, encoder_cpr=cpr, pll_bandwidth_radps=bw),
                                       lab, ctl, pre, dur) for lab, ctl, pre in CONFIGS]
        steps.append((f"paper-a {title}", pa))
    for name in EVENT_SCENARIOS:
        def ev(name: str = name) -> None:
            res.events[name] = [_run(preset_scenario(name, pre), lab, ctl, pre, None) for lab, ctl, pre in CONFIGS]
        steps.append((name, ev))

    def sw() -> None:
        res.sweep, res.sweep_cases = _sweep(quick, dur)
        res.sweep_baseline_rms = res.sweep["baseline PI"].pop("rms_m")
        res.sweep_on_reference, _n = _sweep(quick, dur, from_reference=True)
        res.sweep_on_reference["baseline PI"].pop("rms_m")
    steps.append(("sweep", sw))

    def outer() -> None:
        from studies.sweep import SweepSpec
        from verify.outer_loop import sweep_rms_m, window_rms_m

        base = preset_scenario("paper-a", "paper")
        for label, lag in OUTER_LOOP_LAGS:
            res.outer_loop.append((label, window_rms_m(base, lag_s=lag, duration_s=dur)))
        cases = SweepSpec(n_per_axis=2 if quick else 5).cases()
        ideal = sweep_rms_m(base, cases.d_m, cases.alpha_rad, duration_s=dur)
        b = np.asarray(res.sweep_baseline_rms)
        res.outer_loop_sweep = {"wins": int(np.count_nonzero(ideal < b)), "cases": int(ideal.size),
                                "median_ratio": float(np.nanmedian(ideal / b)), "median_rms_m": float(np.median(ideal))}
    steps.append(("the outer loop alone", outer))

    def tail() -> None:
        base = preset_scenario("paper-a", "paper")
        g = base.gains.baseline
        for k in TAIL_SCALES:
            sc = replace(base, gains=replace(base.gains, baseline=replace(
                g, kp_v_per_radps=k * g.kp_v_per_radps, ki_v_per_rad=k * g.ki_v_per_rad)))
            m = compute_metrics(simulate(sc, make_controller("baseline", sc), duration_s=dur))
            res.tail.append((f"{k:g}x (kp {k * g.kp_v_per_radps:g}, ki {k * g.ki_v_per_rad:g})", m.rms_position_error_m))
    steps.append(("start-up tail", tail))

    def tuned() -> None:
        res.tuned = _tuned(quick)
    steps.append(("tuned against tuned", tuned))

    def tw() -> None:
        with tempfile.TemporaryDirectory(prefix="ddmr-results-") as tmp:
            res.twins = {pre: _twins(quick, Path(tmp), pre) for pre in TWIN_PRESETS}
    steps.append(("twins", tw))
    for i, (_label, fn) in enumerate(steps):
        fn()
        if progress is not None:
            progress((i + 1) / len(steps))
    res.wall_s = time.perf_counter() - t0
    return res


# --- the document ----------------------------------------------------------------------

def _mm(v: float | None, nd: int = 3) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * 1e3:.{nd}f}"


def _s(v: float | None) -> str:
    return "never" if v is None else f"{v:.2f}"


def _gains_text(preset: str) -> str:
    g = GAIN_PRESETS[preset]
    s, e = g.smc, g.eso
    bl = "sgn(s)" if s.boundary_layer == 0.0 else f"boundary_layer {s.boundary_layer:g}"
    eso = ("Table 1's" if e == GAIN_PRESETS["paper"].eso else
           f"beta1 {e.beta1_per_s:g}, beta2 {e.beta2_per_s2:g}, delta {e.delta:g}")
    return f"{eso} | h1 {s.h1:g}, h2 {s.h2_per_s:g}, h3 {s.h3:g}, delta {s.delta:g}, {bl}"


def targets(res: Results) -> list[tuple[str, str, bool]]:
    """(target, measured, met) of issue 25, from the tables' own numbers, for each judged preset."""
    out: list[tuple[str, str, bool]] = []
    if res.sweep:
        for label in ("eso-smc, paper", *JUDGED):
            w = res.sweep[label]["wins"]
            out.append((f"{label}: better than the baseline in >= 90 % of the sweep",
                        f"{w} of {res.sweep_cases} ({100 * w / res.sweep_cases:.0f} %)",
                        w >= TARGET_SWEEP_WINS * res.sweep_cases))
        base = res.sweep["baseline PI"]["median_du_v"]
        for label in JUDGED:
            q = res.sweep[label]["median_du_v"]
            out.append((f"{label}: sweep median mean abs du within 1.5x the baseline's",
                        f"{q:.4f} / {base:.4f} V = {q / base:.2f}x", q <= TARGET_DU_RATIO * base))
    for label in JUDGED:
        pa = {r.label: r for r in res.paper_a.get(PAPER_A_RUNS[0][0], [])}
        if pa:
            q, b = pa[label].metrics, pa["baseline PI"].metrics
            out.append((f"{label}: paper-a mean abs du within 1.5x the baseline's",
                        f"{q.mean_abs_du_v:.4f} / {b.mean_abs_du_v:.4f} V = {q.mean_abs_du_v / b.mean_abs_du_v:.2f}x",
                        q.mean_abs_du_v <= TARGET_DU_RATIO * b.mean_abs_du_v))
            for title, runs in res.paper_a.items():
                by = {r.label: r.metrics for r in runs}
                m, mb = by[label], by["baseline PI"]
                out.append((f"{label}: no line of the voltage-step spectrum above 0.05 V (paper-a, {title})",
                            f"strongest {m.du_peak_v:.3f} V at {m.du_peak_hz:.0f} Hz (baseline {mb.du_peak_v:.3f} V "
                            f"at {mb.du_peak_hz:.0f} Hz)", m.du_peak_v <= TARGET_LINE_V))
            out.append((f"{label}: paper-a peak voltage <= 12 V", f"{q.max_abs_voltage_v:.1f} V",
                        q.max_abs_voltage_v <= TARGET_PEAK_V))
        for title, cpr, _bw in PAPER_A_RUNS:
            coarse = {r.label: r for r in res.paper_a.get(title, [])}
            if cpr == 4096 and coarse:
                m = coarse[label].metrics
                out.append((f"{label}: paper-a at 4096 counts/rev <= 0.25 mm ({title})",
                            f"{_mm(m.rms_position_error_m)} mm", m.rms_position_error_m <= TARGET_RMS_4096_M))
        for name, runs in res.events.items():
            ev_by = {r.label: r for r in runs}
            q_ev, b_ev = ev_by[label].events, ev_by["baseline PI"].events
            for e, be in zip(q_ev, b_ev, strict=True):
                if e.peak_position_error_m is None or be.peak_position_error_m is None:
                    continue
                rec_ok = (e.recovery_1mm_s is not None) and (
                    be.recovery_1mm_s is None or e.recovery_1mm_s <= be.recovery_1mm_s)
                ok = e.peak_position_error_m < be.peak_position_error_m and rec_ok
                out.append((f"{label}: {name} {e.kind} at {e.t_s:g} s better than the baseline (peak and 1 mm recovery)",
                            f"peak {_mm(e.peak_position_error_m, 2)} vs {_mm(be.peak_position_error_m, 2)} mm, "
                            f"recovery {_s(e.recovery_1mm_s)} vs {_s(be.recovery_1mm_s)} s", ok))
    return out


def _sweep_table(sweep: dict[str, dict[str, Any]], n_cases: int) -> list[str]:
    L = ["| controller, preset | cases better than the baseline | median RMS ratio (to the baseline) | "
         "median RMS [mm] | median / worst mean abs du [V] | median du RMS [V] | peak V | diverged |",
         "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for label, _c, _p in CONFIGS:
        s = sweep[label]
        wins = f"{s['wins']} of {n_cases}" if "wins" in s else "-"
        ratio = f"{s['median_ratio']:.3f}" if "median_ratio" in s else "-"
        L.append(f"| {label} | {wins} | {ratio} | {_mm(s['median_rms_m'])} | {s['median_du_v']:.4f} / "
                 f"{s['worst_du_v']:.4f} | {s['median_du_rms_v']:.4f} | {s['peak_v']:.1f} | {s['diverged']} |")
    L.append("")
    return L


def markdown(res: Results, *, figures: list[Path] | None = None, rel_to: Path | None = None) -> str:
    L = [
        "# Results: the paper's controller against a PI loop",
        "",
        f"Every figure on this page is made by `{COMMAND}` (it rewrites this file and "
        "docs/results/*.png; "
        + ("a `--quick` run: short runs and a 2x2x2 sweep, not the figures to quote" if res.quick else
           f"{res.wall_s:.0f} s wall on the 2-core development machine") + "). "
        "The gains of each row are its scenario's `[gains] preset` (docs/SCENARIOS.md); the baseline "
        "is the PI wheel-speed loop of docs/ALGORITHM.md with its default gains (kp 3 V s/rad, ki 60 V/rad). "
        "Both controllers share the kinematic law, the velocity estimator (the PLL), the odometry and the rates.",
        "",
        "| preset | eso-smc's ESO gains | its SMC gains (kinematic gains: Table 1) |",
        "|---|---|---|",
        *[f"| {p}{' (the default)' if p == DEFAULT_GAIN_PRESET else ''} | {_gains_text(p)} |" for p in PRESETS],
        "",
        f"A scenario without `[gains] preset` runs {DEFAULT_GAIN_PRESET}; `ddmr paper` runs paper (Table 1).",
        "",
        "Metrics (docs/OUTPUTS.md): position RMS and max over t >= 5 s; mean |du| and du RMS over both "
        "wheels' voltage steps u[k] - u[k-1] in that window; the line is the strongest bin of their "
        "spectrum (Hann window; a limit cycle stands out of the count noise there).",
        "",
        "## Targets (issue 25)",
        "",
        "| target | measured | met |",
        "|---|---|---|",
        *[f"| {t} | {m} | {'yes' if ok else '**no**'} |" for t, m, ok in targets(res)],
        "",
    ]
    for title, runs in res.paper_a.items():
        L += [f"## paper-a, {title}",
              "",
              "| controller, preset | pos RMS [mm] | pos max [mm] | peak V | mean abs du [V] | du RMS [V] | "
              "strongest du line | ESO f0_1 error RMS [m/s^2] | velocity error RMS [m/s] |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in runs:
            m = r.metrics
            f0 = "-" if m.rms_f0_error_v_mps2 is None else f"{m.rms_f0_error_v_mps2:.3f}"
            L.append(f"| {r.label} | {_mm(m.rms_position_error_m)} | {_mm(m.max_position_error_m)} | "
                     f"{m.max_abs_voltage_v:.1f} | {m.mean_abs_du_v:.4f} | {m.du_rms_v:.4f} | "
                     f"{m.du_peak_v:.3f} V at {m.du_peak_hz:.1f} Hz | {f0} | {m.rms_velocity_error:.2e} |")
        L.append("")
    if res.events:
        L += ["## Disturbance events", "",
              "Per event (sim.metrics.EventMetrics): the peak position error until the next event (at most 5 s), "
              "the time until it stays below 1 cm and 1 mm, and the integral of the error over the 2 s after it.",
              "",
              "| scenario | event | controller, preset | peak [mm] | recovery 1 cm [s] | recovery 1 mm [s] | "
              "integral 2 s [mm s] | mean abs du [V] | peak V |",
              "|---|---|---|---:|---:|---:|---:|---:|---:|"]
        for name, runs in res.events.items():
            for r in runs:
                for e in r.events:
                    if e.peak_position_error_m is None:
                        continue
                    integ = "-" if e.integral_position_error_2s_m_s is None else f"{e.integral_position_error_2s_m_s * 1e3:.3f}"
                    L.append(f"| {name} | {e.kind} at {e.t_s:g} s | {r.label} | {_mm(e.peak_position_error_m, 2)} | "
                             f"{_s(e.recovery_1cm_s)} | {_s(e.recovery_1mm_s)} | {integ} | "
                             f"{r.metrics.mean_abs_du_v:.4f} | {r.metrics.max_abs_voltage_v:.1f} |")
        L.append("")
        L += ["Anti-windup: the SMC integral does not advance while the output saturates (docs/ALGORITHM.md "
              "step 5). Over each whole run, eso-smc's larger |I| of its two channels against its clamp "
              "(`gains.smc.integral_limit`) and the time at the supply:", "",
              "| scenario | controller, preset | peak abs I | clamp | time at the supply [s] |", "|---|---|---:|---:|---:|"]
        for name, runs in res.events.items():
            for r in runs:
                if r.smc_integral_peak is not None:
                    sc = r.result.scenario
                    t_sat = float(np.count_nonzero(r.result.saturated)) * sc.rates.inner_dt_s
                    L.append(f"| {name} | {r.label} | {r.smc_integral_peak:.4f} | {sc.gains.smc.integral_limit:g} | "
                             f"{t_sat:.2f} |")
        L.append("")
    if res.sweep:
        L += [f"## The load sweep ({res.sweep_cases} cases on paper-a: d 0-0.15 m, alpha -90..90 deg, m_l 0-5 kg)", ""]
        L += _sweep_table(res.sweep, res.sweep_cases)
    if res.sweep_on_reference:
        L += ["The same sweep started on the reference (pose and speeds, as the fault matrix runs it: no "
              "start-up offset, so the window holds the tracking under the load alone; not the target's sweep):",
              ""]
        L += _sweep_table(res.sweep_on_reference, res.sweep_cases)
    if res.tail:
        L += ["## What the sweep's window measures",
              "",
              "paper-a starts 0.2 m and 15 deg off the reference; after 5 s both controllers are still on the "
              "tail of the kinematic law's convergence (k1 1.5 1/s), the same law for both. The baseline PI "
              "at other gains, same runs otherwise (paper-a position RMS after 5 s):",
              "",
              "| baseline PI gains | pos RMS [mm] |",
              "|---|---:|",
              *[f"| {lab} | {_mm(v)} |" for lab, v in res.tail],
              "",
              "A slower velocity loop gives the lower figure: the window ranks how the inner loop's lag shapes "
              "the shared outer loop's start-up, not how well it holds a speed or rejects a disturbance (the "
              "event table above measures that).",
              ""]
    if res.outer_loop:
        L += ["The outer loop alone (verify.outer_loop: the tracked point's kinematics, the same reference "
              "and law (15), the robot's v, w set by a model of the inner loop instead of a plant; paper-a's "
              "window RMS):",
              "",
              "| inner loop | pos RMS [mm] |",
              "|---|---:|",
              *[f"| {lab} | {_mm(v)} |" for lab, v in res.outer_loop],
              ""]
        if res.outer_loop_sweep:
            o = res.outer_loop_sweep
            L += [f"Over the sweep the perfect inner loop has the lower RMS than the baseline PI's runs in "
                  f"{o['wins']} of {o['cases']} cases (median ratio {o['median_ratio']:.3f}): a velocity loop "
                  "that tracks V_p exactly does not win the sweep's window either. The target of >= 90 % "
                  "there cannot be met by the inner loop; a lag in the command helps the figure, and the "
                  "baseline has one.",
                  ""]
    if res.tuned:
        L += [f"## Tuned against tuned ({TUNE_SCENARIO})",
              "",
              "`ddmr tune`'s search (studies.tune: the same population, generations, seed and validation paths "
              "for both) over each inner loop's own gains only; the kinematic gains stay Table 1's for both. "
              "Position RMS over t >= 5 s and each event's peak, before and after:",
              "",
              "| controller (gains searched) | pos RMS before -> after [mm] | mean abs du before -> after [V] | "
              "event peaks after [mm] | tuned gains | candidates, wall |",
              "|---|---:|---:|---|---|---:|"]
        for t in res.tuned:
            b, a = t["before"].metrics, t["after"].metrics
            peaks = ", ".join(f"{e.kind} {e.t_s:g} s: {_mm(e.peak_position_error_m, 2)}" for e in t["after"].events
                              if e.peak_position_error_m is not None)
            gains = ", ".join(f"{k} {v:.4g}" for k, v in t["gains"].items())
            L.append(f"| {t['label']} ({', '.join(t['groups'])}) | {_mm(b.rms_position_error_m)} -> "
                     f"{_mm(a.rms_position_error_m)} | {b.mean_abs_du_v:.4f} -> {a.mean_abs_du_v:.4f} | {peaks} | "
                     f"{gains} | {t['candidates']}, {t['wall_s']:.0f} s |")
        L.append("")
    for preset, tw in res.twins.items():
        c = tw["compare"]
        cc = tw["c"]
        c_text = (f"{cc['mismatched_ticks']} mismatched of {cc['ticks']} ticks" if "ticks" in cc else f"not run: {cc['error']}")
        h = tw["hil"]
        L += [f"## The twins, {preset} preset (paper-a)",
              "",
              "| check | result |",
              "|---|---|",
              f"| fixed point against float ({tw['duration_s']:g} s, verify.compare) | max / RMS position deviation "
              f"{_mm(c['max_dev_m'])} / {_mm(c['rms_dev_m'])} mm; tracking RMS {_mm(c['float_rms_m'])} / "
              f"{_mm(c['fixed_rms_m'])} mm; mean abs du {c['float_du_v']:.4f} / {c['fixed_du_v']:.4f} V; "
              f"{c['overflow_events']} overflow events |",
              f"| C firmware against the model, word for word ({tw['duration_s']:g} s) | {c_text} |",
              f"| HIL lockstep over the virtual bus ({h['duration_s']:g} s) | `matches_inprocess` "
              f"{'true' if h['matches_inprocess'] else 'false'}, {h['steps']} steps |",
              ""]
    if figures:
        L += ["## Plots", ""]
        for f in figures:
            rel = f.relative_to(rel_to) if rel_to is not None else f
            L += [f"![{f.stem}]({rel.as_posix()})", ""]
    return "\n".join(L).rstrip() + "\n"


def plots(res: Results, out_dir: Path) -> list[Path]:
    """The voltage-step spectra on paper-a and the events' position errors, as PNGs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    runs = res.paper_a.get(PAPER_A_RUNS[0][0])
    if runs:
        fig, ax = plt.subplots(figsize=(8, 4))
        for r in runs:
            t = r.result.t_s
            m = t >= 5.0 - 1e-12
            du = np.diff(r.result.u_r_v)[m[1:]]
            if du.size < 16:
                continue
            amp = line_amplitudes_v(du)
            f = np.fft.rfftfreq(du.size, float(t[1] - t[0]))
            ax.semilogy(f[1:], amp[1:], lw=0.6, label=r.label)
        ax.axhline(TARGET_LINE_V, color="k", ls="--", lw=0.8, label="target line 0.05 V")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("|du| line amplitude [V]")
        ax.set_title("paper-a: spectrum of the right wheel's voltage steps (t >= 5 s)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = out_dir / "du_spectrum.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)
    if res.events:
        fig, axes = plt.subplots(len(res.events), 1, figsize=(8, 2.6 * len(res.events)), squeeze=False)
        for ax, (name, evruns) in zip(axes[:, 0], res.events.items(), strict=True):
            for r in evruns:
                ax.plot(r.result.t_s, r.result.position_error_m * 1e3, lw=0.8, label=r.label)
            for e in evruns[0].result.scenario.events:
                if e.t_s > 0.0:
                    ax.axvline(e.t_s, color="grey", ls=":", lw=0.8)
            ax.set_yscale("log")
            ax.set_ylim(1e-3, None)
            ax.set_ylabel("pos error [mm]")
            ax.set_title(name, fontsize=9)
        axes[-1, 0].set_xlabel("t [s]")
        axes[0, 0].legend(fontsize=8)
        fig.tight_layout()
        p = out_dir / "events.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)
    return files


def write(res: Results, out: Path) -> list[Path]:
    """OUT/RESULTS.md and OUT/results/*.png; the paths written."""
    figs = plots(res, out / "results")
    doc = out / "RESULTS.md"
    doc.write_text(markdown(res, figures=figs, rel_to=out), encoding="utf-8")
    return [doc, *figs]
