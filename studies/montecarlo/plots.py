"""Histograms and scatter plots of a McResult (matplotlib, Agg; the Monte Carlo's only plotting module).

mc_hist.png: per figure (position RMS, peak voltage, time saturated, mean |du| when
present) one panel with every controller's histogram, the failure limit drawn.
mc_scatter.png: position RMS against each of the most influential parameters (by |rho|
for the first controller), one colour per controller, diverged samples along the top.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
from matplotlib.figure import Figure

from studies.montecarlo.engine import McResult
from studies.montecarlo.report import RMS_LIMIT_M, SATURATION_LIMIT_S, controller_summary

_COLORS = {"eso-smc": "tab:blue", "baseline": "tab:orange"}


def plot_montecarlo(res: McResult, out_dir: Path, *, n_scatter: int = 6) -> list[Path]:
    paths = []
    keys = [("rms_position_error_m", "position RMS [mm]", 1e3, RMS_LIMIT_M * 1e3, True),
            ("max_abs_voltage_v", "peak abs u [V]", 1.0, None, False),
            ("time_saturated_s", "time saturated [s]", 1.0, SATURATION_LIMIT_S, False)]
    if all("mean_abs_du_v" in res.figures[c] for c in res.controllers):
        keys.append(("mean_abs_du_v", "mean abs du [V]", 1.0, None, True))
    fig = Figure(figsize=(5.0 * len(keys), 3.8))
    for j, (key, label, scale, limit, log) in enumerate(keys):
        ax = fig.add_subplot(1, len(keys), j + 1)
        data = {c: res.figures[c][key] * scale for c in res.controllers}
        finite = np.concatenate([v[np.isfinite(v)] for v in data.values()])
        if finite.size == 0:
            continue
        lo, hi = float(finite.min()), float(finite.max())
        use_log = log and lo > 0 and hi / lo > 20.0
        bins = np.geomspace(lo, hi, 40) if use_log else np.linspace(lo, max(hi, lo + 1e-12), 40)
        for c, v in data.items():
            ax.hist(v[np.isfinite(v)], bins=bins.tolist(), alpha=0.55, color=_COLORS.get(c), label=c)
        if use_log:
            ax.set_xscale("log")
        if limit is not None:
            ax.axvline(limit, color="red", lw=1, ls="--", label="failure limit")
        ax.set_xlabel(label)
        ax.set_ylabel("samples")
        ax.legend(fontsize=7)
    fig.suptitle(f"{res.spec.name}: {res.n} samples ({res.spec.sampling}, seed {res.spec.seed})", fontsize=10)
    fig.tight_layout()
    p = out_dir / "mc_hist.png"
    fig.savefig(p, dpi=100)
    paths.append(p)

    sens = controller_summary(res, res.controllers[0])["sensitivity"][:n_scatter]
    if sens:
        cols = min(3, len(sens))
        rows = (len(sens) + cols - 1) // cols
        fig = Figure(figsize=(4.6 * cols, 3.6 * rows))
        for j, e in enumerate(sens):
            ax = fig.add_subplot(rows, cols, j + 1)
            x = res.samples.values[e["param"]]
            top = 0.0
            for c in res.controllers:
                y = res.figures[c]["rms_position_error_m"] * 1e3
                if np.any(np.isfinite(y)):
                    top = max(top, float(np.nanmax(y)))
            for c in res.controllers:
                y = res.figures[c]["rms_position_error_m"] * 1e3
                div = res.figures[c]["diverged"].astype(bool)
                ax.scatter(x[~div], y[~div], s=3, alpha=0.5, color=_COLORS.get(c), label=c)
                if np.any(div):
                    ax.scatter(x[div], np.full(int(div.sum()), top * 1.5 if top > 0 else 1.0), s=8, marker="x",
                               color=_COLORS.get(c), label=f"{c} diverged")
            ax.axhline(RMS_LIMIT_M * 1e3, color="red", lw=1, ls="--")
            ax.set_yscale("log")
            ax.set_xlabel(e["param"])
            ax.set_ylabel("position RMS [mm]")
            ax.set_title(f"rho = {e['spearman_rho']:.2f} ({res.controllers[0]})", fontsize=9)
            if j == 0:
                ax.legend(fontsize=7)
        fig.tight_layout()
        p = out_dir / "mc_scatter.png"
        fig.savefig(p, dpi=100)
        paths.append(p)
    return paths
