"""PNG figures of a `ddmr tune` result (studies.tune.TuneResult): before/after on the training path."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from matplotlib.figure import Figure

from sim.plots import _save, plot_errors, plot_xy
from studies.tune import TuneResult


def plot_tune(res: TuneResult, out_dir: Path) -> list[Path]:
    """xy.png, errors.png, voltages.png (start vs tuned gains), convergence.png."""
    name = res.scenario.name
    files: list[Path] = []
    runs = [(lab, r) for lab, r in (("start gains", res.before_run), ("tuned gains", res.after_run)) if r is not None]
    if runs:
        files.append(plot_xy(runs, out_dir / "xy.png", title=f"{name}: start vs tuned gains"))
        files.append(plot_errors(runs, out_dir / "errors.png", title=f"{name}: tracking errors"))
        fig = Figure(figsize=(7.5, 5.5))
        axes = fig.subplots(len(runs), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (lab, r) in zip(axes, runs, strict=True):
            ax.plot(r.t_s, r.u_r_v, lw=0.6, label="u_r")
            ax.plot(r.t_s, r.u_l_v, lw=0.6, label="u_l")
            lim = r.scenario.drive.supply_v
            ax.axhline(lim, color="k", lw=0.6, ls=":")
            ax.axhline(-lim, color="k", lw=0.6, ls=":")
            ax.set_ylabel(f"{lab}\nvoltage [V]")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8, loc="upper right")
        axes[-1].set_xlabel("t [s]")
        axes[0].set_title(f"{name}: wheel voltages (dotted: the supply)")
        files.append(_save(fig, out_dir / "voltages.png"))
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.add_subplot()
    gens = range(1, len(res.best_cost_per_generation) + 1)
    ax.plot(list(gens), list(res.best_cost_per_generation), "o-")
    ax.set_xlabel("generation")
    ax.set_ylabel("best cost J (1 = start gains' RMS)")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{name}: gain search")
    files.append(_save(fig, out_dir / "convergence.png"))
    return files
