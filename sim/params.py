"""Parameters of the robot, the load, the controllers, the loop rates and the drive.

One frozen, keyword-only dataclass per domain; every field carries its unit in its
name. Defaults are the paper's Section 4 / Table 1 values where the paper gives one,
and documented choices where it does not (I1, I2, supply voltage, encoder model).
`validate()` raises ConfigError naming the field, the value and the allowed range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from common.errors import ConfigError
from sim.velocity import ESTIMATOR_KINDS, check_pll_bandwidth, pll_max_bandwidth_radps


def check_range(
    name: str, value: object, lo: float, hi: float, *, lo_open: bool = False, optional: bool = False
) -> None:
    """Raise ConfigError unless value is a finite number with lo <= value <= hi (lo < value if
    lo_open); None passes when `optional`. The one range check of every parameter class."""
    if optional and value is None:
        return
    none = "None or " if optional else ""
    bracket = "(" if lo_open else "["
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(name, value, f"{none}a number in {bracket}{lo}, {hi}]")
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        raise ConfigError(name, value, f"{none}a finite number in {bracket}{lo}, {hi}]")


def check_int(name: str, value: object, lo: int, hi: int) -> None:
    """Raise ConfigError unless value is an int (not a bool) with lo <= value <= hi."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(name, value, f"an integer in [{lo}, {hi}]")


def _validate_ranges(
    obj: object, prefix: str, ranges: dict[str, tuple[float, float, bool]], optional: frozenset[str] = frozenset()
) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        lo, hi, lo_open = ranges[f.name]
        check_range(f"{prefix}.{f.name}", getattr(obj, f.name), lo, hi, lo_open=lo_open, optional=f.name in optional)


_ROBOT_RANGES: dict[str, tuple[float, float, bool]] = {
    "m1_kg": (0.0, 1000.0, True),
    "mw_kg": (0.0, 100.0, True),
    "r_m": (0.0, 2.0, True),
    "b_m": (0.0, 5.0, True),
    "l_m": (0.0, 5.0, True),
    "g_mps2": (0.0, 100.0, False),
    "mu": (0.0, 1.0, False),
    "M1_nm_per_v": (0.0, 100.0, True),
    "M2_nms_per_rad": (0.0, 100.0, False),
    "I1_kgm2": (0.0, 100.0, False),
    "I2_kgm2": (0.0, 100.0, False),
    "traction_mu": (0.0, 5.0, True),
}
_ROBOT_OPTIONAL = frozenset({"traction_mu"})


@dataclass(frozen=True, kw_only=True)
class RobotParams:
    """Robot body, wheels and DC motors (paper Section 2 and 4)."""

    m1_kg: float = 3.6  # robot body mass
    mw_kg: float = 0.5  # one powered wheel's mass
    r_m: float = 0.12  # wheel radius
    b_m: float = 0.166  # half the wheel track (axle midpoint to a wheel)
    l_m: float = 0.4  # wheelbase used by the friction split (paper's F)
    g_mps2: float = 9.8
    mu: float = 0.015  # rolling friction factor [-]
    M1_nm_per_v: float = 0.64  # motor torque per volt, n2*Ka/(n1*Ra)
    M2_nms_per_rad: float = 0.96  # back-EMF torque per wheel rad/s, n2*M1*Ke/n1
    # Not given by the paper. I1: a 3.6 kg body of 0.40 m x 0.33 m, m(a^2+b^2)/12 ~ 0.08.
    I1_kgm2: float = 0.08  # body moment of inertia about P_o
    # I2: a 2 kg, 0.2 m x 0.2 m load about its own centroid, ~0.013; scenarios may override.
    I2_kgm2: float = 0.015  # load moment of inertia about its centroid
    # Wheel-ground friction coefficient: a wheel whose ground force would exceed this times
    # its normal load slips (sim.plant). None: the wheels never slip (the paper's model).
    traction_mu: float | None = None

    def validate(self, prefix: str = "robot") -> None:
        _validate_ranges(self, prefix, _ROBOT_RANGES, _ROBOT_OPTIONAL)


@dataclass(frozen=True, kw_only=True)
class LoadOffset:
    """The load: its mass and where its centroid sits relative to the axle midpoint P_o."""

    d_m: float = 0.05  # distance from P_o to the centroid
    alpha_rad: float = math.radians(30.0)  # angle of the offset from the heading
    ml_kg: float = 2.0  # load mass

    def validate(self, prefix: str = "load") -> None:
        check_range(f"{prefix}.d_m", self.d_m, 0.0, 1.0)
        check_range(f"{prefix}.alpha_rad", self.alpha_rad, -math.pi, math.pi)
        check_range(f"{prefix}.ml_kg", self.ml_kg, 0.0, 1000.0)


@dataclass(frozen=True, kw_only=True)
class EsoGains:
    """Nonlinear ESO (8)-(9), Table 1; the same gains on both channels (v and w)."""

    beta1_per_s: float = 300.0
    beta2_per_s2: float = 1000.0
    sigma: float = 0.25
    delta: float = 0.01

    def validate(self, prefix: str = "gains.eso") -> None:
        check_range(f"{prefix}.beta1_per_s", self.beta1_per_s, 0.0, 1e5, lo_open=True)
        check_range(f"{prefix}.beta2_per_s2", self.beta2_per_s2, 0.0, 1e7, lo_open=True)
        check_range(f"{prefix}.sigma", self.sigma, 0.0, 1.0, lo_open=True)
        check_range(f"{prefix}.delta", self.delta, 0.0, 10.0, lo_open=True)


@dataclass(frozen=True, kw_only=True)
class KinematicGains:
    """Backstepping kinematic controller (15), Table 1."""

    k1_per_s: float = 1.5
    k2_per_m2: float = 5.0
    k3_per_m: float = 5.0

    def validate(self, prefix: str = "gains.kinematic") -> None:
        check_range(f"{prefix}.k1_per_s", self.k1_per_s, 0.0, 1e3, lo_open=True)
        check_range(f"{prefix}.k2_per_m2", self.k2_per_m2, 0.0, 1e3, lo_open=True)
        check_range(f"{prefix}.k3_per_m", self.k3_per_m, 0.0, 1e3, lo_open=True)


@dataclass(frozen=True, kw_only=True)
class SmcGains:
    """Integral sliding-mode dynamics controller (17), Table 1, plus the anti-windup limit."""

    h1: float = 25.0
    h2_per_s: float = 25.0
    h3: float = 0.1
    sigma: float = 0.25
    delta: float = 0.05
    # Not in the paper: |integral of fal(eps)| is clamped here and not advanced while the
    # output saturates (docs/ALGORITHM.md).
    integral_limit: float = 0.5
    # Not in the paper: the boundary layer phi of the switching term. 0 keeps the paper's
    # h3 sgn(s); phi > 0 makes it h3 sat(s / phi), computed as (h3 / phi) clamp(s, -phi, phi),
    # which removes the limit cycle sgn(s) keeps up with the ESO (docs/ALGORITHM.md step 5).
    boundary_layer: float = 0.0

    @property
    def h3_per_boundary(self) -> float:
        """h3 / phi, the switching term's slope inside the boundary layer (0 without one)."""
        return self.h3 / self.boundary_layer if self.boundary_layer > 0.0 else 0.0

    def validate(self, prefix: str = "gains.smc") -> None:
        check_range(f"{prefix}.h1", self.h1, 0.0, 1e4, lo_open=True)
        check_range(f"{prefix}.h2_per_s", self.h2_per_s, 0.0, 1e4, lo_open=True)
        check_range(f"{prefix}.h3", self.h3, 0.0, 1e3)
        check_range(f"{prefix}.sigma", self.sigma, 0.0, 1.0, lo_open=True)
        check_range(f"{prefix}.delta", self.delta, 0.0, 10.0, lo_open=True)
        check_range(f"{prefix}.integral_limit", self.integral_limit, 0.0, 100.0, lo_open=True)
        check_range(f"{prefix}.boundary_layer", self.boundary_layer, 0.0, 10.0)


@dataclass(frozen=True, kw_only=True)
class BaselineGains:
    """Conventional cascade baseline: per-wheel PI velocity loop (no disturbance estimate).

    Tuned by the textbook rule, not to lose: ki/kp = 20 rad/s cancels the wheels'
    mechanical pole 2 M2 / (m r^2) ~ 20 rad/s (paper-a), kp = 3 V/(rad/s) puts the
    crossover near kp 2 M1 / (m r^2) ~ 40 rad/s; peak voltage stays comparable to
    eso-smc's with no saturation on any shipped scenario (softer 1.5/15 was 3x worse on
    figure8; 6/120 saturates at 24 V there).
    """

    kp_v_per_radps: float = 3.0
    ki_v_per_rad: float = 60.0

    def validate(self, prefix: str = "gains.baseline") -> None:
        check_range(f"{prefix}.kp_v_per_radps", self.kp_v_per_radps, 0.0, 1e3)
        check_range(f"{prefix}.ki_v_per_rad", self.ki_v_per_rad, 0.0, 1e5)


@dataclass(frozen=True, kw_only=True)
class Gains:
    eso: EsoGains = field(default_factory=EsoGains)
    kinematic: KinematicGains = field(default_factory=KinematicGains)
    smc: SmcGains = field(default_factory=SmcGains)
    baseline: BaselineGains = field(default_factory=BaselineGains)

    def validate(self, prefix: str = "gains") -> None:
        self.eso.validate(f"{prefix}.eso")
        self.kinematic.validate(f"{prefix}.kinematic")
        self.smc.validate(f"{prefix}.smc")
        self.baseline.validate(f"{prefix}.baseline")


# A scenario's `[gains] preset`: the values of every gain the file does not give.
# "paper" is Table 1 with sgn(s) (the dataclasses' defaults). "quiet" changes the SMC
# only: a boundary layer phi = 0.02 (no limit cycle with the ESO) and a wider, flatter
# fal zone (delta 0.2, h1 10: fal's slope inside the zone, h1 delta^(sigma-1), 236 -> 33
# 1/s, so the encoder's count noise reaches the voltage 7x less). docs/RESULTS.md
# measures both (`ddmr results`): the paper's tracking with a fifth of its voltage steps and
# no limit cycle; `ddmr paper` runs "paper" to reproduce Table 1.
# "gao", the default, is quiet with the ESO in Gao's bandwidth parameterisation at w0 = 150 rad/s (w0 T =
# 0.15 at 1 kHz): beta1 = 2 w0 = 300 and a linear-zone beta2 of w0^2 = 22500, the zone
# widened to delta 0.1 so that a 500 N push keeps e1 inside it (beta2 = w0^2 delta^(1 - sigma)
# = 4001). Table 1's ESO has the same small-signal bandwidth but delta 0.01: a large error
# leaves the zone, fal compresses it and x2hat builds up 4.4x slower, so the loop reaches
# the supply later than the PI does (warehouse-blocked: quiet falls behind as far as the PI,
# gao 0.74x). Gain words only: the same code in every twin (docs/RESULTS.md measures all three).
GAIN_PRESETS: dict[str, Gains] = {
    "paper": Gains(),
    "quiet": Gains(smc=SmcGains(h1=10.0, delta=0.2, boundary_layer=0.02)),
    "gao": Gains(eso=EsoGains(beta1_per_s=300.0, beta2_per_s2=4001.0, delta=0.1),
                 smc=SmcGains(h1=10.0, delta=0.2, boundary_layer=0.02)),
}
DEFAULT_GAIN_PRESET = "gao"


@dataclass(frozen=True, kw_only=True)
class Rates:
    """Loop rates. The inner rate (ESO + SMC) must be an integer multiple of the outer rate."""

    outer_hz: int = 100  # kinematic controller
    inner_hz: int = 1000  # ESO + SMC; chosen by `ddmr study rates` (README)
    plant_substeps: int = 4  # RK4 steps of the plant per inner period

    def validate(self, prefix: str = "rates") -> None:
        for name, lo, hi in (("outer_hz", 1, 10_000), ("inner_hz", 1, 100_000), ("plant_substeps", 1, 100)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ConfigError(f"{prefix}.{name}", v, f"an integer in [{lo}, {hi}]")
        if self.inner_hz % self.outer_hz != 0:
            raise ConfigError(
                f"{prefix}.inner_hz", self.inner_hz, f"an integer multiple of outer_hz = {self.outer_hz}"
            )

    @property
    def inner_dt_s(self) -> float:
        return 1.0 / self.inner_hz

    @property
    def outer_dt_s(self) -> float:
        return 1.0 / self.outer_hz

    @property
    def inner_per_outer(self) -> int:
        return self.inner_hz // self.outer_hz


MAX_FEEDBACK_DELAY_TICKS = 100


@dataclass(frozen=True, kw_only=True)
class DriveParams:
    """The motor drive board: supply limit and encoder model (not given by the paper)."""

    supply_v: float = 24.0  # wheel voltages saturate at +/- this
    # 1024-line magnetic encoder x4 quadrature x 16:1 gearbox = 65536 counts per wheel rev.
    encoder_cpr: int = 65536
    # Coulomb friction sign is smoothed as tanh(omega / this) to keep RK4 non-stiff.
    friction_smoothing_radps: float = 0.01
    # Encoder feedback reaches the controller this many inner periods late (the counts it
    # gets at t_k were sampled at t_(k-D); before t_D, the counts at t = 0). Implemented by
    # sim.plant, so the scalar loop, the batch and the HIL plant node all see it.
    feedback_delay_ticks: int = 0
    # The drive clamps each motor's current to +/- this, so the wheel torque saturates at
    # eta N Kt I_max (needs the scenario's [motor] datasheet). None: no current limit.
    current_limit_a: float | None = None

    def validate(self, prefix: str = "drive") -> None:
        check_range(f"{prefix}.supply_v", self.supply_v, 0.0, 1000.0, lo_open=True)
        v = self.encoder_cpr
        if isinstance(v, bool) or not isinstance(v, int) or not 16 <= v <= (1 << 22):
            raise ConfigError(f"{prefix}.encoder_cpr", v, f"an integer in [16, {1 << 22}]")
        check_range(
            f"{prefix}.friction_smoothing_radps", self.friction_smoothing_radps, 0.0, 10.0, lo_open=True
        )
        check_int(f"{prefix}.feedback_delay_ticks", self.feedback_delay_ticks, 0, MAX_FEEDBACK_DELAY_TICKS)
        check_range(f"{prefix}.current_limit_a", self.current_limit_a, 0.0, 1000.0, lo_open=True, optional=True)


@dataclass(frozen=True, kw_only=True)
class MotorDatasheet:
    """A wheel's DC motor and gearbox as a datasheet gives them; an alternative to M1/M2.

    Eq. (2) of the paper, tau = M1 u - M2 omega per wheel, with the armature inductance
    neglected and the gearbox (speed ratio N = motor turns per wheel turn, torque
    efficiency eta) between motor and wheel: the current is (u - Ke N omega) / Ra, the
    motor torque Kt times that, the wheel torque eta N times the motor's, so
    M1 = eta N Kt / Ra and M2 = eta N^2 Kt Ke / Ra (motor_to_m1_m2).
    """

    torque_constant_nm_per_a: float  # Kt, at the motor shaft
    back_emf_v_per_radps: float  # Ke, at the motor shaft (V per motor rad/s)
    winding_resistance_ohm: float  # Ra, terminal to terminal
    gear_ratio: float  # N: motor turns per wheel turn (1 for a direct drive)
    gear_efficiency: float = 1.0  # eta: wheel torque / (N x motor torque)

    def validate(self, prefix: str = "motor") -> None:
        check_range(f"{prefix}.torque_constant_nm_per_a", self.torque_constant_nm_per_a, 0.0, 100.0, lo_open=True)
        check_range(f"{prefix}.back_emf_v_per_radps", self.back_emf_v_per_radps, 0.0, 100.0, lo_open=True)
        check_range(f"{prefix}.winding_resistance_ohm", self.winding_resistance_ohm, 0.0, 1000.0, lo_open=True)
        check_range(f"{prefix}.gear_ratio", self.gear_ratio, 0.0, 10000.0, lo_open=True)
        check_range(f"{prefix}.gear_efficiency", self.gear_efficiency, 0.0, 1.0, lo_open=True)


def motor_torque_limit_nm(motor: MotorDatasheet, current_limit_a: float) -> float:
    """The wheel torque at the drive's current limit: eta N Kt I_max [N m]."""
    return motor.gear_efficiency * motor.gear_ratio * motor.torque_constant_nm_per_a * current_limit_a


def wheel_spin_inertia_kgm2(robot: RobotParams) -> float:
    """A wheel's moment of inertia about its axle, a uniform disc: mw r^2 / 2 [kg m^2]. Only a
    slipping wheel spins on it (sim.plant); the rotor's reflected inertia is not modelled."""
    return 0.5 * robot.mw_kg * robot.r_m * robot.r_m


def wheel_normal_loads_n(robot: RobotParams, ml_kg: float, d_m: float, alpha_rad: float,
                         g_mps2: float | None = None) -> tuple[float, float]:
    """(N_r, N_l) [N]: each powered wheel's static normal load, the split the paper's rolling
    friction uses (f = mu N): m1 + ml at the load's offset, shared between the two wheels
    and a support l_m from the axle, plus the wheel's own weight. Clipped at 0 (a wheel that
    lifts has no traction); load transfer under acceleration is not modelled. g_mps2: the
    gravity normal to the floor (g cos(angle) on a slope; default the robot's g)."""
    rb = robot
    g = rb.g_mps2 if g_mps2 is None else g_mps2
    base = (rb.m1_kg + ml_kg) * g * (rb.l_m - d_m * math.cos(alpha_rad)) / (2.0 * rb.b_m * rb.l_m)
    n_r = base * (rb.b_m - d_m * math.sin(alpha_rad)) + rb.mw_kg * g
    n_l = base * (rb.b_m + d_m * math.sin(alpha_rad)) + rb.mw_kg * g
    return max(n_r, 0.0), max(n_l, 0.0)


# RK4 on a real pole lambda is stable for h |lambda| < 2.785; kept below with a margin.
MAX_SLIP_H_LAMBDA = 2.5


def slip_min_substeps(robot: RobotParams, load: LoadOffset, drive: DriveParams, inner_hz: int) -> int:
    """The fewest plant_substeps that keep RK4 stable on a slipping wheel's speed.

    A slipping wheel obeys I_w om' = M1 u - M2 om - r f tanh(om / eps) - r mu_t N: its
    stiffest pole is lambda = (M2 + r f / eps) / I_w (f the larger rolling friction, the
    loaded or the unloaded robot's), and h lambda must stay within MAX_SLIP_H_LAMBDA."""
    f_max = 0.0
    for ml, d in ((load.ml_kg, load.d_m), (0.0, 0.0)):
        f_max = max(f_max, *(robot.mu * n for n in wheel_normal_loads_n(robot, ml, d, load.alpha_rad)))
    lam = (robot.M2_nms_per_rad + robot.r_m * f_max / drive.friction_smoothing_radps) / wheel_spin_inertia_kgm2(robot)
    return max(1, math.ceil(lam / (inner_hz * MAX_SLIP_H_LAMBDA) - 1e-12))


def motor_to_m1_m2(motor: MotorDatasheet) -> tuple[float, float]:
    """(M1 [N m/V], M2 [N m s/rad]) of eq. (2) from a datasheet motor (MotorDatasheet)."""
    m1 = motor.gear_efficiency * motor.gear_ratio * motor.torque_constant_nm_per_a / motor.winding_resistance_ohm
    return m1, m1 * motor.gear_ratio * motor.back_emf_v_per_radps


@dataclass(frozen=True, kw_only=True)
class EstimatorParams:
    """Wheel-speed estimation from the counts (sim.velocity, docs/ALGORITHM.md step 1).

    kind "pll": a tracking loop on the wheel angle, kp = 2 bw, ki = bw^2, bandwidth_radps
    at most inner_hz / 2 (forward-Euler guard kp T <= 1, checked with the rates).
    kind "count-difference": the one-tick count difference (bandwidth_radps unused).
    """

    kind: str = "pll"
    bandwidth_radps: float = 300.0

    def validate(self, prefix: str = "estimator", *, inner_hz: int | None = None) -> None:
        if self.kind not in ESTIMATOR_KINDS:
            raise ConfigError(f"{prefix}.kind", self.kind, f"one of {', '.join(ESTIMATOR_KINDS)}")
        check_range(f"{prefix}.bandwidth_radps", self.bandwidth_radps, 0.0, 1e5, lo_open=True)
        if self.kind == "pll" and inner_hz is not None:
            check_pll_bandwidth(self.bandwidth_radps, inner_hz, f"{prefix}.bandwidth_radps")

    def at_rate(self, inner_hz: int) -> EstimatorParams:
        """The same estimator with its bandwidth lowered to the guard's inner_hz / 2 where it
        exceeds it (the studies that vary the inner rate use this and report the value)."""
        hi = pll_max_bandwidth_radps(inner_hz)
        if self.kind != "pll" or self.bandwidth_radps <= hi:
            return self
        return EstimatorParams(kind=self.kind, bandwidth_radps=hi)


def nominal_b0(robot: RobotParams) -> tuple[float, float]:
    """The controllers' nominal input gains b0 = (b01, b02) in (m/s^2)/V and (rad/s^2)/V.

    From the *unloaded* robot: b01 = M1 / (r (m1 + 2 mw)), b02 = M1 b / (r (2 mw b^2 + I1)).
    u1 = u_r + u_l drives v, u2 = u_r - u_l drives w. The paper's b0 = Mc^-1 B0 carries a
    cos(alpha) factor that does not follow from eq. (3); everything the load changes
    (mass, inertia, the d sin(alpha) coupling) is left to the ESO as part of f0.
    """
    b01 = robot.M1_nm_per_v / (robot.r_m * (robot.m1_kg + 2.0 * robot.mw_kg))
    j_nom = 2.0 * robot.mw_kg * robot.b_m**2 + robot.I1_kgm2
    b02 = robot.M1_nm_per_v * robot.b_m / (robot.r_m * j_nom)
    return b01, b02
