"""Heatmaps of a SweepResult (matplotlib, Agg; the sweep's only plotting module).

One PNG per metric (position RMS, settling time, time saturated). Rows: pairs of load
axes; columns: the controllers (same colour scale, so proposed vs baseline reads at a
glance) plus, for the RMS, baseline / eso-smc. Each cell is the worst case over the axis
not shown (max, with "never"/"diverged" counted as worst: grey cells). A red star marks
the base scenario's own load (its position on the two axes shown).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure

from studies.sweep import AXIS_LIMITS, SweepResult

_LABELS = {"d_m": "d [m]", "alpha_deg": "alpha [deg]", "ml_kg": "m_l [kg]"}
_TITLES = {
    "rms_position_error_m": ("position RMS [mm]", 1e3),
    "settling_time_s": ("settling time (< 1 cm) [s]; grey: never", 1.0),
    "time_saturated_s": ("time saturated [% of run]", None),
}


def _axis_pairs(result: SweepResult) -> list[tuple[int, int]]:
    shape = result.spec.shape
    varied = [i for i, s in enumerate(shape) if s > 1]
    if len(varied) >= 2:
        return list(itertools.combinations(varied, 2))
    if len(varied) == 1:
        other = 1 if varied[0] == 0 else 0
        return [tuple(sorted((varied[0], other)))]  # type: ignore[list-item]
    return [(0, 1)]


def _reduce(grid: np.ndarray, keep: tuple[int, int]) -> np.ndarray:
    """Worst case (max) over the axis not kept; NaN (never/diverged) propagates as worst."""
    drop = ({0, 1, 2} - set(keep)).pop()
    return np.max(grid, axis=drop)


def _edges(vals: np.ndarray) -> np.ndarray:
    if vals.size == 1:
        return np.array([vals[0] - 0.5, vals[0] + 0.5]) if vals[0] != 0 else np.array([-0.5, 0.5])
    mid = (vals[1:] + vals[:-1]) / 2.0
    return np.concatenate([[2 * vals[0] - mid[0]], mid, [2 * vals[-1] - mid[-1]]])


def plot_sweep(result: SweepResult, out_dir: Path) -> list[Path]:
    """Write sweep_<metric>.png for each metric; return the paths."""
    names = list(AXIS_LIMITS)
    axes_vals = result.axes
    ctls = list(result.results)
    pairs = _axis_pairs(result)
    paths: list[Path] = []
    for metric, (title, scale) in _TITLES.items():
        grids = {}
        for c in ctls:
            g = result.grid(c, metric)
            if scale is None:
                g = 100.0 * g / result.duration_s
            else:
                g = g * scale
            grids[c] = g
        ratio = metric == "rms_position_error_m" and {"eso-smc", "baseline"} <= set(ctls)
        ncols = len(ctls) + (1 if ratio else 0)
        fig = Figure(figsize=(4.4 * ncols, 3.6 * len(pairs)))
        for row, (i, j) in enumerate(pairs):
            reduced = {c: _reduce(grids[c], (i, j)) for c in ctls}
            finite = np.concatenate([v[np.isfinite(v)].ravel() for v in reduced.values()])
            vmin = float(finite.min()) if finite.size else 0.0
            vmax = float(finite.max()) if finite.size else 1.0
            use_log = metric == "rms_position_error_m" and vmin > 0 and vmax / vmin > 20.0
            norm = LogNorm(vmin, vmax) if use_log else Normalize(vmin, max(vmax, vmin + 1e-12))
            xe, ye = _edges(axes_vals[names[i]]), _edges(axes_vals[names[j]])
            panels: list[tuple[str, np.ndarray, Normalize, str]] = [(c, reduced[c], norm, "viridis") for c in ctls]
            if ratio:
                with np.errstate(divide="ignore", invalid="ignore"):
                    q = reduced["baseline"] / reduced["eso-smc"]
                qf = q[np.isfinite(q) & (q > 0)]
                lo, hi = (float(qf.min()), float(qf.max())) if qf.size else (0.5, 2.0)
                qn: Normalize = LogNorm(lo, hi) if hi / lo > 20.0 else Normalize(lo, max(hi, lo * 1.001))
                panels.append(("baseline / eso-smc", q, qn, "magma"))
            for col, (label, data, nrm, cmap_name) in enumerate(panels):
                ax = fig.add_subplot(len(pairs), ncols, row * ncols + col + 1)
                cmap = matplotlib.colormaps[cmap_name].with_extremes(bad="lightgrey")
                mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(data).T, cmap=cmap, norm=nrm, shading="flat")
                fig.colorbar(mesh, ax=ax)
                ax.set_xlabel(_LABELS[names[i]])
                ax.set_ylabel(_LABELS[names[j]])
                ax.set_title(label, fontsize=9)
                own = result.scenario_case
                ax.plot([own[names[i]]], [own[names[j]]], marker="*", markersize=13, color="red",
                        markeredgecolor="white", linestyle="none", label=f"{result.scenario.name}'s load")
                if row == 0 and col == 0:
                    ax.legend(fontsize=7, loc="upper right")
                if data.size <= 64:
                    xs, ys = axes_vals[names[i]], axes_vals[names[j]]
                    for a in range(data.shape[0]):
                        for b in range(data.shape[1]):
                            v = data[a, b]
                            # dark text on the bright end of the colour map, white elsewhere
                            bright = bool(np.isfinite(v)) and float(nrm(v)) > 0.7
                            ax.text(xs[a], ys[b], "-" if not np.isfinite(v) else f"{v:.3g}",
                                    ha="center", va="center", fontsize=6, color="black" if bright else "white")
        fig.suptitle(f"{title}: {result.scenario.name}, {result.spec.n_cases} cases, worst over the hidden axis",
                     fontsize=10)
        fig.tight_layout()
        path = out_dir / f"sweep_{metric}.png"
        fig.savefig(path, dpi=100)
        paths.append(path)
    return paths
