"""The reference: a reference robot with the robot's own kinematics S(q_r) (same d, alpha).

Error system (14) is exact only for such a reference (and alpha = 0); a bare unicycle
point would leave a steady error of about d. User routes (kind path, timed) come as
sim.route's table of polynomial phases, evaluated here like any other velocity profile. Its COM point is integrated with RK4
(plant_substeps per inner period) from the trajectory's start pose under (v_r(t), w_r(t))
and sampled once per inner tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim.controller_api import RefSample
from sim.rk4 import reference_substep, rotate
from sim.route import table_velocity
from sim.scenario import Scenario, TrajectorySpec

VelocityFn = Callable[[float], tuple[float, float]]


def velocity_profile(spec: TrajectorySpec) -> VelocityFn:
    """(v_r(t) [m/s], w_r(t) [rad/s]) of the trajectory kind."""
    if spec.kind == "circle":
        v, w = spec.v_mps, spec.w_radps
        return lambda t: (v, w)
    if spec.kind == "line":
        v = spec.v_mps
        return lambda t: (v, 0.0)
    if spec.kind == "figure8":
        # Gerono lemniscate px = A sin(Om t), py = (A/2) sin(2 Om t): speed and curvature.
        a, om = spec.amplitude_m, 2.0 * math.pi / spec.period_s

        def fig8(t: float) -> tuple[float, float]:
            dx = a * om * math.cos(om * t)
            dy = a * om * math.cos(2.0 * om * t)
            ddx = -a * om * om * math.sin(om * t)
            ddy = -2.0 * a * om * om * math.sin(2.0 * om * t)
            sp2 = dx * dx + dy * dy  # > 0: cos(Om t) and cos(2 Om t) never vanish together
            return math.sqrt(sp2), (dx * ddy - dy * ddx) / sp2

        return fig8
    if spec.route is not None:  # path, timed: sim.route's phase table
        return table_velocity(spec.route.table)
    raise ValueError(f"unknown trajectory kind {spec.kind!r}")  # validated at load


@dataclass(frozen=True, kw_only=True)
class Reference:
    """Reference samples at t_k = k T, k = 0 .. n_ticks (arrays of length n_ticks + 1)."""

    t_s: NDArray[np.float64]
    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    theta_rad: NDArray[np.float64]
    v_mps: NDArray[np.float64]
    w_radps: NDArray[np.float64]

    def sample(self, k: int) -> RefSample:
        return RefSample(
            x_m=float(self.x_m[k]), y_m=float(self.y_m[k]), theta_rad=float(self.theta_rad[k]),
            v_mps=float(self.v_mps[k]), w_radps=float(self.w_radps[k]),
        )

    def samples(self) -> list[RefSample]:
        xs, ys, ths = self.x_m.tolist(), self.y_m.tolist(), self.theta_rad.tolist()
        vs, ws = self.v_mps.tolist(), self.w_radps.tolist()
        return [
            RefSample(x_m=a, y_m=b, theta_rad=c, v_mps=d, w_radps=e)
            for a, b, c, d, e in zip(xs, ys, ths, vs, ws, strict=True)
        ]


def build_reference(scenario: Scenario, n_ticks: int) -> Reference:
    """Integrate the reference robot for n_ticks inner periods (RK4, plant_substeps each)."""
    spec = scenario.trajectory
    vel = velocity_profile(spec)
    d, al = scenario.load.d_m, scenario.load.alpha_rad
    dt = scenario.rates.inner_dt_s
    sub = scenario.rates.plant_substeps
    h = dt / sub
    dsa, dca = d * math.sin(al), d * math.cos(al)  # S(q)'s offset, expanded (sim.rk4.qdot)
    cos, sin = math.cos, math.sin

    # (x0, y0, theta0) is the reference robot's COM-point pose at t = 0
    x, y, th = spec.x0_m, spec.y0_m, spec.theta0_rad
    xs = [0.0] * (n_ticks + 1)
    ys = [0.0] * (n_ticks + 1)
    ths = [0.0] * (n_ticks + 1)
    vs = [0.0] * (n_ticks + 1)
    ws = [0.0] * (n_ticks + 1)
    for k in range(n_ticks + 1):
        t0 = k * dt
        xs[k], ys[k], ths[k] = x, y, th
        vs[k], ws[k] = vel(t0)
        if k == n_ticks:
            break
        for j in range(sub):
            t = t0 + j * h
            v1, w1 = vel(t)
            v2, w2 = vel(t + 0.5 * h)
            v4, w4 = vel(t + h)
            x, y, th = reference_substep(x, y, th, v1, w1, v2, w2, v4, w4, h, dsa, dca, cos, sin, rotate)
    return Reference(
        t_s=np.arange(n_ticks + 1, dtype=np.float64) * dt,
        x_m=np.asarray(xs), y_m=np.asarray(ys), theta_rad=np.asarray(ths),
        v_mps=np.asarray(vs), w_radps=np.asarray(ws),
    )
