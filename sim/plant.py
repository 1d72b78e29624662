"""The plant's truth: eq. (3) projected with S(q), motor eq. (2), rolling friction (docs/ALGORITHM.md).

State (x, y, theta, v, w, phi_r, phi_l): the tracked point q (the paper's COM point,
offset d at angle alpha from the axle midpoint P_o), the body velocities V = (v, w) of
(1) and the wheel angles. With S^T M S = diag(m, J), S^T B = (1/r)[[1, 1],
[b - d sin a, -b - d sin a]], tau = M1 u - M2 omega_wheel and the paper's friction split
(f_r, f_l) opposing each wheel's motion (sign smoothed by tanh):

    m vdot = (1/r) [(tau_r - r F_r) + (tau_l - r F_l)]
    J wdot = (1/r) [(b - d sin a)(tau_r - r F_r) + (-b - d sin a)(tau_l - r F_l)]

with m = m1 + ml + 2 mw and J = 2 mw b^2 + (m1 + ml) d^2 + I1 + I2. The paper's eq. (4)
(M_c, M_l, C-bar, cos alpha factors) does not follow from (3); it is only the
controllers' nominal model (sim.params.nominal_b0). Integrated with RK4 in pure-Python
floats (plant_substeps steps per inner period, sim.rk4) under zero-order-hold voltages.

Load step: before `scenario.load_step_s` the robot runs unloaded (ml = 0, d = 0 in
the dynamics, I2 = 0: its COM is at P_o); at the first RK4 substep at or after that time
the load's mass, inertia and offset switch in. The pose, V and the wheel angles are
continuous (the load is lowered on at the robot's velocity; the impulse is ignored). The
*tracked point* is always the scenario's (d, alpha) point, loaded or not, so the
reference, the controller's kinematic transform and the position error keep one meaning.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

from sim.encoder import counts_from_angle
from sim.params import nominal_b0
from sim.rk4 import plant_substep, rotate
from sim.scenario import Scenario


class PlantState(NamedTuple):
    x_m: float  # tracked point (COM when loaded)
    y_m: float
    theta_rad: float
    v_mps: float  # body linear velocity (of P_o, as in (1))
    w_radps: float
    phi_r_rad: float  # wheel angles
    phi_l_rad: float


class Plant:
    """Step-by-step plant: `advance(u_r, u_l, duration)` holds the voltages over the interval."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        rb = scenario.true_robot
        self.r = rb.r_m
        self.b = rb.b_m
        self.M1 = rb.M1_nm_per_v
        self.M2 = rb.M2_nms_per_rad
        self.d_geo = scenario.load.d_m  # the tracked point's offset (kinematics S(q))
        self.a_geo = scenario.load.alpha_rad
        self.dsa_geo = self.d_geo * math.sin(self.a_geo)  # S(q)'s offset, expanded
        self.dca_geo = self.d_geo * math.cos(self.a_geo)
        self.fric_eps = scenario.drive.friction_smoothing_radps
        # reciprocals: the RK4 stages multiply (a division costs ~4x a multiply, 26 per substep)
        self.inv_r = 1.0 / self.r
        self.inv_eps = 1.0 / self.fric_eps
        self.cpr = scenario.drive.encoder_cpr
        self.h_default = scenario.rates.inner_dt_s / scenario.rates.plant_substeps
        self.b01, self.b02 = nominal_b0(scenario.robot)  # f0 of the controllers' nominal model
        self.delay_ticks = scenario.drive.feedback_delay_ticks
        self.delay_s = self.delay_ticks * scenario.rates.inner_dt_s
        self._hist_tol_s = 1e-6 * scenario.rates.inner_dt_s
        self._hist: deque[tuple[float, tuple[int, int]]] = deque()
        dist = scenario.disturbance
        self.dist_amp = dist.amplitude_nm if dist is not None else 0.0
        self.dist_om = 2.0 * math.pi * dist.frequency_hz if dist is not None else 0.0
        self.dist_t0 = dist.start_s if dist is not None else math.inf
        self.reset()

    # --- parameters that the load changes -------------------------------------------

    def _set_dynamics(self, *, loaded: bool) -> None:
        rb = self.scenario.true_robot
        ld = self.scenario.load
        ml = ld.ml_kg if loaded else 0.0
        d = ld.d_m if loaded else 0.0
        a = ld.alpha_rad if loaded else 0.0
        i2 = rb.I2_kgm2 if loaded else 0.0
        self.m = rb.m1_kg + ml + 2.0 * rb.mw_kg
        self.J = 2.0 * rb.mw_kg * rb.b_m**2 + (rb.m1_kg + ml) * d * d + rb.I1_kgm2 + i2
        self.dsa = d * math.sin(a)
        self.inv_rm = 1.0 / (self.r * self.m)
        self.inv_rJ = 1.0 / (self.r * self.J)
        # the paper's rolling friction per wheel [N]
        base = rb.mu * (rb.m1_kg + ml) * rb.g_mps2 * (rb.l_m - d * math.cos(a)) / (2.0 * rb.b_m * rb.l_m)
        self.f_r = base * (rb.b_m - d * math.sin(a)) + rb.mu * rb.mw_kg * rb.g_mps2
        self.f_l = base * (rb.b_m + d * math.sin(a)) + rb.mu * rb.mw_kg * rb.g_mps2
        self.loaded = loaded

    def reset(self) -> None:
        ini = self.scenario.initial
        self.x = ini.x_m
        self.y = ini.y_m
        self.th = ini.theta_rad
        self.v = ini.v_mps
        self.w = ini.w_radps
        self.phi_r = 0.0
        self.phi_l = 0.0
        self.t_s = 0.0
        self.n_steps = 0
        self.u_r = 0.0
        self.u_l = 0.0
        self.load_step_s = self.scenario.load_step_s
        self._set_dynamics(loaded=self.load_step_s is None)
        self._hist.clear()
        self._hist.append((0.0, self._counts_now()))

    # --- dynamics --------------------------------------------------------------------

    def _accel(self, t: float, v: float, w: float, u_r: float, u_l: float) -> tuple[float, float]:
        """(vdot, wdot) at time t for body velocities (v, w) and wheel voltages (u_r, u_l)."""
        r = self.r
        om_r = (v + self.b * w) * self.inv_r
        om_l = (v - self.b * w) * self.inv_r
        tq_r = self.M1 * u_r - self.M2 * om_r - r * self.f_r * math.tanh(om_r * self.inv_eps)
        tq_l = self.M1 * u_l - self.M2 * om_l - r * self.f_l * math.tanh(om_l * self.inv_eps)
        if t >= self.dist_t0:
            tau = self.dist_om * (t - self.dist_t0)
            tq_r -= self.dist_amp * math.sin(tau)
            tq_l -= self.dist_amp * math.sin(2.0 * tau)
        vdot = (tq_r + tq_l) * self.inv_rm
        wdot = ((self.b - self.dsa) * tq_r + (-self.b - self.dsa) * tq_l) * self.inv_rJ
        return vdot, wdot

    def advance(self, u_r_v: float, u_l_v: float, duration_s: float) -> None:
        """Hold (u_r, u_l) [V] for duration_s, RK4 in steps of at most inner_dt/plant_substeps."""
        n = max(1, math.ceil(duration_s / self.h_default - 1e-9))
        h = duration_s / n
        self.u_r = u_r_v
        self.u_l = u_l_v
        b, ir, dsg, dcg = self.b, self.inv_r, self.dsa_geo, self.dca_geo
        acc = self._accel
        cos, sin, rot, step = math.cos, math.sin, rotate, plant_substep
        x, y, th, v, w, pr, pl = self.x, self.y, self.th, self.v, self.w, self.phi_r, self.phi_l
        t = self.t_s
        for _ in range(n):
            if not self.loaded and self.load_step_s is not None and t >= self.load_step_s - 1e-9:
                self._set_dynamics(loaded=True)
            x, y, th, v, w, pr, pl = step(x, y, th, v, w, pr, pl, t, h, acc, u_r_v, u_l_v, b, ir, dsg, dcg, cos, sin, rot)
            self.n_steps += 1
            t += h
        self.x, self.y, self.th, self.v, self.w, self.phi_r, self.phi_l = x, y, th, v, w, pr, pl
        self.t_s = t
        if self.delay_ticks:
            self._hist.append((t, self._counts_now()))

    # --- outputs -----------------------------------------------------------------------

    def _counts_now(self) -> tuple[int, int]:
        return counts_from_angle(self.phi_r, self.cpr), counts_from_angle(self.phi_l, self.cpr)

    def encoder_counts(self) -> tuple[int, int]:
        """(right, left) uint24 counts: floor(phi * CPR / 2 pi) wrapped, as sampled
        drive.feedback_delay_ticks inner periods ago (the counts at t = 0 before that)."""
        if not self.delay_ticks:
            return self._counts_now()
        target = self.t_s - self.delay_s + self._hist_tol_s
        hist = self._hist
        while len(hist) > 1 and hist[1][0] <= target:
            hist.popleft()
        return hist[0][1]

    @property
    def state(self) -> PlantState:
        return PlantState(self.x, self.y, self.th, self.v, self.w, self.phi_r, self.phi_l)

    def f0_true(self) -> tuple[float, float]:
        """The true lumped disturbance of the nominal model (5): Vdot - b0 (u1, u2), now,
        with the voltages last applied."""
        if not self.loaded and self.load_step_s is not None and self.t_s >= self.load_step_s - 1e-9:
            self._set_dynamics(loaded=True)
        vdot, wdot = self._accel(self.t_s, self.v, self.w, self.u_r, self.u_l)
        return vdot - self.b01 * (self.u_r + self.u_l), wdot - self.b02 * (self.u_r - self.u_l)
