"""What a scenario's robot can do against what its trajectory demands, before simulating it.

Pure functions of a Scenario (no closed loop): the controllers' nominal b0, the top wheel
speed and acceleration at the supply, the reference's wheel speeds and the voltage the
loaded plant needs to follow the reference exactly (inverse dynamics of sim.plant's
equations), a feasibility verdict, and the inner rate the encoder calls for. Also the
run-time warnings (time at the voltage limit) that `ddmr sim` and `ddmr hil run` print.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from sim.params import nominal_b0, wheel_normal_loads_n
from sim.reference import velocity_profile
from sim.route import route_figures
from sim.scenario import Scenario

# Candidate inner rates: those of `ddmr study rates` (studies.study.INNER_RATES_HZ) above the
# 100 Hz where the forward-Euler ESO with Table 1's beta1 diverges.
CANDIDATE_INNER_HZ: tuple[int, ...] = (200, 500, 1000, 2000)
# Velocity from one-tick count differences moves in steps of r 2 pi f / CPR at the rim.
# `ddmr study rates` on paper-a with [estimator] kind = "count-difference": steps <= 23 mm/s
# tracked within 0.32 mm, steps >= 37 mm/s were 1.2 mm and worse. 30 mm/s splits the two.
MAX_COUNT_STEP_MPS = 0.030
# Forward-Euler ESO: beta1 T must stay well below 2 (its stability limit); 1.5 ran at 200 Hz.
MAX_BETA1_T = 1.5
# A feasible trajectory still needs headroom for the controller to correct errors.
HEADROOM_FRACTION = 0.8
# Warn when the voltage limit is hit for more than this share of the metrics window.
SATURATION_WARN_FRACTION = 0.01


@dataclass(frozen=True, kw_only=True)
class Feasibility:
    scenario: str
    b0: tuple[float, float]  # (b01 [(m/s^2)/V], b02 [(rad/s^2)/V])
    supply_v: float
    top_wheel_speed_radps: float  # no-load steady state at the supply
    top_speed_mps: float  # that wheel speed at the rim
    top_accel_mps2: float  # stall torque at the supply on the loaded mass
    demanded_wheel_speed_radps: float  # max over the run of |v_r +/- b w_r| / r
    demanded_accel_mps2: float  # max |dv_r/dt|
    demanded_voltage_v: float  # max |u| of the exact inverse dynamics
    # max motor current of the inverse dynamics, |M1 u - M2 om| / (eta N Kt) [A]; None without [motor]
    demanded_current_a: float | None
    demanded_traction_mu: float  # max over the run and both wheels of |ground force| / normal load
    count_step_mps: float  # rim speed of one count per inner period at the scenario's rate
    recommended_inner_hz: int
    feasible: bool
    warnings: tuple[str, ...]
    # kind path / timed: sim.route.route_figures (length, duration, peak speed, acceleration,
    # curvature, yaw rate); None for the other kinds
    route: dict[str, object] | None = None

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["warnings"] = list(self.warnings)
        d["b0"] = list(self.b0)
        return d


def count_step_mps(sc: Scenario, inner_hz: int) -> float:
    """The rim speed one encoder count per inner period stands for [m/s]."""
    return sc.robot.r_m * 2.0 * math.pi * inner_hz / sc.drive.encoder_cpr


def recommended_inner_hz(sc: Scenario) -> int:
    """The scenario's own inner rate if its count step is at most MAX_COUNT_STEP_MPS and its
    beta1 T at most MAX_BETA1_T; else the highest candidate rate (a multiple of the outer
    rate) that meets both; the lowest candidate meeting the ESO bound if none meets the
    count step (the encoder is then too coarse for every candidate).

    On sim/scenarios/examples/box-12v.toml (8192 counts/rev, r = 0.08 m) this picks 200 Hz, as `ddmr study rates
    --scenario sim/scenarios/examples/box-12v.toml --cpr 8192` does (0.74 mm at 200 Hz, 0.91 at 500, 2.34 at 1000)."""

    def ok_eso(f: int) -> bool:
        return sc.gains.eso.beta1_per_s / f <= MAX_BETA1_T

    own = sc.rates.inner_hz
    if ok_eso(own) and count_step_mps(sc, own) <= MAX_COUNT_STEP_MPS:
        return own
    outer = sc.rates.outer_hz
    eso = [f for f in CANDIDATE_INNER_HZ if f % outer == 0 and ok_eso(f)]
    if not eso:
        return own
    good = [f for f in eso if count_step_mps(sc, f) <= MAX_COUNT_STEP_MPS]
    return max(good) if good else min(eso)


@dataclass(frozen=True, kw_only=True)
class Demand:
    """What following the reference exactly takes, per wheel, sampled at t_s (arrays)."""

    t_s: np.ndarray
    u_r_v: np.ndarray  # wheel voltages
    u_l_v: np.ndarray
    motor_r_nm: np.ndarray  # motor torque at the wheel, M1 u - M2 om (before rolling friction)
    motor_l_nm: np.ndarray
    force_r_n: np.ndarray  # ground force on the robot, torque net of friction / r
    force_l_n: np.ndarray


def demanded_voltages(sc: Scenario, *, dt_s: float = 0.005) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, u_r, u_l): wheel voltages that make the loaded plant follow the reference's
    (v_r(t), w_r(t)) exactly: sim.plant's vdot/wdot equations solved for the torques."""
    dm = demand(sc, dt_s=dt_s)
    return dm.t_s, dm.u_r_v, dm.u_l_v


def demand(sc: Scenario, *, dt_s: float = 0.005) -> Demand:
    """The inverse dynamics of demanded_voltages with the torques and ground forces kept."""
    rb, ld = sc.robot, sc.load
    vel = velocity_profile(sc.trajectory)
    n = max(3, round(sc.duration_s / dt_s) + 1)
    t = np.linspace(0.0, sc.duration_s, n)
    vw = np.array([vel(float(x)) for x in t])
    v, w = vw[:, 0], vw[:, 1]
    vdot = np.gradient(v, t)
    wdot = np.gradient(w, t)
    r, b = rb.r_m, rb.b_m
    m = rb.m1_kg + ld.ml_kg + 2.0 * rb.mw_kg
    jj = 2.0 * rb.mw_kg * b * b + (rb.m1_kg + ld.ml_kg) * ld.d_m**2 + rb.I1_kgm2 + rb.I2_kgm2
    dsa = ld.d_m * math.sin(ld.alpha_rad)
    # m r vdot = T_r + T_l; J r wdot = (b - dsa) T_r + (-b - dsa) T_l (T: torque net of friction)
    t_r = ((-b - dsa) * m * r * vdot - jj * r * wdot) / (-2.0 * b)
    t_l = m * r * vdot - t_r
    base = rb.mu * (rb.m1_kg + ld.ml_kg) * rb.g_mps2 * (rb.l_m - ld.d_m * math.cos(ld.alpha_rad)) / (2.0 * b * rb.l_m)
    f_r = base * (b - dsa) + rb.mu * rb.mw_kg * rb.g_mps2
    f_l = base * (b + dsa) + rb.mu * rb.mw_kg * rb.g_mps2
    om_r = (v + b * w) / r
    om_l = (v - b * w) / r
    tm_r = t_r + r * f_r * np.sign(om_r)
    tm_l = t_l + r * f_l * np.sign(om_l)
    u_r = (tm_r + rb.M2_nms_per_rad * om_r) / rb.M1_nm_per_v
    u_l = (tm_l + rb.M2_nms_per_rad * om_l) / rb.M1_nm_per_v
    return Demand(t_s=t, u_r_v=u_r, u_l_v=u_l, motor_r_nm=tm_r, motor_l_nm=tm_l, force_r_n=t_r / r, force_l_n=t_l / r)


def _first_over(t_s: np.ndarray, x: np.ndarray, limit: float) -> float | None:
    over = np.nonzero(np.abs(x) > limit)[0]
    return float(t_s[over[0]]) if over.size else None


def limit_demand_warnings(sc: Scenario, dm: Demand) -> tuple[float | None, float, list[str]]:
    """(peak current [A] or None without [motor], peak force / normal load, warnings): where
    following the reference exactly needs more current than drive.current_limit_a or more
    ground force than traction_mu times the wheel's static normal load, naming the wheel
    and the first time."""
    out: list[str] = []
    amps: float | None = None
    mot = sc.motor
    if mot is not None:
        per_a = mot.gear_efficiency * mot.gear_ratio * mot.torque_constant_nm_per_a  # wheel N m per A
        i_r, i_l = dm.motor_r_nm / per_a, dm.motor_l_nm / per_a
        amps = float(max(np.abs(i_r).max(), np.abs(i_l).max()))
        ilim = sc.drive.current_limit_a
        if ilim is not None:
            for wheel, i in (("right", i_r), ("left", i_l)):
                t0 = _first_over(dm.t_s, i, ilim)
                if t0 is not None:
                    out.append(f"over the current limit: following the reference needs {float(np.abs(i).max()):.2f} A "
                               f"at the {wheel} wheel (first at t = {t0:.2f} s) against drive.current_limit_a = "
                               f"{ilim:g} A; the torque will saturate there")
    n_r, n_l = wheel_normal_loads_n(sc.robot, sc.load.ml_kg, sc.load.d_m, sc.load.alpha_rad)
    ratios = [np.abs(f) / n if n > 0 else np.where(f != 0, np.inf, 0.0)
              for f, n in ((dm.force_r_n, n_r), (dm.force_l_n, n_l))]
    need_mu = float(max(ratios[0].max(), ratios[1].max()))
    mu = sc.true_robot.traction_mu
    if mu is not None:
        for wheel, f, n in (("right", dm.force_r_n, n_r), ("left", dm.force_l_n, n_l)):
            t0 = _first_over(dm.t_s, f, mu * n)
            if t0 is not None:
                out.append(f"over traction: following the reference needs {float(np.abs(f).max()):.1f} N of ground "
                           f"force at the {wheel} wheel (first at t = {t0:.2f} s) against traction_mu x normal load = "
                           f"{mu:g} x {n:.1f} N = {mu * n:.1f} N; that wheel will slip")
    return amps, need_mu, out


def analyse(sc: Scenario) -> Feasibility:
    rb, dr = sc.robot, sc.drive
    b01, b02 = nominal_b0(rb)
    m = rb.m1_kg + sc.load.ml_kg + 2.0 * rb.mw_kg
    top_om = rb.M1_nm_per_v * dr.supply_v / rb.M2_nms_per_rad if rb.M2_nms_per_rad > 0 else math.inf
    top_acc = 2.0 * rb.M1_nm_per_v * dr.supply_v / (rb.r_m * m)
    vel = velocity_profile(sc.trajectory)
    dm = demand(sc)
    t, u_r, u_l = dm.t_s, dm.u_r_v, dm.u_l_v
    vw = np.array([vel(float(x)) for x in t])
    om = np.maximum(np.abs(vw[:, 0] + rb.b_m * vw[:, 1]), np.abs(vw[:, 0] - rb.b_m * vw[:, 1])) / rb.r_m
    dem_om = float(om.max())
    dem_acc = float(np.abs(np.gradient(vw[:, 0], t)).max())
    dem_u = float(max(np.abs(u_r).max(), np.abs(u_l).max()))
    step = count_step_mps(sc, sc.rates.inner_hz)
    rec = recommended_inner_hz(sc)
    warnings: list[str] = []
    feasible = dem_u <= dr.supply_v and dem_om <= top_om
    if not feasible:
        warnings.append(
            f"infeasible trajectory: following it needs {dem_u:.1f} V and {dem_om:.1f} rad/s per wheel; "
            f"the {dr.supply_v:g} V supply gives at most {top_om:.1f} rad/s"
        )
    elif dem_u > HEADROOM_FRACTION * dr.supply_v:
        warnings.append(
            f"little headroom: following the trajectory needs {dem_u:.1f} V of the {dr.supply_v:g} V supply "
            f"(> {HEADROOM_FRACTION:.0%}); transients will hit the voltage limit"
        )
    if rec != sc.rates.inner_hz:
        warnings.append(
            f"poor encoder/rate pairing: {dr.encoder_cpr} counts/rev at {sc.rates.inner_hz} Hz resolves the rim "
            f"speed in steps of {step * 1e3:.0f} mm/s (limit {MAX_COUNT_STEP_MPS * 1e3:.0f}; beta1 T = "
            f"{sc.gains.eso.beta1_per_s / sc.rates.inner_hz:.2f}, limit {MAX_BETA1_T}); "
            f"rates.inner_hz = {rec} suits this encoder (check with `ddmr study rates --cpr {dr.encoder_cpr}`)"
        )
    route = None if sc.trajectory.route is None else route_figures(sc.trajectory.route)
    if route is not None and sc.duration_s < float(route["duration_s"]):  # type: ignore[arg-type]
        warnings.append(
            f"the run ends before the route: duration_s = {sc.duration_s:g} s, the route takes "
            f"{float(route['duration_s']):.2f} s (the reference is stopped mid-route)"  # type: ignore[arg-type]
        )
    amps, need_mu, lim_warn = limit_demand_warnings(sc, dm)
    warnings += lim_warn
    return Feasibility(
        route=route,
        scenario=sc.name, b0=(b01, b02), supply_v=dr.supply_v,
        top_wheel_speed_radps=top_om, top_speed_mps=top_om * rb.r_m, top_accel_mps2=top_acc,
        demanded_wheel_speed_radps=dem_om, demanded_accel_mps2=dem_acc, demanded_voltage_v=dem_u,
        demanded_current_a=amps, demanded_traction_mu=need_mu,
        count_step_mps=step, recommended_inner_hz=rec, feasible=feasible, warnings=tuple(warnings),
    )


def saturation_warning(time_saturated_s: float, window_s: float, supply_v: float, window_start_s: float) -> str | None:
    """The warning for time at the voltage limit inside the metrics window, or None."""
    if window_s <= 0 or time_saturated_s <= SATURATION_WARN_FRACTION * window_s:
        return None
    return (
        f"at the voltage limit (+/-{supply_v:g} V) for {time_saturated_s:.2f} s of the "
        f"{window_s:.2f} s metrics window (t >= {window_start_s:g} s): the robot cannot follow as commanded"
    )


def time_saturated_in_window_s(t_s: np.ndarray, saturated: np.ndarray, dt_s: float, window_start_s: float) -> float:
    """Time at the voltage limit at t >= window_start_s (the metrics window) [s]."""
    m = t_s >= window_start_s - 1e-12
    return float(np.count_nonzero(np.asarray(saturated)[m]) * dt_s)


def limit_warnings(sc: Scenario, time_current_limited_s: tuple[float, float],
                   time_slipping_s: tuple[float, float]) -> list[str]:
    """A run's warnings for any time (whole run) at the drive's current limit or slipping."""
    out: list[str] = []
    ilim = sc.drive.current_limit_a
    if ilim is not None and max(time_current_limited_s) > 0.0:
        r, lft = time_current_limited_s
        out.append(f"at the current limit (+/-{ilim:g} A) for {r:.3f} s (right wheel) and {lft:.3f} s (left) "
                   f"of the run: the wheel torque saturated, which the controller does not see")
    mu = sc.true_robot.traction_mu
    if mu is not None and max(time_slipping_s) > 0.0:
        r, lft = time_slipping_s
        out.append(f"wheels slipping (traction_mu {mu:g}) for {r:.3f} s (right) and {lft:.3f} s (left) of the run: "
                   f"the encoders measured the wheels, not the ground, and odometry drifted")
    return out


def run_warnings(sc: Scenario, *, t_s: np.ndarray, saturated: np.ndarray, window_start_s: float,
                 time_current_limited_s: tuple[float, float] = (0.0, 0.0),
                 time_slipping_s: tuple[float, float] = (0.0, 0.0)) -> list[str]:
    """The warnings a run prints: the scenario's (analyse), time at the voltage limit, and
    time at the current limit or slipping (limit_warnings)."""
    dt = sc.rates.inner_dt_s
    window = float(np.count_nonzero(t_s >= window_start_s - 1e-12) * dt)
    out = list(analyse(sc).warnings)
    w = saturation_warning(time_saturated_in_window_s(t_s, saturated, dt, window_start_s), window,
                           sc.drive.supply_v, window_start_s)
    if w is not None:
        out.append(w)
    return out + limit_warnings(sc, time_current_limited_s, time_slipping_s)
