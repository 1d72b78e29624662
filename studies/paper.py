"""Regenerate the paper's Fig. 4 and a metrics table, plus where the ESO helps (issue 2)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sim.closed_loop import SimResult, simulate
from sim.controllers import make_controller
from sim.metrics import Metrics, compute_metrics
from sim.plots import plot_errors, plot_xy
from sim.scenario import load_scenario

PaperProgress = Callable[[str, float], None]

# (scenario, controller) runs of the report; Fig. 4(a) = paper-a, paper-b with eso-smc,
# Fig. 4(b) = paper-a eso-smc vs the baseline cascade.
RUNS: tuple[tuple[str, str], ...] = (
    ("paper-a", "eso-smc"), ("paper-a", "baseline"),
    ("paper-b", "eso-smc"), ("paper-b", "baseline"),
    ("load-step", "eso-smc"), ("load-step", "baseline"),
    ("disturbance", "eso-smc"), ("disturbance", "baseline"),
    ("figure8", "eso-smc"), ("figure8", "baseline"),
)
# Table 1's gains with sgn(s), whatever the loader's default preset (sim.params.GAIN_PRESETS)
PAPER_PRESET = "paper"
LOAD_STEP_WINDOW_S = 3.0  # after the load is placed, compare over this long


@dataclass(frozen=True, kw_only=True)
class PaperReport:
    results: dict[tuple[str, str], SimResult]
    metrics: dict[tuple[str, str], Metrics]
    windowed: dict[tuple[str, str], Metrics]  # load-step / disturbance: just after the event
    markdown: str
    files: list[Path]


def _event_window(r: SimResult) -> tuple[float, float] | None:
    sc = r.scenario
    if sc.load_step_s is not None:
        return sc.load_step_s, sc.load_step_s + LOAD_STEP_WINDOW_S
    if sc.disturbance is not None:
        return sc.disturbance.start_s, sc.duration_s
    return None


def _mm(x: float) -> str:
    return f"{x * 1e3:.3f}"


def _table(metrics: dict[tuple[str, str], Metrics]) -> list[str]:
    lines = [
        "| scenario | controller | pos RMS [mm] | pos max [mm] | settle [s] | vel err RMS [m/s] | ESO err f0_1 [m/s^2] | peak V | mean abs du [V] | sat [s] | wall [s] |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for (sc, ctl), m in metrics.items():
        settle = f"{m.settling_time_s:.2f}" if m.settling_time_s is not None else "never"
        f0e = f"{m.rms_f0_error_v_mps2:.3f}" if m.rms_f0_error_v_mps2 is not None else "-"
        lines.append(
            f"| {sc} | {ctl} | {_mm(m.rms_position_error_m)} | {_mm(m.max_position_error_m)} | {settle} | "
            f"{m.rms_velocity_error:.2e} | {f0e} | {m.max_abs_voltage_v:.1f} | {m.mean_abs_du_v:.3f} | {m.time_saturated_s:.3f} | {m.wall_time_s:.2f} |"
        )
    return lines


def run_paper(out_dir: Path, *, progress: PaperProgress | None = None) -> PaperReport:
    """Run RUNS, write fig4a/fig4b (XY + errors) PNGs and paper_metrics.md into out_dir."""
    results: dict[tuple[str, str], SimResult] = {}
    for sc_name, ctl in RUNS:
        sc = load_scenario(sc_name, gains_preset=PAPER_PRESET)
        label = f"{sc_name} / {ctl}"
        cb = (lambda f, lab=label: progress(lab, f)) if progress is not None else None
        results[(sc_name, ctl)] = simulate(sc, make_controller(ctl, sc), progress=cb)
    metrics = {k: compute_metrics(r) for k, r in results.items()}
    windowed: dict[tuple[str, str], Metrics] = {}
    for k, r in results.items():
        w = _event_window(r)
        if w is not None:
            windowed[k] = compute_metrics(r, window_s=w)

    a, b = results[("paper-a", "eso-smc")], results[("paper-b", "eso-smc")]
    base = results[("paper-a", "baseline")]
    files = [
        plot_xy([("case A (2 kg, 0.05 m, +30 deg)", a), ("case B (4 kg, 0.12 m, -60 deg)", b)],
                out_dir / "fig4a_xy.png", title="Fig. 4(a): circle tracking, two load offsets (eso-smc)"),
        plot_errors([("case A", a), ("case B", b)], out_dir / "fig4a_errors.png",
                    title="Fig. 4(a): tracking errors, two load offsets"),
        plot_xy([("ESO + SMC (proposed)", a), ("PI cascade (baseline)", base)],
                out_dir / "fig4b_xy.png", title="Fig. 4(b): proposed vs baseline, paper-a"),
        plot_errors([("ESO + SMC", a), ("PI cascade", base)], out_dir / "fig4b_errors.png",
                    title="Fig. 4(b): proposed vs baseline, paper-a"),
    ]

    lines = [
        "# Paper reproduction: metrics",
        "",
        "Default rates: outer 100 Hz, inner 1000 Hz, encoder 65536 CPR, supply 24 V. "
        "Metrics over t >= 5 s; velocity error is the wheel-rim speed error of the true V "
        "against V_p; settling = first time after which the position error stays < 1 cm.",
        "",
        *_table(metrics),
        "",
        "## Where the ESO helps: baseline / eso-smc ratios",
        "",
        "Just after the event (load placed at 10 s: 10-13 s; disturbance from 8 s: 8-20 s).",
        "",
        "| scenario | window [s] | vel err ratio | pos RMS ratio | pos max ratio | eso-smc pos RMS [mm] | baseline pos RMS [mm] |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for sc_name in ("load-step", "disturbance", "figure8"):
        src = windowed if (sc_name, "eso-smc") in windowed else metrics
        e, bl = src[(sc_name, "eso-smc")], src[(sc_name, "baseline")]
        lines.append(
            f"| {sc_name} | {e.window_start_s:.0f}-{e.window_end_s:.0f} | "
            f"{bl.rms_velocity_error / e.rms_velocity_error:.2f} | "
            f"{bl.rms_position_error_m / e.rms_position_error_m:.2f} | "
            f"{bl.max_position_error_m / e.max_position_error_m:.2f} | "
            f"{_mm(e.rms_position_error_m)} | {_mm(bl.rms_position_error_m)} |"
        )
    lines.append("")
    md = "\n".join(lines)
    md_path = out_dir / "paper_metrics.md"
    md_path.write_text(md, encoding="utf-8")
    files.append(md_path)
    return PaperReport(results=results, metrics=metrics, windowed=windowed, markdown=md, files=files)
