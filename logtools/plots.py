"""PNG figures of a `LogInspection` (logtools.inspect): voltages, encoder counts, cycle times.

Takes the result object; matplotlib's Figure directly (Agg, no pyplot state).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np
from matplotlib.figure import Figure

from logtools.inspect import LogInspection
from protocol.codec import ENCODER_MODULUS


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _unwrap_counts(c: np.ndarray) -> np.ndarray:
    """uint24 counts as one continuous signal (wrap-safe differences, summed)."""
    if c.size == 0:
        return c
    d: np.ndarray = np.diff(c.astype(np.int64))
    d = np.mod(d + ENCODER_MODULUS // 2, ENCODER_MODULUS) - ENCODER_MODULUS // 2
    return np.concatenate(([0], np.cumsum(d))).astype(float)


def plot_voltages(r: LogInspection, path: Path) -> Path | None:
    s = r.series.get("WheelVoltageCmd")
    if s is None:
        return None
    fig = Figure(figsize=(8.0, 3.6))
    ax = fig.add_subplot()
    for sig in ("u_r", "u_l"):
        if sig in s:
            ax.plot(s["t_s"], s[sig], lw=0.9, label=sig)
    ax.set_xlabel("t [s] (from the first frame)")
    ax.set_ylabel("commanded voltage [V]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("WheelVoltageCmd (accepted frames)")
    return _save(fig, path)


def plot_counts(r: LogInspection, path: Path) -> Path | None:
    s = r.series.get("EncoderFeedback")
    if s is None:
        return None
    fig = Figure(figsize=(8.0, 3.6))
    ax = fig.add_subplot()
    for sig in ("enc_r", "enc_l"):
        if sig in s:
            ax.plot(s["t_s"], _unwrap_counts(s[sig]), lw=0.9, label=f"{sig} (unwrapped, from the first frame)")
    ax.set_xlabel("t [s] (from the first frame)")
    ax.set_ylabel("counts")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("EncoderFeedback (accepted frames)")
    return _save(fig, path)


def plot_cycle_times(r: LogInspection, path: Path) -> Path | None:
    names = [n for n, iv in r.cycle_times_s.items() if iv.size >= 10]  # cyclic messages only
    if not names:
        return None
    fig = Figure(figsize=(8.0, 2.4 * len(names)))
    for i, name in enumerate(names, start=1):
        ax = fig.add_subplot(len(names), 1, i)
        us = r.cycle_times_s[name] * 1e6
        ax.hist(us, bins=100, log=True)
        ax.set_ylabel("frames")
        ax.set_title(f"{name}: cycle time [us] (median {np.median(us):.0f})", fontsize=9)
        ax.grid(True, alpha=0.3)
    ax.set_xlabel("interval between frames [us]")
    return _save(fig, path)


def plot_all(r: LogInspection, out_dir: Path) -> list[Path]:
    out = [plot_voltages(r, out_dir / "voltages.png"), plot_counts(r, out_dir / "counts.png"),
           plot_cycle_times(r, out_dir / "cycle_times.png")]
    return [p for p in out if p is not None]
