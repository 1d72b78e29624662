"""The outer loop alone: what the load sweep's window would measure with a perfect inner loop.

The tracked point's kinematics (S(q) with the scenario's d, alpha), the scenario's reference
(sim.reference) and the kinematic law (15) at the outer rate (sim.kinematic), with the
robot's (v, w) set by a model of the inner loop instead of the plant and a velocity
controller: "ideal" (V = V_p at every instant) or a first-order lag of `lag_s` on V_p. No
motor, no encoder, no load dynamics: only the shared outer loop's convergence from the
scenario's start, which is what the sweep's window (t >= 5 s of paper-a, 0.2 m and 15 deg
off at the start) holds (docs/RESULTS.md "What the sweep's window measures").

Integration: 8 midpoint substeps per inner period, the heading at the substep's middle; the
law's (v_p, w_p) held over each outer period, as the controllers hold theirs.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from sim.kinematic import kinematic_law, tracking_errors
from sim.params import LoadOffset
from sim.reference import build_reference
from sim.scenario import Scenario

SUBSTEPS = 8
WINDOW_START_S = 5.0  # sim.metrics' window for the position RMS


def position_error(sc: Scenario, *, lag_s: float = 0.0, duration_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(t [s], |p - p_r| [m]) at every inner tick with V = V_p (lag_s 0) or V_p through a
    first-order lag of lag_s seconds."""
    if not (math.isfinite(lag_s) and lag_s >= 0.0):
        raise ValueError(f"lag_s = {lag_s!r}: a time constant >= 0 s")
    dur = sc.duration_s if duration_s is None else duration_s
    dt = sc.rates.inner_dt_s
    n = round(dur / dt)
    n_outer = sc.rates.inner_per_outer
    ref = build_reference(sc, n)
    d, al = sc.load.d_m, sc.load.alpha_rad
    dsa, dca = d * math.sin(al), d * math.cos(al)
    ini = sc.initial
    x, y, th = ini.x_m, ini.y_m, ini.theta_rad
    v, w = ini.v_mps, ini.w_radps
    vp = wp = 0.0
    h = dt / SUBSTEPS
    k_lag = 0.0 if lag_s == 0.0 else h / lag_s
    err = np.empty(n)
    gains = sc.gains.kinematic
    for k in range(n):
        err[k] = math.hypot(x - ref.x_m[k], y - ref.y_m[k])
        if k % n_outer == 0:
            e = tracking_errors((x, y, th), (ref.x_m[k], ref.y_m[k], ref.theta_rad[k]), d)
            vp, wp = kinematic_law(e, ref.v_mps[k], ref.w_radps[k], gains)
        for _ in range(SUBSTEPS):
            if k_lag == 0.0:
                v, w = vp, wp
            else:
                v += k_lag * (vp - v)
                w += k_lag * (wp - w)
            thm = th + 0.5 * h * w
            c, s = math.cos(thm), math.sin(thm)
            x += h * ((v - w * dsa) * c - w * dca * s)
            y += h * ((v - w * dsa) * s + w * dca * c)
            th += h * w
    return np.arange(n) * dt, err


def window_rms_m(sc: Scenario, *, lag_s: float = 0.0, duration_s: float | None = None) -> float:
    """Position RMS over t >= 5 s, as sim.metrics computes the sweep's figure."""
    t, e = position_error(sc, lag_s=lag_s, duration_s=duration_s)
    m = t >= WINDOW_START_S - 1e-12
    return float(np.sqrt(np.mean(e[m] ** 2)))


def sweep_rms_m(base: Scenario, d_m: np.ndarray, alpha_rad: np.ndarray, *, lag_s: float = 0.0,
                duration_s: float | None = None) -> np.ndarray:
    """window_rms_m for each load case (d, alpha; the mass moves nothing here)."""
    out = np.empty(len(d_m))
    for i, (d, a) in enumerate(zip(d_m, alpha_rad, strict=True)):
        sc = replace(base, load=LoadOffset(d_m=float(d), alpha_rad=float(a), ml_kg=base.load.ml_kg))
        out[i] = window_rms_m(sc, lag_s=lag_s, duration_s=duration_s)
    return out
