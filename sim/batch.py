"""The closed loop of sim.closed_loop vectorised over N load cases with numpy.

All N cases step together, one numpy operation per scalar operation of the scalar code:
plant RK4 (sim.plant), reference robot (sim.reference, with each case's own d, alpha),
encoder counts, the wheel-speed estimator (sim.velocity) and the eso-smc or baseline
controller of docs/ALGORITHM.md (steps 1-6, multi-rate: outer loop every N_inner ticks). Each case has its own load (d, alpha, m_l);
`CaseParams` optionally gives each case its own plant robot (the true robot; the
controllers keep the scenario's nominal `robot`), supply, encoder counts/rev, load
placement time, feedback delay and trajectory speed (the fields of sim.scenario that
`ddmr montecarlo` varies). Everything else (gains, rates, estimator, trajectory kind, initial state,
disturbance, the plant's current limit and traction_mu, the events: the same in every lane,
a load event setting every lane's load) comes from one base scenario.

The arithmetic is written in the same order as the scalar code, so the two agree bit for
bit wherever numpy's transcendental functions agree with libm. On this project's
machines np.sin/np.cos match math.sin/math.cos exactly, but np.tanh (plant friction) and
np.power (fal's |e|^sigma) differ from libm by one ulp on a few percent of arguments;
those ulps grow through the closed loop and occasionally flip an encoder floor() by one
count. tests/sim/test_batch.py measures the resulting disagreement and states the
tolerance.

Metrics are accumulated while stepping (no N x n_ticks arrays unless `record=True`),
with the definitions of sim.metrics: position RMS and max over t >= 5 s (the whole run if
shorter), settling time (< 1 cm from then on), peak |u|, time saturated.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.errors import ConfigError
from sim.controller_api import ENCODER_MODULUS
from sim.controllers import CONTROLLER_NAMES
from sim.events import SEGMENT_TOL_S, Segment, external_accel, segments
from sim.metrics import SETTLE_THRESHOLD_M, TRANSIENT_S
from sim.params import RobotParams, motor_torque_limit_nm, nominal_b0
from sim.reference import velocity_profile
from sim.rk4 import (
    C2,
    C4,
    C6,
    ROT_MAX_RAD,
    S3,
    S5,
    S7,
    plant_substep,
    plant_substep_wheels,
    reference_substep,
    rotate,
)
from sim.scenario import Scenario, TrajectorySpec

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B = NDArray[np.bool_]
ProgressFn = Callable[[float], None]

_HALF_MODULUS = ENCODER_MODULUS // 2
MAX_CASES = 1_000_000  # memory bound: ~60 float arrays of N elements are live at once


@dataclass(frozen=True, kw_only=True)
class LoadCases:
    """N load cases: per-case load offset distance, angle and mass (arrays of equal length)."""

    d_m: F64
    alpha_rad: F64
    ml_kg: F64

    @property
    def n(self) -> int:
        return int(self.d_m.size)

    def validate(self) -> None:
        """The ranges of sim.params.LoadOffset, per element; ConfigError names the first bad case."""
        sizes = {self.d_m.size, self.alpha_rad.size, self.ml_kg.size}
        if len(sizes) != 1:
            raise ConfigError("cases", f"lengths {self.d_m.size}/{self.alpha_rad.size}/{self.ml_kg.size}", "equal lengths")
        n = self.n
        if not 1 <= n <= MAX_CASES:
            raise ConfigError("cases.n", n, f"an integer in [1, {MAX_CASES}]")
        for name, arr, lo, hi in (
            ("d_m", self.d_m, 0.0, 1.0),
            ("alpha_rad", self.alpha_rad, -math.pi, math.pi),
            ("ml_kg", self.ml_kg, 0.0, 1000.0),
        ):
            bad = ~(np.isfinite(arr) & (arr >= lo) & (arr <= hi))
            if np.any(bad):
                i = int(np.argmax(bad))
                raise ConfigError(f"cases.{name}[{i}]", float(arr[i]), f"a finite number in [{lo}, {hi}]")

    @staticmethod
    def from_lists(d_m: list[float], alpha_rad: list[float], ml_kg: list[float]) -> LoadCases:
        return LoadCases(
            d_m=np.asarray(d_m, dtype=np.float64),
            alpha_rad=np.asarray(alpha_rad, dtype=np.float64),
            ml_kg=np.asarray(ml_kg, dtype=np.float64),
        )


# the numeric fields a case may vary (traction_mu, None or a number, stays the scenario's)
ROBOT_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(RobotParams) if f.name != "traction_mu")
TRAJECTORY_FIELDS: tuple[str, ...] = ("v_mps", "w_radps", "amplitude_m", "period_s")


@dataclass(frozen=True, kw_only=True)
class CaseParams:
    """Per-case values beyond the load (each an array of N, or None: the scenario's for all).

    plant_robot: RobotParams field name -> the plant's true value per case (fields left out
    keep the scenario's true robot). load_step_s: NaN = loaded from t = 0. trajectory:
    TrajectorySpec numeric field -> per-case value (the kind and start pose stay the
    scenario's). Each value is used exactly as sim.scenario would hold it, so a case
    written out as a scenario file replays with the same arithmetic.
    """

    plant_robot: dict[str, F64] | None = None
    supply_v: F64 | None = None
    encoder_cpr: I64 | None = None
    load_step_s: F64 | None = None
    feedback_delay_ticks: I64 | None = None
    trajectory: dict[str, F64] | None = None

    def validate(self, n: int) -> None:
        arrays: dict[str, np.ndarray] = {}
        for key, d in (("plant_robot", self.plant_robot), ("trajectory", self.trajectory)):
            allowed = ROBOT_FIELDS if key == "plant_robot" else TRAJECTORY_FIELDS
            for name, arr in (d or {}).items():
                if name not in allowed:
                    raise ConfigError(f"params.{key}", name, f"one of {', '.join(allowed)}")
                arrays[f"{key}.{name}"] = arr
        for name in ("supply_v", "encoder_cpr", "load_step_s", "feedback_delay_ticks"):
            arr = getattr(self, name)
            if arr is not None:
                arrays[name] = arr
        for name, arr in arrays.items():
            if np.shape(arr) != (n,):
                raise ConfigError(f"params.{name}", f"shape {np.shape(arr)}", f"an array of {n} (one per case)")
            ok = np.isfinite(arr) | np.isnan(arr) if name == "load_step_s" else np.isfinite(arr)
            if name != "load_step_s" and name != "feedback_delay_ticks" and name != "plant_robot.mu" \
                    and name != "plant_robot.I2_kgm2" and name != "plant_robot.M2_nms_per_rad":
                ok = ok & (arr > 0)
            else:
                ok = ok & ~(arr < 0)
            if not np.all(ok):
                i = int(np.argmin(ok))
                raise ConfigError(f"params.{name}[{i}]", float(arr[i]), "a finite number > 0 (>= 0 where zero is allowed)")


class _RobotLanes:
    """The plant's robot with each field a float (all cases) or an array (per case)."""

    def __init__(self, base: RobotParams, per_case: dict[str, F64] | None) -> None:
        for name in ROBOT_FIELDS:
            v = (per_case or {}).get(name)
            setattr(self, name, getattr(base, name) if v is None else np.asarray(v, dtype=np.float64))

    def __getattr__(self, name: str) -> F64:  # fields set in __init__; this only types them
        raise AttributeError(name)


@dataclass(frozen=True, kw_only=True)
class BatchTrace:
    """Per-tick series, shape (n_ticks, N), only when run_batch(record=True)."""

    t_s: F64
    x_m: F64
    y_m: F64
    theta_rad: F64
    v_mps: F64
    w_radps: F64
    x_ref_m: F64
    y_ref_m: F64
    enc_r: I64
    enc_l: I64
    u_r_v: F64
    u_l_v: F64
    saturated: B

    @property
    def position_error_m(self) -> F64:
        return np.hypot(self.x_m - self.x_ref_m, self.y_m - self.y_ref_m)


@dataclass(frozen=True, kw_only=True)
class BatchResult:
    """Per-case metrics (arrays of length N) and the parameters used."""

    scenario: Scenario
    controller: str
    cases: LoadCases
    n_ticks: int
    dt_s: float
    window_start_s: float
    rms_position_error_m: F64  # NaN where the case diverged
    max_position_error_m: F64
    settling_time_s: F64  # NaN: never settles (error >= 1 cm at the last tick) or diverged
    max_abs_voltage_v: F64
    mean_abs_du_v: F64  # chatter: mean |u[k] - u[k-1]| over both wheels and the window's ticks
    du_rms_v: F64  # the same steps' RMS (sim.metrics.du_spectrum's du_rms_v)
    time_saturated_s: F64
    diverged: B
    diverged_at_s: F64  # NaN where it did not diverge
    wall_time_s: float
    trace: BatchTrace | None = field(default=None)
    engine: str = "numpy"  # which engine ran: numpy or numba (run_batch's `engine`)
    # (N, 2) [right, left]: plant time at the drive's current limit and slipping (sim.plant)
    time_current_limited_s: F64 | None = field(default=None)
    time_slipping_s: F64 | None = field(default=None)

    @property
    def n(self) -> int:
        return self.cases.n

    @property
    def robot_steps(self) -> int:
        return self.n * self.n_ticks

    @property
    def robot_steps_per_s(self) -> float:
        return self.robot_steps / self.wall_time_s if self.wall_time_s > 0 else math.inf


# --- the vectorised pieces ------------------------------------------------------------


def _fal(e: F64, sigma: float, delta: float, lin_gain: float) -> F64:
    """sim.fal.fal elementwise: e / lin_gain inside |e| <= delta (lin_gain = delta^(1-sigma),
    computed once with Python's pow as the scalar code does), |e|^sigma sgn(e) outside."""
    inside = (e >= -delta) & (e <= delta)
    out = np.power(np.abs(e), sigma)
    np.negative(out, out=out, where=e < 0.0)
    return np.where(inside, e / lin_gain, out)


def _wrap_pi(a: F64) -> F64:
    """sim.kinematic.wrap_pi elementwise: to (-pi, pi]."""
    two_pi = 2.0 * math.pi
    w = np.fmod(a + math.pi, two_pi)
    w = np.where(w <= 0.0, w + two_pi, w)
    return w - math.pi


def _counts(phi: F64, cpr: I64 | int) -> I64:
    """sim.encoder.counts_from_angle elementwise: floor(phi * CPR / 2 pi) mod 2^24."""
    return np.floor(phi * cpr / (2.0 * math.pi)).astype(np.int64) % ENCODER_MODULUS


def _delta(now: I64, prev: I64) -> I64:
    """sim.encoder.count_delta elementwise: signed wrap24 difference."""
    return (now - prev + _HALF_MODULUS) % ENCODER_MODULUS - _HALF_MODULUS


def _rotate(c: F64, s: F64, a: F64 | float, th_a: F64) -> tuple[F64, F64]:
    """sim.rk4.rotate over lanes, the same operations: (cos, sin) of th_a = th + a."""
    if np.ndim(a) == 0:  # one angle for all lanes (a shared trajectory's w)
        a0 = float(a)
        if abs(a0) <= ROT_MAX_RAD:
            c0, s0 = rotate(1.0, 0.0, a0, 0.0)  # c = 1, s = 0: (ca, sa) exactly
            return c * c0 - s * s0, s * c0 + c * s0
        return np.cos(th_a), np.sin(th_a)
    av = np.asarray(a)
    a2 = av * av
    ca = 1.0 - a2 * (C2 - a2 * (C4 - a2 * C6))
    sa = av * (1.0 - a2 * (S3 - a2 * (S5 - a2 * S7)))
    rc = c * ca - s * sa
    rs = s * ca + c * sa
    big = ~(np.abs(av) <= ROT_MAX_RAD)
    if big.any():
        rc[big] = np.cos(th_a[big])
        rs[big] = np.sin(th_a[big])
    return rc, rs


class _BatchPlant:
    """sim.plant.Plant over N cases (state arrays; RK4 in the same operation order)."""

    # the dynamics the load changes (set by _apply_dynamics from _dynamics)
    rf_r: F64
    rf_l: F64
    inv_rm: F64
    inv_rJ: F64
    b_minus: F64
    b_plus: F64
    rmun_r: F64
    rmun_l: F64
    # with events: the external force's terms (sim.events.external_accel)
    m_kg: F64
    j_kgm2: F64
    mb_kg: F64
    dsa_m: F64
    dca_m: F64

    def __init__(self, sc: Scenario, cases: LoadCases, params: CaseParams) -> None:
        rb = _RobotLanes(sc.true_robot, params.plant_robot)
        self.rb = rb
        self.sc = sc
        self.cases = cases
        self.r = rb.r_m
        self.b = rb.b_m
        self.M1 = rb.M1_nm_per_v
        self.M2 = rb.M2_nms_per_rad
        self.dg = cases.d_m
        self.ag = cases.alpha_rad
        self.dsg = cases.d_m * np.sin(cases.alpha_rad)  # S(q)'s offset, expanded as in sim.plant
        self.dcg = cases.d_m * np.cos(cases.alpha_rad)
        self.fric_eps = sc.drive.friction_smoothing_radps
        self.inv_r = 1.0 / self.r  # sim.plant's reciprocals
        self.inv_eps = 1.0 / self.fric_eps
        self.h_default = sc.rates.inner_dt_s / sc.rates.plant_substeps
        dist = sc.disturbance
        self.dist_amp = dist.amplitude_nm if dist is not None else 0.0
        self.dist_om = 2.0 * math.pi * dist.frequency_hz if dist is not None else 0.0
        self.dist_t0 = dist.start_s if dist is not None else math.inf
        n = cases.n
        # limits (sim.plant): the torque at the current limit, traction, a wheel's spin inertia
        ilim = sc.drive.current_limit_a
        self.tq_max: float | None = None
        if ilim is not None and sc.motor is not None:
            self.tq_max = motor_torque_limit_nm(sc.motor, ilim)
        self.traction_mu = sc.true_robot.traction_mu
        self.inv_iw = 1.0 / (0.5 * rb.mw_kg * rb.r_m * rb.r_m) * np.ones(n)
        # events (sim.events): the same segments in every lane; a traction set by any turns the slip model on
        self.segments = segments(sc.events)
        self.events = bool(sc.events)
        self.traction = self.traction_mu is not None or any(sg.traction_mu is not None for sg in self.segments)
        self.limits = self.tq_max is not None or self.traction
        self.slip_r = np.zeros(n, dtype=np.bool_)
        self.slip_l = np.zeros(n, dtype=np.bool_)
        self.om_r = np.zeros(n)
        self.om_l = np.zeros(n)
        self.sdir_r = np.zeros(n)
        self.sdir_l = np.zeros(n)
        self.n_ilim_r = np.zeros(n, dtype=np.int64)  # substeps at the current limit / slipping
        self.n_ilim_l = np.zeros(n, dtype=np.int64)
        self.n_slip_r = np.zeros(n, dtype=np.int64)
        self.n_slip_l = np.zeros(n, dtype=np.int64)
        self._zero = np.zeros(n)
        ini = sc.initial
        self.x = np.full(n, ini.x_m)
        self.y = np.full(n, ini.y_m)
        self.th = np.full(n, ini.theta_rad)
        self.v = np.full(n, ini.v_mps)
        self.w = np.full(n, ini.w_radps)
        self.pr = np.zeros(n)
        self.pl = np.zeros(n)
        self.t_s = 0.0
        if params.load_step_s is not None:
            self.load_step_s = np.asarray(params.load_step_s, dtype=np.float64)
        else:
            self.load_step_s = np.full(n, math.nan if sc.load_step_s is None else sc.load_step_s)
        # lanes loaded now (NaN step: from t = 0); the others switch at their step time
        self.loaded_mask = np.isnan(self.load_step_s)
        self.pending = not bool(np.all(self.loaded_mask))
        # each segment's (loaded, unloaded) dynamics, computed once (the numba engine takes these too)
        self.seg_dyn: list[tuple[dict[str, F64], dict[str, F64]]] = []
        for sg in self.segments:
            dl = self._dynamics(loaded=True, seg=sg)
            self.seg_dyn.append((dl, self._dynamics(loaded=False, seg=sg) if self.pending else dl))
        self.seg_i = 0
        self.next_seg_s = self.segments[1].t_s - SEGMENT_TOL_S if self.events else math.inf
        self._dyn_loaded, self._dyn_unloaded = self.seg_dyn[0]
        self._apply_dynamics()
        self.av: F64 | float = 0.0
        self.aw: F64 | float = 0.0

    def _apply_dynamics(self) -> None:
        mask = self.loaded_mask
        for key, val in self._dyn_loaded.items():
            setattr(self, key, val if not self.pending else np.where(mask, val, self._dyn_unloaded[key]))

    def _dynamics(self, *, loaded: bool, seg: Segment) -> dict[str, F64]:
        """sim.plant.Plant._set_dynamics over lanes, with a segment's overrides."""
        rb = self.rb
        n = self.cases.n
        zero = np.zeros(n)
        ml: F64 | float = self.cases.ml_kg if loaded else zero
        d: F64 | float = self.cases.d_m if loaded else zero
        a: F64 | float = self.cases.alpha_rad if loaded else zero
        i2 = rb.I2_kgm2 if loaded else 0.0
        if seg.load is not None:  # a load event: the same load in every lane
            ml, d, a = seg.load
            i2 = rb.I2_kgm2 if seg.load[0] > 0.0 else 0.0
        mu = rb.mu if seg.mu is None else seg.mu
        tmu = self.traction_mu if seg.traction_mu is None else seg.traction_mu
        g = rb.g_mps2 * math.cos(seg.slope_rad)
        m = rb.m1_kg + ml + 2.0 * rb.mw_kg
        J = 2.0 * rb.mw_kg * rb.b_m**2 + (rb.m1_kg + ml) * d * d + rb.I1_kgm2 + i2
        dsa = d * np.sin(a)
        base = mu * (rb.m1_kg + ml) * g * (rb.l_m - d * np.cos(a)) / (2.0 * rb.b_m * rb.l_m)
        f_r = base * (rb.b_m - d * np.sin(a)) + mu * rb.mw_kg * g
        f_l = base * (rb.b_m + d * np.sin(a)) + mu * rb.mw_kg * g
        one = np.ones(n)
        # sim.params.wheel_normal_loads_n per lane, then r mu_t N (sim.plant._set_dynamics)
        rmun_r = rmun_l = np.full(n, math.inf)
        if tmu is not None:
            nb = (rb.m1_kg + ml) * g * (rb.l_m - d * np.cos(a)) / (2.0 * rb.b_m * rb.l_m)
            n_r = np.maximum(nb * (rb.b_m - d * np.sin(a)) + rb.mw_kg * g, 0.0)
            n_l = np.maximum(nb * (rb.b_m + d * np.sin(a)) + rb.mw_kg * g, 0.0)
            rmun_r = self.r * tmu * n_r * one
            rmun_l = self.r * tmu * n_l * one
        ext: dict[str, F64] = {}
        if self.events:  # sim.events.external_accel's per-lane terms
            ext = {"m_kg": m * one, "j_kgm2": J * one, "mb_kg": (rb.m1_kg + ml) * one, "dsa_m": dsa * one,
                   "dca_m": d * np.cos(a) * one}
        return {
            **ext,
            "rmun_r": rmun_r,
            "rmun_l": rmun_l,
            # r * f * tanh(.) in the scalar code: (r * f) first, as there
            "rf_r": self.r * f_r * one,
            "rf_l": self.r * f_l * one,
            "inv_rm": 1.0 / (self.r * m * one),
            "inv_rJ": 1.0 / (self.r * J * one),
            "b_minus": self.b - dsa * one,
            "b_plus": -self.b - dsa * one,
        }

    def _accel(self, t: float, v: F64, w: F64, u_r: F64, u_l: F64) -> tuple[F64, F64]:
        om_r = (v + self.b * w) * self.inv_r
        om_l = (v - self.b * w) * self.inv_r
        tq_r = self.M1 * u_r - self.M2 * om_r - self.rf_r * np.tanh(om_r * self.inv_eps)
        tq_l = self.M1 * u_l - self.M2 * om_l - self.rf_l * np.tanh(om_l * self.inv_eps)
        if t >= self.dist_t0:
            tau = self.dist_om * (t - self.dist_t0)
            tq_r = tq_r - self.dist_amp * math.sin(tau)
            tq_l = tq_l - self.dist_amp * math.sin(2.0 * tau)
        vdot = (tq_r + tq_l) * self.inv_rm
        wdot = (self.b_minus * tq_r + self.b_plus * tq_l) * self.inv_rJ
        return vdot, wdot

    def _torques(self, t: float, om_r: F64, om_l: F64, u_r: F64, u_l: F64) -> tuple[F64, F64]:
        """sim.plant.Plant._torques over lanes."""
        tm_r = self.M1 * u_r - self.M2 * om_r
        tm_l = self.M1 * u_l - self.M2 * om_l
        lim = self.tq_max
        if lim is not None:
            tm_r = np.minimum(np.maximum(tm_r, -lim), lim)
            tm_l = np.minimum(np.maximum(tm_l, -lim), lim)
        tq_r = tm_r - self.rf_r * np.tanh(om_r * self.inv_eps)
        tq_l = tm_l - self.rf_l * np.tanh(om_l * self.inv_eps)
        if t >= self.dist_t0:
            tau = self.dist_om * (t - self.dist_t0)
            tq_r = tq_r - self.dist_amp * math.sin(tau)
            tq_l = tq_l - self.dist_amp * math.sin(2.0 * tau)
        return tq_r, tq_l

    def _accel_wheels(self, t: float, v: F64, w: F64, om_r: F64, om_l: F64, u_r: F64,
                      u_l: F64) -> tuple[F64, F64, F64, F64]:
        """sim.plant.Plant._accel_wheels over lanes."""
        om_r = np.where(self.slip_r, om_r, (v + self.b * w) * self.inv_r)
        om_l = np.where(self.slip_l, om_l, (v - self.b * w) * self.inv_r)
        tq_r, tq_l = self._torques(t, om_r, om_l, u_r, u_l)
        ar = al = self._zero
        if self.traction:
            g_r = self.rmun_r * self.sdir_r
            g_l = self.rmun_l * self.sdir_l
            ar = np.where(self.slip_r, (tq_r - g_r) * self.inv_iw, 0.0)
            al = np.where(self.slip_l, (tq_l - g_l) * self.inv_iw, 0.0)
            tq_r = np.where(self.slip_r, g_r, tq_r)
            tq_l = np.where(self.slip_l, g_l, tq_l)
        vdot = (tq_r + tq_l) * self.inv_rm
        wdot = (self.b_minus * tq_r + self.b_plus * tq_l) * self.inv_rJ
        return vdot, wdot, ar, al

    def _enter_modes(self, t: float, v: F64, w: F64, u_r: F64, u_l: F64) -> None:
        """sim.plant.Plant._enter_modes over lanes (substep counts instead of seconds)."""
        roll_r = (v + self.b * w) * self.inv_r
        roll_l = (v - self.b * w) * self.inv_r
        om_r = np.where(self.slip_r, self.om_r, roll_r)
        om_l = np.where(self.slip_l, self.om_l, roll_l)
        if self.traction:
            tq_r, tq_l = self._torques(t, om_r, om_l, u_r, u_l)
            new_r = ~self.slip_r & (np.abs(tq_r) > self.rmun_r)
            new_l = ~self.slip_l & (np.abs(tq_l) > self.rmun_l)
            self.om_r = np.where(new_r, roll_r, self.om_r)
            self.om_l = np.where(new_l, roll_l, self.om_l)
            self.sdir_r = np.where(new_r, np.copysign(1.0, tq_r), self.sdir_r)
            self.sdir_l = np.where(new_l, np.copysign(1.0, tq_l), self.sdir_l)
            self.slip_r = self.slip_r | new_r
            self.slip_l = self.slip_l | new_l
            self.n_slip_r += self.slip_r
            self.n_slip_l += self.slip_l
        lim = self.tq_max
        if lim is not None:
            self.n_ilim_r += np.abs(self.M1 * u_r - self.M2 * om_r) > lim
            self.n_ilim_l += np.abs(self.M1 * u_l - self.M2 * om_l) > lim

    def _load_step(self, t: float) -> None:
        """Switch the load in on the lanes whose load_step_s has come (sim.plant's rule)."""
        new = ~self.loaded_mask & (t >= self.load_step_s - 1e-9)
        if np.any(new):
            self.loaded_mask = self.loaded_mask | new
            self.pending = not bool(np.all(self.loaded_mask))
            self._apply_dynamics()

    def _next_segments(self, t: float) -> None:
        """sim.plant.Plant._next_segments over lanes: the segments whose time has come."""
        segs = self.segments
        while self.seg_i + 1 < len(segs) and t >= segs[self.seg_i + 1].t_s - SEGMENT_TOL_S:
            self.seg_i += 1
        self._dyn_loaded, self._dyn_unloaded = self.seg_dyn[self.seg_i]
        self._apply_dynamics()
        nxt = self.seg_i + 1
        self.next_seg_s = segs[nxt].t_s - SEGMENT_TOL_S if nxt < len(segs) else math.inf

    def _external(self, th: F64) -> None:
        """sim.plant.Plant._external over lanes."""
        sg = self.segments[self.seg_i]
        c: F64 | float = 1.0
        s: F64 | float = 0.0
        if sg.slope_rad != 0.0:
            c, s = np.cos(sg.slope_dir_rad - th), np.sin(sg.slope_dir_rad - th)
        f_long, f_lat = sg.push_body_n
        g_slope = self.rb.g_mps2 * math.sin(sg.slope_rad)
        self.av, self.aw = external_accel(f_long, f_lat, g_slope, c, s, self.m_kg, self.mb_kg, self.dsa_m,
                                          self.dca_m, self.j_kgm2)

    def _events_due(self, t: float, th: F64) -> None:
        if t >= self.next_seg_s:
            self._next_segments(t)
        self._external(th)

    def _accel_ev(self, t: float, v: F64, w: F64, u_r: F64, u_l: F64) -> tuple[F64, F64]:
        vdot, wdot = self._accel(t, v, w, u_r, u_l)
        return vdot + self.av, wdot + self.aw

    def _accel_wheels_ev(self, t: float, v: F64, w: F64, om_r: F64, om_l: F64, u_r: F64,
                         u_l: F64) -> tuple[F64, F64, F64, F64]:
        vdot, wdot, ar, al = self._accel_wheels(t, v, w, om_r, om_l, u_r, u_l)
        return vdot + self.av, wdot + self.aw, ar, al

    def _advance_limited(self, u_r: F64, u_l: F64, n: int, h: float) -> None:
        """advance() with the limits (sim.plant.Plant._advance_limited over lanes)."""
        b, ir, dsg, dcg = self.b, self.inv_r, self.dsg, self.dcg
        x, y, th, v, w, pr, pl = self.x, self.y, self.th, self.v, self.w, self.pr, self.pl
        t = self.t_s
        acc = self._accel_wheels_ev if self.events else self._accel_wheels
        for _ in range(n):
            if self.pending:
                self._load_step(t)
            if self.events:
                self._events_due(t, th)
            self._enter_modes(t, v, w, u_r, u_l)
            x, y, th, v, w, pr, pl, self.om_r, self.om_l = plant_substep_wheels(
                x, y, th, v, w, pr, pl, self.om_r, self.om_l, t, h, acc, u_r, u_l, b, ir, dsg, dcg,
                self.slip_r, self.slip_l, np.cos, np.sin, _rotate, np.where)
            if self.traction:  # sim.plant.Plant._leave_modes
                self.slip_r = self.slip_r & ~((self.r * self.om_r - (v + self.b * w)) * self.sdir_r <= 0.0)
                self.slip_l = self.slip_l & ~((self.r * self.om_l - (v - self.b * w)) * self.sdir_l <= 0.0)
            t += h
        self.x, self.y, self.th, self.v, self.w, self.pr, self.pl = x, y, th, v, w, pr, pl
        self.t_s = t

    def advance(self, u_r: F64, u_l: F64, duration_s: float) -> None:
        n = max(1, math.ceil(duration_s / self.h_default - 1e-9))
        h = duration_s / n
        if self.limits:
            self._advance_limited(u_r, u_l, n, h)
            return
        b, ir, dsg, dcg = self.b, self.inv_r, self.dsg, self.dcg
        acc = self._accel_ev if self.events else self._accel
        cos, sin = np.cos, np.sin
        x, y, th, v, w, pr, pl = self.x, self.y, self.th, self.v, self.w, self.pr, self.pl
        t = self.t_s
        for _ in range(n):
            if self.pending:
                self._load_step(t)
            if self.events:
                self._events_due(t, th)
            x, y, th, v, w, pr, pl = plant_substep(x, y, th, v, w, pr, pl, t, h, acc, u_r, u_l, b, ir, dsg, dcg,
                                                   cos, sin, _rotate)
            t += h
        self.x, self.y, self.th, self.v, self.w, self.pr, self.pl = x, y, th, v, w, pr, pl
        self.t_s = t


class _BatchReference:
    """sim.reference.build_reference advanced one inner period at a time, per case (d, alpha).

    The reference robot depends on (d, alpha) only, not on m_l, so it is integrated once
    per distinct (d, alpha) pair (a sweep grid repeats each pair n_ml times) and gathered
    into the N lanes; the arithmetic per pair is unchanged.
    """

    def __init__(self, sc: Scenario, cases: LoadCases, params: CaseParams) -> None:
        spec = sc.trajectory
        self.vel: Callable[[float], tuple[F64 | float, F64 | float]]
        if params.trajectory:
            self.vel = _velocity_lanes(spec, params.trajectory, cases.n)
            self.index: I64 | None = None  # each case its own reference robot
        else:
            self.vel = velocity_profile(spec)
            pairs = np.stack([cases.d_m, cases.alpha_rad], axis=1)
            uniq, inv = np.unique(pairs, axis=0, return_inverse=True)
            self.index = None if uniq.shape[0] == cases.n else inv.reshape(-1).astype(np.int64)
        self.d = uniq[:, 0].copy() if self.index is not None else cases.d_m
        self.al = uniq[:, 1].copy() if self.index is not None else cases.alpha_rad
        self.dsa = self.d * np.sin(self.al)  # S(q)'s offset, expanded as in sim.reference
        self.dca = self.d * np.cos(self.al)
        self.dt = sc.rates.inner_dt_s
        self.sub = sc.rates.plant_substeps
        self.h = self.dt / self.sub
        m = self.d.size
        self._x = np.full(m, spec.x0_m)
        self._y = np.full(m, spec.y0_m)
        self._th = np.full(m, spec.theta0_rad)
        self._gather()

    def _gather(self) -> None:
        idx = self.index
        if idx is None:
            self.x, self.y, self.th = self._x, self._y, self._th
        else:
            self.x, self.y, self.th = self._x[idx], self._y[idx], self._th[idx]

    def advance(self, k: int) -> None:
        """From t_k to t_(k+1) (RK4, plant_substeps steps)."""
        h, vel = self.h, self.vel
        t0 = k * self.dt
        x, y, th = self._x, self._y, self._th
        for j in range(self.sub):
            t = t0 + j * h
            v1, w1 = vel(t)
            v2, w2 = vel(t + 0.5 * h)
            v4, w4 = vel(t + h)
            x, y, th = reference_substep(x, y, th, v1, w1, v2, w2, v4, w4, h, self.dsa, self.dca, np.cos, np.sin, _rotate)
        self._x, self._y, self._th = x, y, th
        self._gather()


def _velocity_lanes(spec: TrajectorySpec, per_case: dict[str, F64], n: int) -> Callable[[float], tuple[F64, F64]]:
    """sim.reference.velocity_profile with per-case trajectory values, elementwise in the
    scalar code's operation order (np.cos/np.sin/np.sqrt agree with math's here)."""

    if spec.route is not None:
        raise ConfigError("trajectory", spec.kind, "circle, line or figure8 for per-case trajectory values "
                          "(a route's speeds come from its limits; vary those in the scenario file)")

    def get(name: str) -> F64:
        v = per_case.get(name)
        return np.full(n, getattr(spec, name)) if v is None else np.asarray(v, dtype=np.float64)

    if spec.kind == "circle":
        v, w = get("v_mps"), get("w_radps")
        return lambda t: (v, w)
    if spec.kind == "line":
        v, z = get("v_mps"), np.zeros(n)
        return lambda t: (v, z)
    a, om = get("amplitude_m"), 2.0 * math.pi / get("period_s")

    def fig8(t: float) -> tuple[F64, F64]:
        dx = a * om * np.cos(om * t)
        dy = a * om * np.cos(2.0 * om * t)
        ddx = -a * om * om * np.sin(om * t)
        ddy = -2.0 * a * om * om * np.sin(2.0 * om * t)
        sp2 = dx * dx + dy * dy
        return np.sqrt(sp2), (dx * ddy - dy * ddx) / sp2

    return fig8


class _BatchController:
    """sim.controllers (_Cascade + EsoSmcController / BaselineController) over N cases."""

    def __init__(self, sc: Scenario, cases: LoadCases, kind: str, params: CaseParams) -> None:
        if kind not in CONTROLLER_NAMES:
            raise ConfigError("controller", kind, f"one of {', '.join(CONTROLLER_NAMES)}")
        self.kind = kind
        rb = sc.robot
        n = cases.n
        self.r = rb.r_m
        self.b = rb.b_m
        self.d = cases.d_m
        self.al = cases.alpha_rad
        self.kin = sc.gains.kinematic
        self.lim: F64 | float = sc.drive.supply_v if params.supply_v is None else params.supply_v
        self.dt = sc.rates.inner_dt_s
        self.outer_dt = sc.rates.outer_dt_s
        self.n_inner = sc.rates.inner_per_outer
        cpr: I64 | int = sc.drive.encoder_cpr if params.encoder_cpr is None else params.encoder_cpr
        self.rad_per_count = 2.0 * math.pi / cpr
        self.m_per_count = rb.r_m * 2.0 * math.pi / cpr
        ini = sc.initial
        th0 = ini.theta_rad
        # odometry of the axle midpoint from the COM-point start pose (Odometry.reset)
        self.xo = ini.x_m - self.d * np.cos(th0 + self.al)
        self.yo = ini.y_m - self.d * np.sin(th0 + self.al)
        self.tho = np.full(n, th0)
        z = np.zeros(n)
        self.prev_r = np.zeros(n, dtype=np.int64)
        self.prev_l = np.zeros(n, dtype=np.int64)
        self.v_p, self.w_p, self.vdot_p, self.wdot_p = z.copy(), z.copy(), z.copy(), z.copy()
        self.u_r, self.u_l = z.copy(), z.copy()
        self.sat_prev = np.zeros(n, dtype=np.bool_)
        # wheel-speed estimator (sim.velocity): PLL state per wheel, or none
        est = sc.estimator
        bw = est.bandwidth_radps
        if isinstance(bw, np.ndarray):  # per lane (studies.tune searches it): check its extremes
            if np.shape(bw) != (n,):
                raise ConfigError("estimator.bandwidth_radps", f"shape {np.shape(bw)}", f"a float or an array of {n}")
            for extreme in (float(np.min(bw)), float(np.max(bw))):
                replace(est, bandwidth_radps=extreme).validate(inner_hz=sc.rates.inner_hz)
        else:
            est.validate(inner_hz=sc.rates.inner_hz)
        self.pll = est.kind == "pll"
        kp = 2.0 * bw
        self.pll_a = kp * self.dt
        self.pll_b = kp * kp / 4.0 * self.dt * self.dt
        self.q_r, self.q_l, self.omc_r, self.omc_l = z.copy(), z.copy(), z.copy(), z.copy()
        # eso-smc state
        self.b01, self.b02 = nominal_b0(rb)
        g = sc.gains
        self.eso = g.eso
        self.smc = g.smc
        self.eso_lin = g.eso.delta ** (1.0 - g.eso.sigma)
        self.smc_lin = g.smc.delta ** (1.0 - g.smc.sigma)
        self.x1v, self.x2v, self.x1w, self.x2w = z.copy(), z.copy(), z.copy(), z.copy()
        self.int_v, self.int_w = z.copy(), z.copy()
        self.eso_started = False
        # baseline state
        self.kp = g.baseline.kp_v_per_radps
        self.ki = g.baseline.ki_v_per_rad
        self.int_r, self.int_l = z.copy(), z.copy()

    def reset_counts(self, enc_r0: I64, enc_l0: I64) -> None:
        self.prev_r = enc_r0.copy()
        self.prev_l = enc_l0.copy()

    def step(self, k: int, enc_r: I64, enc_l: I64, ref: tuple[F64, F64, F64, F64 | float, F64 | float]) -> tuple[F64, F64]:
        n = enc_r.size
        # 1. velocity
        if k == 0:
            dc_r = np.zeros(n, dtype=np.int64)
            dc_l = dc_r
        else:
            dc_r = _delta(enc_r, self.prev_r)
            dc_l = _delta(enc_l, self.prev_l)
        self.prev_r = enc_r
        self.prev_l = enc_l
        if self.pll:  # sim.velocity.PllChannel.update, same operation order
            if k == 1:  # seeded with the first difference
                self.q_r = np.zeros(n)
                self.q_l = np.zeros(n)
                self.omc_r = dc_r.astype(np.float64)
                self.omc_l = dc_l.astype(np.float64)
            elif k >= 2:
                a, b = self.pll_a, self.pll_b
                q = self.q_r - dc_r + self.omc_r
                e = -q
                self.q_r = q + a * e
                self.omc_r = self.omc_r + b * e
                q = self.q_l - dc_l + self.omc_l
                e = -q
                self.q_l = q + a * e
                self.omc_l = self.omc_l + b * e
            om_r = self.omc_r * self.rad_per_count / self.dt
            om_l = self.omc_l * self.rad_per_count / self.dt
        else:
            om_r = np.asarray(dc_r * self.rad_per_count / self.dt, dtype=np.float64)
            om_l = np.asarray(dc_l * self.rad_per_count / self.dt, dtype=np.float64)
        v_meas = self.r * (om_r + om_l) / 2.0
        w_meas = self.r * (om_r - om_l) / (2.0 * self.b)
        # 2. odometry (midpoint rule)
        ds = self.m_per_count * (dc_r + dc_l) / 2.0
        dth = self.m_per_count * (dc_r - dc_l) / (2.0 * self.b)
        mid = self.tho + dth / 2.0
        self.xo = self.xo + ds * np.cos(mid)
        self.yo = self.yo + ds * np.sin(mid)
        self.tho = self.tho + dth
        # 3. outer loop
        if k % self.n_inner == 0:
            th = self.tho
            ph = th + self.al
            x = self.xo + self.d * np.cos(ph)
            y = self.yo + self.d * np.sin(ph)
            xr, yr, thr, v_r, w_r = ref
            c = np.cos(th)
            s = np.sin(th)
            dx = xr - x
            dy = yr - y
            e_x = c * dx + s * dy
            e_y = -s * dx + c * dy
            e_th = _wrap_pi(thr - th)
            ex = e_x + self.d * (1.0 - np.cos(e_th))
            ey = e_y - self.d * np.sin(e_th)
            kin = self.kin
            v_new = kin.k1_per_s * ex + v_r * np.cos(e_th)
            w_new = w_r + kin.k2_per_m2 * v_r * ey + kin.k3_per_m * v_r * np.sin(e_th)
            if k == 0:
                self.vdot_p = np.zeros(n)
                self.wdot_p = np.zeros(n)
            else:
                self.vdot_p = (v_new - self.v_p) / self.outer_dt
                self.wdot_p = (w_new - self.w_p) / self.outer_dt
            self.v_p = v_new
            self.w_p = w_new
        if k == 0:
            self.u_r = np.zeros(n)
            self.u_l = np.zeros(n)
            self.sat_prev = np.zeros(n, dtype=np.bool_)
            return self.u_r, self.u_l
        if self.kind == "eso-smc":
            u_r, u_l = self._eso_smc(v_meas, w_meas)
        else:
            u_r, u_l = self._baseline(om_r, om_l)
        # 6. clamp to the supply
        lim = self.lim
        sat = (u_r > lim) | (u_r < -lim) | (u_l > lim) | (u_l < -lim)
        u_r = np.clip(u_r, -lim, lim)
        u_l = np.clip(u_l, -lim, lim)
        self.sat_prev = sat
        self.u_r = u_r
        self.u_l = u_l
        return u_r, u_l

    def _eso_smc(self, v_meas: F64, w_meas: F64) -> tuple[F64, F64]:
        eg, sg, dt = self.eso, self.smc, self.dt
        # 4. ESO with the applied voltages of the last period
        if not self.eso_started:
            self.x1v = v_meas.copy()
            self.x1w = w_meas.copy()
            self.x2v = np.zeros_like(v_meas)
            self.x2w = np.zeros_like(w_meas)
            self.eso_started = True
        else:
            for ch, x1, u_prev, b0 in (
                ("v", v_meas, self.u_r + self.u_l, self.b01),
                ("w", w_meas, self.u_r - self.u_l, self.b02),
            ):
                x1hat = getattr(self, f"x1{ch}")
                x2_old = getattr(self, f"x2{ch}")
                e1 = x1hat - x1
                x1hat = x1hat + dt * (x2_old - eg.beta1_per_s * e1 + b0 * u_prev)
                x2hat = x2_old + dt * (-eg.beta2_per_s2 * _fal(e1, eg.sigma, eg.delta, self.eso_lin))
                setattr(self, f"x1{ch}", x1hat)
                setattr(self, f"x2{ch}", x2hat)
        # 5. integral SMC on the measured velocity
        sat = self.sat_prev
        lim = sg.integral_limit
        u: list[F64] = []
        for eps, xdot_p, x2hat, b0, name in (
            (self.v_p - v_meas, self.vdot_p, self.x2v, self.b01, "int_v"),
            (self.w_p - w_meas, self.wdot_p, self.x2w, self.b02, "int_w"),
        ):
            f = _fal(eps, sg.sigma, sg.delta, self.smc_lin)
            integ = getattr(self, name)
            integ = np.where(sat, integ, integ + dt * f)
            integ = np.clip(integ, -lim, lim)
            setattr(self, name, integ)
            s = eps + sg.h1 * integ
            if sg.boundary_layer > 0.0:
                sw = sg.h3_per_boundary * np.clip(s, -sg.boundary_layer, sg.boundary_layer)
            else:
                sw = sg.h3 * np.sign(s)
            u.append((xdot_p - x2hat + sg.h1 * f + sg.h2_per_s * s + sw) / b0)
        u1, u2 = u
        return (u1 + u2) / 2.0, (u1 - u2) / 2.0

    def _baseline(self, om_r: F64, om_l: F64) -> tuple[F64, F64]:
        e_r = (self.v_p + self.b * self.w_p) / self.r - om_r
        e_l = (self.v_p - self.b * self.w_p) / self.r - om_l
        sat = self.sat_prev
        self.int_r = np.where(sat, self.int_r, self.int_r + self.dt * e_r)
        self.int_l = np.where(sat, self.int_l, self.int_l + self.dt * e_l)
        return self.kp * e_r + self.ki * self.int_r, self.kp * e_l + self.ki * self.int_l

    def kill(self, lanes: B) -> None:
        """Zero the state of diverged lanes so NaN does not reach integer casts."""
        for name in ("xo", "yo", "tho", "v_p", "w_p", "vdot_p", "wdot_p", "u_r", "u_l",
                     "q_r", "q_l", "omc_r", "omc_l", "x1v", "x2v", "x1w", "x2w", "int_v", "int_w", "int_r", "int_l"):
            arr = getattr(self, name).copy()
            arr[lanes] = 0.0
            setattr(self, name, arr)


# --- engines ------------------------------------------------------------------------

ENGINES: tuple[str, ...] = ("auto", "numpy", "numba")


def numba_available() -> bool:
    from sim import batch_numba

    return batch_numba.AVAILABLE


def resolve_engine(engine: str) -> str:
    """"auto" -> numba when installed (the optional extra `fast`), else numpy."""
    if engine not in ENGINES:
        raise ConfigError("engine", engine, f"one of {', '.join(ENGINES)}")
    if engine == "auto":
        return "numba" if numba_available() else "numpy"
    if engine == "numba" and not numba_available():
        raise ConfigError("engine", engine, "numpy or auto (numba is not installed: pip install 'ddmr-hil[fast]')")
    return engine


# --- the loop -----------------------------------------------------------------------


def run_batch(
    scenario: Scenario,
    cases: LoadCases,
    *,
    controller: str = "eso-smc",
    duration_s: float | None = None,
    record: bool = False,
    progress: ProgressFn | None = None,
    params: CaseParams | None = None,
    engine: str = "auto",
) -> BatchResult:
    """Run all N cases of `cases` on `scenario` (its load replaced per case) in lockstep.

    The tick sequence is sim.closed_loop.simulate's: sample the counts at t_k, step the
    controller with the reference at t_k, then hold its voltages over [t_k, t_k + T). A
    case whose voltages or velocities become non-finite is marked diverged (the scalar
    simulator raises SimulationDiverged) and its lane is frozen; the others go on.
    `engine`: numpy (lockstep array operations), numba (sim.batch_numba, lane by lane;
    the optional extra `fast`) or auto (numba when installed); the result says which ran.
    """
    eng = resolve_engine(engine)
    cases.validate()
    params = CaseParams() if params is None else params
    params.validate(cases.n)
    if controller not in CONTROLLER_NAMES:
        raise ConfigError("controller", controller, f"one of {', '.join(CONTROLLER_NAMES)}")
    if params.load_step_s is not None and any(ev.kind == "load" for ev in scenario.events):
        raise ConfigError("params.load_step_s", "per-case load steps",
                          "none with the scenario's load events (a load event sets the load of every case)")
    if eng == "numba":  # compile or load the kernel once per process, outside the timed run
        from sim.batch_numba import warm_up

        warm_up()
    t_wall = time.perf_counter()
    dur = scenario.duration_s if duration_s is None else duration_s
    if not (math.isfinite(dur) and dur > 0.0):
        raise ConfigError("duration_s", dur, "a positive finite number of seconds")
    dt = scenario.rates.inner_dt_s
    n_ticks = max(1, round(dur / dt))
    n = cases.n
    cpr: I64 | int = scenario.drive.encoder_cpr if params.encoder_cpr is None else params.encoder_cpr
    plant = _BatchPlant(scenario, cases, params)
    refs = _BatchReference(scenario, cases, params)
    ctl = _BatchController(scenario, cases, controller, params)
    enc_r = _counts(plant.pr, cpr)
    enc_l = _counts(plant.pl, cpr)
    ctl.reset_counts(enc_r, enc_l)
    # feedback delay (sim.plant): the controller gets the counts of tick k - D (of t = 0
    # before that), from a ring of the last D_max + 1 samples per case
    delay = params.feedback_delay_ticks
    if delay is None and scenario.drive.feedback_delay_ticks:
        delay = np.full(n, scenario.drive.feedback_delay_ticks, dtype=np.int64)
    ring_r = ring_l = None
    if delay is not None and np.any(delay > 0):
        ring_len = int(delay.max()) + 1
        ring_r = np.repeat(enc_r[None, :], ring_len, axis=0)
        ring_l = np.repeat(enc_l[None, :], ring_len, axis=0)
        lanes = np.arange(n)

    # metrics window (sim.metrics.compute_metrics): t >= 5 s, or all of a shorter run
    t_last = (n_ticks - 1) * dt
    win_start = TRANSIENT_S if TRANSIENT_S <= t_last else 0.0
    sum_sq = np.zeros(n)
    n_win = 0
    max_err = np.zeros(n)
    last_above = np.full(n, -1, dtype=np.int64)
    max_u = np.zeros(n)
    sum_du = np.zeros(n)
    sum_du2 = np.zeros(n)
    n_du = 0
    u_prev_r = np.zeros(n)
    u_prev_l = np.zeros(n)
    n_sat = np.zeros(n, dtype=np.int64)
    diverged = np.zeros(n, dtype=np.bool_)
    diverged_at = np.full(n, np.nan)
    tr: dict[str, np.ndarray] = {}
    if record:
        for key in ("x", "y", "th", "v", "w", "xr", "yr", "ur", "ul"):
            tr[key] = np.zeros((n_ticks, n))
        tr["er"] = np.zeros((n_ticks, n), dtype=np.int64)
        tr["el"] = np.zeros((n_ticks, n), dtype=np.int64)
        tr["sat"] = np.zeros((n_ticks, n), dtype=np.bool_)

    if eng == "numba":
        acc = _numba_loop(plant, refs, ctl, scenario, params, delay, n_ticks, win_start, record, progress)
        sum_sq, max_err, last_above, max_u, sum_du, sum_du2, n_sat, diverged, diverged_at, tr, n_lim = acc
        k_win = np.arange(n_ticks)[np.arange(n_ticks) * dt >= win_start - 1e-12]
        n_win = int(k_win.size)
        n_du = 2 * int(np.count_nonzero(k_win >= 1))
    else:
        every = max(1, n_ticks // 100)
        vel = refs.vel
        with np.errstate(invalid="ignore", over="ignore"):
            for k in range(n_ticks):
                enc_r = _counts(plant.pr, cpr)
                enc_l = _counts(plant.pl, cpr)
                if ring_r is not None and ring_l is not None and delay is not None:
                    ring_r[k % ring_len] = enc_r
                    ring_l[k % ring_len] = enc_l
                    slot = np.maximum(k - delay, 0) % ring_len
                    enc_r = ring_r[slot, lanes]
                    enc_l = ring_l[slot, lanes]
                v_r, w_r = vel(k * dt)
                u_r, u_l = ctl.step(k, enc_r, enc_l, (refs.x, refs.y, refs.th, v_r, w_r))
                bad = ~np.isfinite(u_r + u_l + plant.v + plant.w)
                if np.any(bad & ~diverged):
                    new = bad & ~diverged
                    diverged |= new
                    diverged_at[new] = k * dt
                if np.any(bad):
                    u_r = np.where(bad, 0.0, u_r)
                    u_l = np.where(bad, 0.0, u_l)
                err = np.hypot(plant.x - refs.x, plant.y - refs.y)
                if k * dt >= win_start - 1e-12:
                    sum_sq += err * err
                    n_win += 1
                    np.maximum(max_err, err, out=max_err)
                    if k >= 1:
                        du_r = u_r - u_prev_r
                        du_l = u_l - u_prev_l
                        sum_du += np.abs(du_r) + np.abs(du_l)
                        sum_du2 += du_r * du_r + du_l * du_l
                        n_du += 2
                u_prev_r = u_r
                u_prev_l = u_l
                last_above[err >= SETTLE_THRESHOLD_M] = k
                np.maximum(max_u, np.maximum(np.abs(u_r), np.abs(u_l)), out=max_u)
                n_sat += ctl.sat_prev
                if record:
                    for key, val in (("x", plant.x), ("y", plant.y), ("th", plant.th), ("v", plant.v),
                                     ("w", plant.w), ("xr", refs.x), ("yr", refs.y), ("ur", u_r),
                                     ("ul", u_l), ("er", enc_r), ("el", enc_l), ("sat", ctl.sat_prev)):
                        tr[key][k] = val
                plant.advance(u_r, u_l, dt)
                refs.advance(k)
                if np.any(diverged):
                    _freeze(plant, ctl, diverged)
                if progress is not None and k % every == 0:
                    progress(k / n_ticks)
        if progress is not None:
            progress(1.0)

    if eng != "numba":
        n_lim = np.stack([plant.n_ilim_r, plant.n_ilim_l, plant.n_slip_r, plant.n_slip_l])
    h_sub = dt / max(1, math.ceil(dt / plant.h_default - 1e-9))  # the plant's substep (advance)
    rms = np.sqrt(sum_sq / max(1, n_win))
    settle = np.where(last_above < 0, 0.0, (last_above + 1) * dt)
    settle = np.where(last_above == n_ticks - 1, np.nan, settle)
    nan = np.full(n, np.nan)
    trace = None
    if record:
        trace = BatchTrace(
            t_s=np.arange(n_ticks, dtype=np.float64) * dt, x_m=tr["x"], y_m=tr["y"], theta_rad=tr["th"],
            v_mps=tr["v"], w_radps=tr["w"], x_ref_m=tr["xr"], y_ref_m=tr["yr"],
            enc_r=tr["er"], enc_l=tr["el"], u_r_v=tr["ur"], u_l_v=tr["ul"], saturated=tr["sat"],
        )
    return BatchResult(
        scenario=scenario, controller=controller, cases=cases, n_ticks=n_ticks, dt_s=dt,
        window_start_s=win_start,
        rms_position_error_m=np.where(diverged, nan, rms),
        max_position_error_m=np.where(diverged, nan, max_err),
        settling_time_s=np.where(diverged, nan, settle),
        max_abs_voltage_v=max_u,
        mean_abs_du_v=np.where(diverged, nan, sum_du / max(1, n_du)),
        du_rms_v=np.where(diverged, nan, np.sqrt(sum_du2 / max(1, n_du))),
        time_saturated_s=np.asarray(n_sat * dt, dtype=np.float64),
        diverged=diverged, diverged_at_s=diverged_at,
        wall_time_s=time.perf_counter() - t_wall,
        trace=trace, engine=eng,
        time_current_limited_s=np.asarray(n_lim[0:2].T * h_sub, dtype=np.float64),
        time_slipping_s=np.asarray(n_lim[2:4].T * h_sub, dtype=np.float64),
    )


def _freeze(plant: _BatchPlant, ctl: _BatchController, lanes: B) -> None:
    """Reset diverged lanes to a finite rest state (their metrics are reported as NaN)."""
    for name in ("x", "y", "th", "v", "w", "pr", "pl", "om_r", "om_l", "sdir_r", "sdir_l"):
        arr = getattr(plant, name).copy()
        arr[lanes] = 0.0
        setattr(plant, name, arr)
    plant.slip_r = plant.slip_r & ~lanes
    plant.slip_l = plant.slip_l & ~lanes
    ctl.kill(lanes)


def _numba_loop(
    plant: _BatchPlant, refs: _BatchReference, ctl: _BatchController, sc: Scenario, params: CaseParams,
    delay: I64 | None, n_ticks: int, win_start: float, record: bool, progress: ProgressFn | None,
) -> tuple[F64, F64, I64, F64, F64, F64, I64, B, F64, dict[str, np.ndarray], I64]:
    """run_batch's loop on sim.batch_numba: every per-lane value comes from the numpy
    set-up above, so both engines start from the same bits."""
    from sim import batch_numba as bn

    n = plant.cases.n

    def lane(v: F64 | float | int) -> F64:
        return np.broadcast_to(np.asarray(v, dtype=np.float64), (n,))

    spec = sc.trajectory
    traj = params.trajectory or {}
    keys = ("rf_r", "rf_l", "inv_rm", "inv_rJ", "b_minus", "b_plus", "rmun_r", "rmun_l")
    ext_keys = ("m_kg", "j_kgm2", "mb_kg", "dsa_m", "dca_m")
    # per segment (sim.events) and lane: the loaded and the unloaded dynamics, then g sin(slope)
    n_seg = len(plant.segments)
    seg_t = np.array([sg.t_s - SEGMENT_TOL_S for sg in plant.segments])
    seg_d = np.zeros((n_seg, n, 2 * bn.NDYN + 1))
    seg_s = np.zeros((n_seg, 4))  # push (long, lat), slope's downhill direction, slope on
    for si, (segm, (dl, du)) in enumerate(zip(plant.segments, plant.seg_dyn, strict=True)):
        for half, dd in ((0, dl), (bn.NDYN, du)):
            for q, key in enumerate(keys + ext_keys):
                if key in dd:
                    seg_d[si, :, half + q] = lane(dd[key])
        seg_d[si, :, 2 * bn.NDYN] = lane(plant.rb.g_mps2 * math.sin(segm.slope_rad))
        f_long, f_lat = segm.push_body_n
        seg_s[si] = (f_long, f_lat, segm.slope_dir_rad, float(segm.slope_rad != 0.0))
    eg, sg, kin = ctl.eso, ctl.smc, ctl.kin
    cols: dict[str, Any] = {
        "r": plant.r, "ir": plant.inv_r, "b": plant.b, "M1": plant.M1, "M2": plant.M2, "dg": plant.dg, "ag": plant.ag,
        "dsg": plant.dsg, "dcg": plant.dcg, "x0": plant.x, "y0": plant.y, "th0": plant.th, "v0": plant.v, "w0": plant.w,
        "load_step": plant.load_step_s, "tq_max": math.inf if plant.tq_max is None else plant.tq_max,
        "inv_iw": plant.inv_iw,
        "rx0": spec.x0_m, "ry0": spec.y0_m, "rth0": spec.theta0_rad,
        "tv": traj.get("v_mps", spec.v_mps), "tw": traj.get("w_radps", spec.w_radps),
        "tamp": traj.get("amplitude_m", spec.amplitude_m), "tperiod": traj.get("period_s", spec.period_s),
        "cr": ctl.r, "cb": ctl.b, "cal": ctl.al, "lim": ctl.lim,
        "cpr": sc.drive.encoder_cpr if params.encoder_cpr is None else params.encoder_cpr,
        "rpc": ctl.rad_per_count, "mpc": ctl.m_per_count, "xo0": ctl.xo, "yo0": ctl.yo, "tho0": ctl.tho,
        "pll_a": ctl.pll_a, "pll_b": ctl.pll_b, "b01": ctl.b01, "b02": ctl.b02,
        "beta1": eg.beta1_per_s, "beta2": eg.beta2_per_s2, "esig": eg.sigma, "edel": eg.delta,
        "elin": ctl.eso_lin, "ssig": sg.sigma, "sdel": sg.delta, "slin": ctl.smc_lin,
        "h1": sg.h1, "h2": sg.h2_per_s, "h3": sg.h3, "ilim": sg.integral_limit,
        "bl": sg.boundary_layer, "h3bl": sg.h3_per_boundary,
        "kp": ctl.kp, "ki": ctl.ki, "k1": kin.k1_per_s, "k2": kin.k2_per_m2, "k3": kin.k3_per_m,
    }
    fp = np.empty((n, len(bn.FP)))
    for j, name in enumerate(bn.FP):
        fp[:, j] = lane(cols[name])
    dt = sc.rates.inner_dt_s
    n_sub = max(1, math.ceil(dt / plant.h_default - 1e-9))
    h = dt / n_sub
    gfv = {"dt": dt, "outer_dt": ctl.outer_dt, "h": h, "hh": 0.5 * h, "h6": h / 6.0,
           "inv_eps": plant.inv_eps, "dist_amp": plant.dist_amp, "dist_om": plant.dist_om,
           "dist_t0": plant.dist_t0, "ref_h": refs.h, "win_start": win_start}
    giv = {"n_ticks": n_ticks, "n_sub": n_sub, "ref_sub": refs.sub, "n_inner": ctl.n_inner,
           "baseline": int(ctl.kind == "baseline"), "pll": int(ctl.pll),
           "traj": bn.traj_code(spec.kind), "record": int(record),
           "shared": int(not params.trajectory),
           "ilim": int(plant.tq_max is not None), "traction": int(plant.traction), "events": int(plant.events)}  # every lane the same trajectory: one reference heading
    gf = np.array([gfv[k] for k in bn.GF], dtype=np.float64)
    gi = np.array([giv[k] for k in bn.GI], dtype=np.int64)
    dly = np.zeros(n, dtype=np.int64) if delay is None else np.ascontiguousarray(delay, dtype=np.int64)
    ring = np.zeros((bn.LANE_BLOCK, 2, int(dly.max()) + 1), dtype=np.int64)  # per block lane: delayed counts
    out_f = np.zeros((bn.N_OUT_F, n))
    out_i = np.zeros((bn.N_OUT_I, n), dtype=np.int64)
    diverged = np.zeros(n, dtype=np.bool_)
    shape = (n_ticks, n) if record else (1, 1)
    rec_f = np.zeros((9, *shape))
    rec_i = np.zeros((2, *shape), dtype=np.int64)
    rec_b = np.zeros(shape, dtype=np.bool_)
    kern = bn.kernel()
    block = n if progress is None else max(1, -(-n // 50))
    if progress is not None:
        progress(0.0)
    if spec.route is not None:
        tph, tkp = spec.route.table.arrays()
    else:
        tph, tkp = bn.NO_TABLE_PHASES, bn.NO_TABLE_KAPPA
    for lo in range(0, n, block):
        hi = min(n, lo + block)
        kern(lo, hi, fp, dly, gf, gi, out_f, out_i, diverged, ring, rec_f, rec_i, rec_b, tph, tkp, seg_t, seg_d, seg_s)
        if progress is not None:
            progress(hi / n)
    tr: dict[str, np.ndarray] = {}
    if record:
        for j, key in enumerate(("x", "y", "th", "v", "w", "xr", "yr", "ur", "ul")):
            tr[key] = rec_f[j]
        tr["er"], tr["el"], tr["sat"] = rec_i[0], rec_i[1], rec_b
    return (out_f[0], out_f[1], out_i[0], out_f[2], out_f[3], out_f[5], out_i[1], diverged, out_f[4], tr, out_i[2:6])
