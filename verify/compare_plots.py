"""PNG figures of a verify.compare.CompareResult and the report that embeds them (the only
compare module importing matplotlib; it imports verify.compare, never the reverse)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
from matplotlib.figure import Figure

from verify.compare import CompareResult, report_markdown


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_trajectories(r: CompareResult, path: Path) -> Path:
    """Reference, float and fixed XY paths overlaid."""
    fig = Figure(figsize=(6.4, 6.0))
    ax = fig.add_subplot()
    f, x = r.float_run, r.fixed_run
    ax.plot(f.x_ref_m, f.y_ref_m, "k--", lw=1.0, alpha=0.6, label="reference")
    ax.plot(f.x_m, f.y_m, lw=2.4, alpha=0.6, label="float eso-smc")
    ax.plot(x.x_m, x.y_m, lw=1.0, label="fixed (firmware model)")
    ax.plot(f.x_m[0], f.y_m[0], "ko")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{r.scenario.name}: float vs fixed point")
    return _save(fig, path)


def plot_deviation(r: CompareResult, path: Path) -> Path:
    """Position deviation [mm] (log) and wheel-voltage deviation [V] vs time, with the floor."""
    t = r.float_run.t_s
    fig = Figure(figsize=(7.5, 5.5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.semilogy(t, np.maximum(r.position_deviation_m * 1e3, 1e-7), lw=1.0, label="fixed vs float")
    ax1.semilogy(t, np.maximum(r.floor_position_deviation_m * 1e3, 1e-7), lw=0.8, color="0.5", label="floor: float, x0 + 1 um")
    ax1.axhline(1.0, color="r", ls=":", lw=1.0, label="1 mm target")
    ax1.set_ylabel("position deviation [mm]")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.plot(t, r.voltage_deviation_v, lw=0.6)
    ax2.set_ylabel("max |du| over wheels [V]")
    ax2.set_xlabel("t [s]")
    ax2.grid(True, alpha=0.3)
    ax1.set_title(f"{r.scenario.name}: fixed-point deviation from the float controller")
    return _save(fig, path)


def write_report(r: CompareResult, out_dir: Path) -> list[Path]:
    """compare.md, compare.json-free PNGs (trajectories, deviation vs time) into out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = [
        plot_trajectories(r, out_dir / "compare_xy.png"),
        plot_deviation(r, out_dir / "compare_deviation.png"),
    ]
    md = out_dir / "compare.md"
    md.write_text(report_markdown(r, figs), encoding="utf-8")
    return [md, *figs]
