"""PNG figures from SimResult objects (the only module importing matplotlib; Agg backend).

Uses matplotlib.figure.Figure directly (no pyplot global state), so it is safe in tests
and headless runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
from matplotlib.figure import Figure

from sim.closed_loop import SimResult
from sim.scenario import Event


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def mark_events(ax: Any, events: Sequence[Event], t_end_s: float, *, label: bool = True) -> None:
    """A dotted vertical line at each event inside the run, labelled with its index and kind
    (a push's span shaded)."""
    for i, ev in enumerate(events):
        if ev.t_s > t_end_s:
            continue
        ax.axvline(ev.t_s, color="tab:red", lw=0.8, ls=":", alpha=0.8)
        if ev.kind == "push":
            ax.axvspan(ev.t_s, min(ev.t_s + ev.duration_s, t_end_s), color="tab:red", alpha=0.08, lw=0)
        if label:
            ax.annotate(f"{i} {ev.kind}", (ev.t_s, 1.0), xycoords=("data", "axes fraction"), fontsize=7,
                        color="tab:red", rotation=90, ha="right", va="top")


def _mark_xy(ax: Any, r: SimResult) -> None:
    """The robot's position at each event inside the run (a red cross)."""
    for i, ev in enumerate(r.scenario.events):
        k = int(np.searchsorted(r.t_s, ev.t_s - 1e-12))
        if k < r.t_s.size:
            ax.plot(r.x_m[k], r.y_m[k], "x", color="tab:red", ms=7, zorder=5)
            ax.annotate(f"{i} {ev.kind}", (r.x_m[k], r.y_m[k]), fontsize=7, color="tab:red",
                        xytext=(4, 4), textcoords="offset points")


def plot_xy(results: Sequence[tuple[str, SimResult]], path: Path, *, title: str) -> Path:
    """XY paths of one or more runs, each with its reference (dashed), over the route (kind
    path / timed: its waypoints and the blended path, for the point route_point names)."""
    fig = Figure(figsize=(6.4, 6.0))
    ax = fig.add_subplot()
    route = next((r.scenario.trajectory.route for _, r in results if r.scenario.trajectory.route is not None), None)
    if route is not None:
        px, py = route.drawn_path()
        wx, wy = zip(*route.waypoints, strict=True)
        point = "axle P_o" if route.route_point == "axle" else "tracked point"
        ax.plot(px, py, "-", lw=5.0, color="0.85", zorder=0, label=f"route ({point})")
        ax.plot(wx, wy, "s", ms=4, color="0.45", zorder=1, label="waypoints" if route.path is not None else "rows")
    for label, r in results:
        (line,) = ax.plot(r.x_m, r.y_m, lw=1.4, label=f"{label}: robot")
        ax.plot(r.x_ref_m, r.y_ref_m, "--", lw=1.0, color=line.get_color(), alpha=0.7, label=f"{label}: reference")
        ax.plot(r.x_m[0], r.y_m[0], "o", color=line.get_color())
    if results:
        _mark_xy(ax, results[0][1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def plot_errors(results: Sequence[tuple[str, SimResult]], path: Path, *, title: str) -> Path:
    """Position error (log scale) and heading error vs time."""
    fig = Figure(figsize=(7.5, 5.5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for label, r in results:
        ax1.semilogy(r.t_s, r.position_error_m * 1e3 + 1e-6, lw=1.0, label=label)
        eth = (r.theta_ref_rad - r.theta_rad + 3.141592653589793) % 6.283185307179586 - 3.141592653589793
        ax2.plot(r.t_s, eth * 57.29577951308232, lw=1.0, label=label)
    ax1.axhline(10.0, color="k", lw=0.6, ls=":", label="1 cm (settling)")
    if results:
        r0 = results[0][1]
        mark_events(ax1, r0.scenario.events, float(r0.t_s[-1]))
        mark_events(ax2, r0.scenario.events, float(r0.t_s[-1]), label=False)
    ax1.set_ylabel("position error [mm]")
    ax2.set_ylabel("heading error [deg]")
    ax2.set_xlabel("t [s]")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    ax1.set_title(title)
    return _save(fig, path)


def plot_velocities(r: SimResult, path: Path) -> Path:
    """True and measured body velocities against the kinematic commands V_p."""
    fig = Figure(figsize=(7.5, 5.5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(r.t_s, r.v_meas_mps, lw=0.5, alpha=0.5, label="v measured (counts)")
    ax1.plot(r.t_s, r.v_mps, lw=1.0, label="v true")
    ax1.plot(r.t_s, r.v_cmd_mps, lw=1.0, ls="--", label="v_p command")
    ax2.plot(r.t_s, r.w_meas_radps, lw=0.5, alpha=0.5, label="w measured (counts)")
    ax2.plot(r.t_s, r.w_radps, lw=1.0, label="w true")
    ax2.plot(r.t_s, r.w_cmd_radps, lw=1.0, ls="--", label="w_p command")
    ax1.set_ylabel("v [m/s]")
    ax2.set_ylabel("w [rad/s]")
    ax2.set_xlabel("t [s]")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    for ax in (ax1, ax2):
        mark_events(ax, r.scenario.events, float(r.t_s[-1]), label=ax is ax1)
    ax1.set_title(f"{r.scenario.name} / {r.controller}: velocities vs commands")
    return _save(fig, path)


def plot_eso(r: SimResult, path: Path) -> Path:
    """ESO disturbance estimate x2hat vs the plant's true f0, both channels."""
    fig = Figure(figsize=(7.5, 5.5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(r.t_s, r.f0_true_v_mps2, lw=1.0, label="f0_1 true")
    ax1.plot(r.t_s, r.f0hat_v_mps2, lw=0.8, ls="--", label="x2hat_1 (ESO)")
    ax2.plot(r.t_s, r.f0_true_w_radps2, lw=1.0, label="f0_2 true")
    ax2.plot(r.t_s, r.f0hat_w_radps2, lw=0.8, ls="--", label="x2hat_2 (ESO)")
    ax1.set_ylabel("f0_1 [m/s^2]")
    ax2.set_ylabel("f0_2 [rad/s^2]")
    ax2.set_xlabel("t [s]")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    for ax in (ax1, ax2):
        mark_events(ax, r.scenario.events, float(r.t_s[-1]), label=ax is ax1)
    ax1.set_title(f"{r.scenario.name} / {r.controller}: disturbance estimate")
    return _save(fig, path)


def plot_voltages(r: SimResult, path: Path) -> Path:
    """Applied wheel voltages with the supply limit; the title carries the chatter figure
    mean |u[k] - u[k-1]| over the metrics window (sim.metrics)."""
    from sim.metrics import TRANSIENT_S, mean_abs_du_v

    fig = Figure(figsize=(7.5, 4.0))
    ax = fig.add_subplot()
    ax.plot(r.t_s, r.u_r_v, lw=0.8, label="u_r")
    ax.plot(r.t_s, r.u_l_v, lw=0.8, label="u_l")
    lim = r.scenario.drive.supply_v
    ax.axhline(lim, color="k", lw=0.6, ls=":")
    ax.axhline(-lim, color="k", lw=0.6, ls=":", label=f"+/- {lim:g} V supply")
    mark_events(ax, r.scenario.events, float(r.t_s[-1]))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("voltage [V]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    t0 = TRANSIENT_S if TRANSIENT_S <= r.t_s[-1] else float(r.t_s[0])
    du = mean_abs_du_v(r.u_r_v, r.u_l_v, r.t_s >= t0 - 1e-12)
    ax.set_title(f"{r.scenario.name} / {r.controller}: wheel voltages (mean |du| {du:.3f} V over t >= {t0:g} s)")
    return _save(fig, path)


def plot_result(r: SimResult, out_dir: Path) -> list[Path]:
    """The five standard figures of one run."""
    label = f"{r.scenario.name} / {r.controller}"
    return [
        plot_xy([(r.controller, r)], out_dir / "xy.png", title=f"{label}: XY"),
        plot_errors([(r.controller, r)], out_dir / "errors.png", title=f"{label}: tracking errors"),
        plot_velocities(r, out_dir / "velocities.png"),
        plot_eso(r, out_dir / "eso.png"),
        plot_voltages(r, out_dir / "voltages.png"),
    ]


def plot_rate_study(
    rows: Sequence[dict[str, float | None]], path: Path, *, cprs: Sequence[int]
) -> Path:
    """Tracking RMS and ESO estimate error vs inner rate, one curve per encoder CPR."""
    fig = Figure(figsize=(7.5, 6.0))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for cpr in cprs:
        sel = sorted(
            (r for r in rows if r["encoder_cpr"] == cpr and r.get("rms_position_error_m") is not None),
            key=lambda r: float(r["inner_hz"] or 0),
        )
        hz = [float(r["inner_hz"] or 0) for r in sel]
        ax1.loglog(hz, [float(r["rms_position_error_m"] or 0) * 1e3 for r in sel], "o-", label=f"{cpr} CPR")
        ax2.loglog(hz, [float(r["rms_f0_error_v_mps2"] or 0) for r in sel], "o-", label=f"{cpr} CPR")
    ax1.set_ylabel("position RMS, t >= 5 s [mm]")
    ax2.set_ylabel("ESO f0_1 error RMS [m/s^2]")
    ax2.set_xlabel("inner (ESO + SMC) rate [Hz]")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    ax1.set_title("Sampling study (eso-smc, outer 100 Hz; diverged runs omitted)")
    return _save(fig, path)


def plot_encoder_study(rows: Sequence[dict[str, object]], path: Path, *, inner_hz: int = 1000) -> Path:
    """Position RMS and mean |du| vs encoder CPR at one inner rate, per scenario (columns),
    one curve per (estimator, controller); diverged runs omitted."""
    scenarios = sorted({str(r["scenario"]) for r in rows})
    fig = Figure(figsize=(4.0 * max(1, len(scenarios)), 6.5))
    axes = fig.subplots(2, max(1, len(scenarios)), squeeze=False, sharex=True)
    combos = sorted({(str(r["variant"]), str(r["controller"])) for r in rows})
    for j, name in enumerate(scenarios):
        for est, ctl in combos:
            sel = sorted(
                (r for r in rows if r["scenario"] == name and r["variant"] == est and r["controller"] == ctl
                 and r["inner_hz"] == inner_hz and r.get("rms_position_error_m") is not None),
                key=lambda r: int(str(r["encoder_cpr"])),
            )
            if not sel:
                continue
            cpr = [int(str(r["encoder_cpr"])) for r in sel]
            style = "-" if est.startswith("pll") else "--"
            mark = "o" if ctl == "eso-smc" else "s"
            lab = f"{ctl}, {est}"
            axes[0][j].loglog(cpr, [float(str(r["rms_position_error_m"])) * 1e3 for r in sel], style + mark, label=lab)
            axes[1][j].loglog(cpr, [float(str(r["mean_abs_du_v"])) for r in sel], style + mark, label=lab)
        axes[0][j].set_title(f"{name}, inner {inner_hz} Hz")
        axes[1][j].set_xlabel("encoder counts per wheel revolution")
        axes[0][j].set_xscale("log", base=2)
    axes[0][0].set_ylabel("position RMS, t >= 5 s [mm]")
    axes[1][0].set_ylabel("mean |u[k] - u[k-1]| [V]")
    for row in axes:
        for ax in row:
            ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    return _save(fig, path)
