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

Events (scenario [[events]], sim.events; none: the arithmetic above is untouched): from each
segment's first substep the dynamics take its load, rolling friction, traction and slope
normal loads (_set_dynamics), and the body accelerations gain the push's and the slope's
F_v / m, M_w / J (sim.events.external_accel, heading held over the substep). The tracked
point stays the scenario's (d, alpha) point after a load event too.

Limits (both off by default; off, the arithmetic above is untouched):
- `drive.current_limit_a` I_max: each motor's torque M1 u - M2 omega (= eta N Kt i with
  the datasheet's i = (u - Ke N omega) / Ra) is clamped to +/- eta N Kt I_max before the
  rolling friction is taken off.
- `robot.traction_mu` mu_t: a rolling wheel transmits its torque net of friction, tq, to
  the ground as the force tq / r (the wheels' spin inertia is not in eq. (3)). When |tq|
  exceeds r mu_t N (N: that wheel's static normal load, sim.params.wheel_normal_loads_n)
  at the start of a substep, the wheel slips: its speed becomes a state, I_w om' = tq -
  r F with F = mu_t N in the direction tq pushed (I_w = mw r^2 / 2,
  sim.params.wheel_spin_inertia_kgm2), the body gets F instead of tq / r, and the wheel
  angle (the encoder) integrates the wheel's own speed. The mode and F's direction hold
  over a substep; when the slip speed r om - (v +/- b w) has crossed zero at a substep's
  end, the wheel rolls again at the ground's speed (the overshoot of one substep is
  dropped) and the next substep's start decides again. Only longitudinal slip: the body
  keeps S(q)'s no-side-slip constraint.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

from sim.encoder import counts_from_angle
from sim.events import SEGMENT_TOL_S, external_accel, segments
from sim.params import (
    motor_torque_limit_nm,
    nominal_b0,
    wheel_normal_loads_n,
    wheel_spin_inertia_kgm2,
)
from sim.rk4 import plant_substep, plant_substep_wheels, rotate
from sim.scenario import Scenario


def _pick(c: bool, a: float, b: float) -> float:
    return a if c else b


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
        ilim = scenario.drive.current_limit_a
        # the wheel torque at the drive's current limit (the loader requires [motor] with it)
        self.tq_max: float | None = None
        if ilim is not None and scenario.motor is not None:
            self.tq_max = motor_torque_limit_nm(scenario.motor, ilim)
        # events (sim.events): the segments, and whether any sets a traction coefficient
        self.segments = segments(scenario.events)
        self.events = bool(scenario.events)
        self.traction_mu = rb.traction_mu
        self.inv_iw = 1.0 / wheel_spin_inertia_kgm2(rb)
        self.limits = (self.tq_max is not None or self.traction_mu is not None
                       or any(sg.traction_mu is not None for sg in self.segments))
        self.reset()

    # --- parameters that the load changes -------------------------------------------

    def _set_dynamics(self, *, loaded: bool) -> None:
        rb = self.scenario.true_robot
        ld = self.scenario.load
        sg = self.seg
        ml = ld.ml_kg if loaded else 0.0
        d = ld.d_m if loaded else 0.0
        a = ld.alpha_rad if loaded else 0.0
        i2 = rb.I2_kgm2 if loaded else 0.0
        if sg.load is not None:  # a load event: its load (I2 with a load on, none without)
            ml, d, a = sg.load
            i2 = rb.I2_kgm2 if ml > 0.0 else 0.0
        mu = rb.mu if sg.mu is None else sg.mu
        tmu = self.traction_mu if sg.traction_mu is None else sg.traction_mu
        g = rb.g_mps2 * math.cos(sg.slope_rad)  # the normal loads on a slope (cos 0 = 1: g itself)
        self.m = rb.m1_kg + ml + 2.0 * rb.mw_kg
        self.J = 2.0 * rb.mw_kg * rb.b_m**2 + (rb.m1_kg + ml) * d * d + rb.I1_kgm2 + i2
        self.dsa = d * math.sin(a)
        self.inv_rm = 1.0 / (self.r * self.m)
        self.inv_rJ = 1.0 / (self.r * self.J)
        # the paper's rolling friction per wheel [N]
        base = mu * (rb.m1_kg + ml) * g * (rb.l_m - d * math.cos(a)) / (2.0 * rb.b_m * rb.l_m)
        self.f_r = base * (rb.b_m - d * math.sin(a)) + mu * rb.mw_kg * g
        self.f_l = base * (rb.b_m + d * math.sin(a)) + mu * rb.mw_kg * g
        # r mu_t N per wheel: the largest wheel torque the ground takes without slipping
        self.rmun_r = self.rmun_l = math.inf
        if tmu is not None:
            n_r, n_l = wheel_normal_loads_n(rb, ml, d, a, g)
            self.rmun_r = self.r * tmu * n_r
            self.rmun_l = self.r * tmu * n_l
        self.loaded = loaded
        # the external force's terms (sim.events.external_accel)
        self.mb = rb.m1_kg + ml
        self.dca = d * math.cos(a)
        self.f_long, self.f_lat = sg.push_body_n
        self.g_slope = rb.g_mps2 * math.sin(sg.slope_rad)

    def _next_segments(self, t: float) -> None:
        """Apply every segment whose time has come (sim.events), then the dynamics it sets."""
        segs = self.segments
        while self.seg_i + 1 < len(segs) and t >= segs[self.seg_i + 1].t_s - SEGMENT_TOL_S:
            self.seg_i += 1
        self.seg = segs[self.seg_i]
        self._set_dynamics(loaded=self.loaded)
        nxt = self.seg_i + 1
        self.next_seg_s = segs[nxt].t_s - SEGMENT_TOL_S if nxt < len(segs) else math.inf

    def _external(self, th: float) -> None:
        """The push's and the slope's accelerations at heading th (held over a substep)."""
        sg = self.seg
        c, s = 1.0, 0.0
        if sg.slope_rad != 0.0:
            c, s = math.cos(sg.slope_dir_rad - th), math.sin(sg.slope_dir_rad - th)
        self.av, self.aw = external_accel(self.f_long, self.f_lat, self.g_slope, c, s, self.m, self.mb, self.dsa,
                                          self.dca, self.J)

    def _accel_ev(self, t: float, v: float, w: float, u_r: float, u_l: float) -> tuple[float, float]:
        vdot, wdot = self._accel(t, v, w, u_r, u_l)
        return vdot + self.av, wdot + self.aw

    def _accel_wheels_ev(self, t: float, v: float, w: float, om_r: float, om_l: float, u_r: float,
                         u_l: float) -> tuple[float, float, float, float]:
        vdot, wdot, ar, al = self._accel_wheels(t, v, w, om_r, om_l, u_r, u_l)
        return vdot + self.av, wdot + self.aw, ar, al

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
        # limits: slipping wheels, their speeds and force directions, and time limited [s]
        self.slip_r = self.slip_l = False
        self.om_r = self.om_l = 0.0
        self.sdir_r = self.sdir_l = 0.0
        self.time_current_limited_r_s = self.time_current_limited_l_s = 0.0
        self.time_slipping_r_s = self.time_slipping_l_s = 0.0
        self.load_step_s = self.scenario.load_step_s
        self.seg_i = 0
        self.seg = self.segments[0]
        self.next_seg_s = self.segments[1].t_s - SEGMENT_TOL_S if self.events else math.inf
        self.av = self.aw = 0.0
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

    def _torques(self, t: float, om_r: float, om_l: float, u_r: float, u_l: float) -> tuple[float, float]:
        """Each wheel's torque net of rolling friction and disturbance at wheel speeds (om_r,
        om_l), the motor's clamped at the current limit: _accel's expressions, in its order."""
        r = self.r
        tm_r = self.M1 * u_r - self.M2 * om_r
        tm_l = self.M1 * u_l - self.M2 * om_l
        lim = self.tq_max
        if lim is not None:
            tm_r = min(max(tm_r, -lim), lim)
            tm_l = min(max(tm_l, -lim), lim)
        tq_r = tm_r - r * self.f_r * math.tanh(om_r * self.inv_eps)
        tq_l = tm_l - r * self.f_l * math.tanh(om_l * self.inv_eps)
        if t >= self.dist_t0:
            tau = self.dist_om * (t - self.dist_t0)
            tq_r -= self.dist_amp * math.sin(tau)
            tq_l -= self.dist_amp * math.sin(2.0 * tau)
        return tq_r, tq_l

    def _accel_wheels(self, t: float, v: float, w: float, om_r: float, om_l: float, u_r: float,
                      u_l: float) -> tuple[float, float, float, float]:
        """(vdot, wdot, om_r dot, om_l dot) with the limits: a rolling wheel's speed from (v, w)
        and its torque to the ground, a slipping wheel's own speed and mu_t N to the ground."""
        if not self.slip_r:
            om_r = (v + self.b * w) * self.inv_r
        if not self.slip_l:
            om_l = (v - self.b * w) * self.inv_r
        tq_r, tq_l = self._torques(t, om_r, om_l, u_r, u_l)
        ar = al = 0.0
        if self.slip_r:
            g_r = self.rmun_r * self.sdir_r
            ar = (tq_r - g_r) * self.inv_iw
            tq_r = g_r
        if self.slip_l:
            g_l = self.rmun_l * self.sdir_l
            al = (tq_l - g_l) * self.inv_iw
            tq_l = g_l
        vdot = (tq_r + tq_l) * self.inv_rm
        wdot = ((self.b - self.dsa) * tq_r + (-self.b - self.dsa) * tq_l) * self.inv_rJ
        return vdot, wdot, ar, al

    def _enter_modes(self, t: float, u_r: float, u_l: float, h: float) -> None:
        """At a substep's start: a rolling wheel whose torque exceeds r mu_t N starts to slip
        (at the ground's speed, F in the direction of its torque); time limited += h."""
        v, w = self.v, self.w
        roll_r = (v + self.b * w) * self.inv_r
        roll_l = (v - self.b * w) * self.inv_r
        om_r = self.om_r if self.slip_r else roll_r
        om_l = self.om_l if self.slip_l else roll_l
        tq_r, tq_l = self._torques(t, om_r, om_l, u_r, u_l)
        if not self.slip_r and abs(tq_r) > self.rmun_r:
            self.slip_r, self.om_r, self.sdir_r = True, roll_r, math.copysign(1.0, tq_r)
        if not self.slip_l and abs(tq_l) > self.rmun_l:
            self.slip_l, self.om_l, self.sdir_l = True, roll_l, math.copysign(1.0, tq_l)
        lim = self.tq_max
        if lim is not None:
            if abs(self.M1 * u_r - self.M2 * om_r) > lim:
                self.time_current_limited_r_s += h
            if abs(self.M1 * u_l - self.M2 * om_l) > lim:
                self.time_current_limited_l_s += h
        if self.slip_r:
            self.time_slipping_r_s += h
        if self.slip_l:
            self.time_slipping_l_s += h

    def _leave_modes(self) -> None:
        """At a substep's end: a slipping wheel whose slip speed crossed zero rolls again."""
        if self.slip_r and (self.r * self.om_r - (self.v + self.b * self.w)) * self.sdir_r <= 0.0:
            self.slip_r = False
        if self.slip_l and (self.r * self.om_l - (self.v - self.b * self.w)) * self.sdir_l <= 0.0:
            self.slip_l = False

    def _advance_limited(self, u_r_v: float, u_l_v: float, n: int, h: float) -> None:
        """advance() with the current limit and/or traction (sim.rk4.plant_substep_wheels)."""
        b, ir, dsg, dcg = self.b, self.inv_r, self.dsa_geo, self.dca_geo
        cos, sin, rot, step = math.cos, math.sin, rotate, plant_substep_wheels
        acc = self._accel_wheels_ev if self.events else self._accel_wheels
        t = self.t_s
        for _ in range(n):
            if not self.loaded and self.load_step_s is not None and t >= self.load_step_s - 1e-9:
                self._set_dynamics(loaded=True)
            if self.events:
                if t >= self.next_seg_s:
                    self._next_segments(t)
                self._external(self.th)
            self._enter_modes(t, u_r_v, u_l_v, h)
            (self.x, self.y, self.th, self.v, self.w, self.phi_r, self.phi_l, self.om_r, self.om_l) = step(
                self.x, self.y, self.th, self.v, self.w, self.phi_r, self.phi_l, self.om_r, self.om_l, t, h, acc,
                u_r_v, u_l_v, b, ir, dsg, dcg, self.slip_r, self.slip_l, cos, sin, rot, _pick)
            self._leave_modes()
            self.n_steps += 1
            t += h
        self.t_s = t
        if self.delay_ticks:
            self._hist.append((t, self._counts_now()))

    def advance(self, u_r_v: float, u_l_v: float, duration_s: float) -> None:
        """Hold (u_r, u_l) [V] for duration_s, RK4 in steps of at most inner_dt/plant_substeps."""
        n = max(1, math.ceil(duration_s / self.h_default - 1e-9))
        h = duration_s / n
        self.u_r = u_r_v
        self.u_l = u_l_v
        if self.limits:
            self._advance_limited(u_r_v, u_l_v, n, h)
            return
        if self.events:
            self._advance_events(u_r_v, u_l_v, n, h)
            return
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

    def _advance_events(self, u_r_v: float, u_l_v: float, n: int, h: float) -> None:
        """advance() with events (no limits): advance()'s loop with the segments and the
        external force added (a scenario without events never comes here)."""
        b, ir, dsg, dcg = self.b, self.inv_r, self.dsa_geo, self.dca_geo
        acc = self._accel_ev
        cos, sin, rot, step = math.cos, math.sin, rotate, plant_substep
        x, y, th, v, w, pr, pl = self.x, self.y, self.th, self.v, self.w, self.phi_r, self.phi_l
        t = self.t_s
        for _ in range(n):
            if not self.loaded and self.load_step_s is not None and t >= self.load_step_s - 1e-9:
                self._set_dynamics(loaded=True)
            if t >= self.next_seg_s:
                self._next_segments(t)
            self._external(th)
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
        if self.events and self.t_s >= self.next_seg_s:
            self._next_segments(self.t_s)
        if self.events:
            self._external(self.th)
        if self.limits:
            acc_w = self._accel_wheels_ev if self.events else self._accel_wheels
            vdot, wdot, _, _ = acc_w(self.t_s, self.v, self.w, self.om_r, self.om_l, self.u_r, self.u_l)
        else:
            acc = self._accel_ev if self.events else self._accel
            vdot, wdot = acc(self.t_s, self.v, self.w, self.u_r, self.u_l)
        return vdot - self.b01 * (self.u_r + self.u_l), wdot - self.b02 * (self.u_r - self.u_l)
