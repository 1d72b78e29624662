"""PNG figures of a `ddmr hil run` (the only runner module importing matplotlib).

Consumes what hil.runner.run_hil returns: the run as a SimResult (plant samples joined with
controller steps), the in-process reference run, and the controller's timing samples
(loop period from its feedback arrival times; command-to-feedback latencies when the
controller ran in this process).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
from matplotlib.figure import Figure

from sim.closed_loop import SimResult
from sim.plots import _save, mark_events, plot_errors, plot_xy


def plot_voltages_hil(r: SimResult, path: Path, *, title: str) -> Path:
    fig = Figure(figsize=(7.5, 4.0))
    ax = fig.add_subplot()
    ax.plot(r.t_s, r.u_r_v, lw=0.6, label="u_r (commanded over CAN)")
    ax.plot(r.t_s, r.u_l_v, lw=0.6, label="u_l")
    lim = r.scenario.drive.supply_v
    ax.axhline(lim, color="k", lw=0.6, ls=":", label=f"supply +/-{lim:g} V")
    ax.axhline(-lim, color="k", lw=0.6, ls=":")
    if r.t_s.size:
        mark_events(ax, r.scenario.events, float(r.t_s[-1]))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("wheel voltage [V]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title)
    return _save(fig, path)


def plot_timing(period_s: np.ndarray, latency_s: np.ndarray | None, path: Path, *, title: str, nominal_s: float) -> Path:
    """Histograms of the loop period and of the command-to-feedback latency [us]."""
    fig = Figure(figsize=(7.5, 5.5))
    ax1, ax2 = fig.subplots(2, 1)
    if period_s.size:
        ax1.hist(period_s * 1e6, bins=80, color="C0")
        ax1.set_yscale("log")
    ax1.axvline(nominal_s * 1e6, color="k", lw=0.8, ls=":", label=f"nominal {nominal_s * 1e6:.0f} us")
    ax1.set_xlabel("loop period (feedback to feedback) [us]")
    ax1.set_ylabel("count")
    ax1.legend(fontsize=8)
    if latency_s is not None and latency_s.size:
        ax2.hist(latency_s * 1e6, bins=80, color="C1")
        ax2.set_yscale("log")
        ax2.set_xlabel("command-to-feedback latency [us]")
    else:
        ax2.text(0.5, 0.5, "latency samples not recorded (node processes)", ha="center", va="center",
                 transform=ax2.transAxes)
        ax2.set_xticks([])
    ax2.set_ylabel("count")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    ax1.set_title(title)
    return _save(fig, path)


def plot_hil_run(
    result: SimResult, reference: SimResult | None, out_dir: Path, *, mode: str,
    t_rx_s: np.ndarray, latency_s: np.ndarray | None,
) -> dict[str, Path]:
    """xy.png, errors.png, voltages.png, timing.png of one HIL run."""
    name = f"{result.scenario.name} / hil {mode}"
    runs = [("HIL", result)] + ([("in-process", reference)] if reference is not None else [])
    period = np.diff(np.asarray(t_rx_s, dtype=float))
    period = period[np.isfinite(period)]
    return {
        "plot_xy": plot_xy(runs, out_dir / "xy.png", title=f"{name}: XY"),
        "plot_errors": plot_errors(runs, out_dir / "errors.png", title=f"{name}: tracking errors"),
        "plot_voltages": plot_voltages_hil(result, out_dir / "voltages.png", title=f"{name}: wheel voltages"),
        "plot_timing": plot_timing(period, latency_s, out_dir / "timing.png", title=f"{name}: timing",
                                   nominal_s=result.scenario.rates.inner_dt_s),
    }
