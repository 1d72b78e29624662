"""The scenario file format as data: every section and key with unit, range, default and meaning.

One table (SECTIONS) serves three readers: docs/SCENARIOS.md is generated from it
(`python -m cli.schema_doc --write docs/SCENARIOS.md`; tests/sim/test_schema.py fails when
the file and the table differ), `ddmr scenario new` prints a template from it, and
sim.scenario uses it to say which section a misplaced key belongs to. Defaults of the
sections backed by a sim.params dataclass are read from the dataclass itself; the test
checks every range here against the dataclass's validate() and the loader by probing
both ends, so the table cannot drift from the code.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from sim.params import (
    DEFAULT_GAIN_PRESET,
    GAIN_PRESETS,
    MAX_FEEDBACK_DELAY_TICKS,
    BaselineGains,
    DriveParams,
    EsoGains,
    EstimatorParams,
    KinematicGains,
    MotorDatasheet,
    Rates,
    RobotParams,
    SmcGains,
)
from sim.route import J_MAX_DEFAULT_MPS3, ROUTE_KINDS, ROUTE_POINTS


@dataclass(frozen=True, kw_only=True)
class KeySpec:
    """One key of a scenario file."""

    key: str
    unit: str  # "-" for dimensionless, "" for strings
    lo: float | None = None  # allowed range [lo, hi] ((lo, hi] when lo_open); None: not a number
    hi: float | None = None
    lo_open: bool = False
    integer: bool = False
    hi_is_duration: bool = False  # hi is the scenario's duration_s
    choices: tuple[str, ...] = ()
    required: bool = False
    kinds: tuple[str, ...] = ()  # trajectory: the kinds that take this key (empty: all)
    meaning: str = ""
    allowed: str = ""  # the range in words when it is not a number or a choice (lists, files)
    default_text: str = ""  # the default when no dataclass gives it

    def range_text(self) -> str:
        if self.allowed:
            return self.allowed
        if self.choices:
            return "one of " + ", ".join(f'"{c}"' for c in self.choices)
        if self.lo is None:
            return "a string"
        hi = "duration_s" if self.hi_is_duration else _num(self.hi)
        if self.integer:
            return f"integer in [{_num(self.lo)}, {hi}]"
        return f"{'(' if self.lo_open else '['}{_num(self.lo)}, {hi}]"


@dataclass(frozen=True, kw_only=True)
class SectionSpec:
    name: str  # "" for the top level, else the TOML table name ("gains.eso")
    title: str
    required: bool  # the table must be present
    keys: tuple[KeySpec, ...]
    params_class: type | None = None  # defaults come from this dataclass
    note: str = ""
    array: bool = False  # an array of tables ([[name]]), one table per entry


def _num(x: float | None) -> str:
    if x is None:
        return ""
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        x = int(x)
    if isinstance(x, int) and abs(x) >= 10_000 and (x & (x - 1)) == 0:
        return f"2^{x.bit_length() - 1}"
    if isinstance(x, int) and abs(x) >= 100_000:
        return f"{x:.0e}".replace("e+0", "e").replace("e+", "e")
    return f"{x:g}"


K = KeySpec
_FIXED = ("circle", "line", "figure8")  # the kinds whose start pose the file gives

SECTIONS: tuple[SectionSpec, ...] = (
    SectionSpec(name="", title="Top level", required=True, keys=(
        K(key="name", unit="", required=True, meaning="short name; printed in every report"),
        K(key="description", unit="", required=True, meaning="one line saying what the scenario is"),
        K(key="duration_s", unit="s", lo=0.01, hi=3600.0, required=True,
          meaning="simulated time; metrics use t >= 5 s (all of a shorter run)"),
    )),
    SectionSpec(name="robot", title="Robot body, wheels and motors", required=False, params_class=RobotParams, keys=(
        K(key="m1_kg", unit="kg", lo=0.0, hi=1000.0, lo_open=True, meaning="body mass without the wheels and the load (paper m1)"),
        K(key="mw_kg", unit="kg", lo=0.0, hi=100.0, lo_open=True, meaning="mass of one powered wheel (paper mw)"),
        K(key="r_m", unit="m", lo=0.0, hi=2.0, lo_open=True, meaning="wheel radius (paper r)"),
        K(key="b_m", unit="m", lo=0.0, hi=5.0, lo_open=True,
          meaning="half the wheel track: axle midpoint P_o to one wheel's contact point (paper b)"),
        K(key="l_m", unit="m", lo=0.0, hi=5.0, lo_open=True, meaning="wheelbase used by the paper's friction split F (paper l)"),
        K(key="g_mps2", unit="m/s^2", lo=0.0, hi=100.0, meaning="gravity"),
        K(key="mu", unit="-", lo=0.0, hi=1.0, meaning="rolling friction factor (paper mu)"),
        K(key="M1_nm_per_v", unit="N m/V", lo=0.0, hi=100.0, lo_open=True,
          meaning="wheel torque per volt of eq. (2); leave out when [motor] is given"),
        K(key="M2_nms_per_rad", unit="N m s/rad", lo=0.0, hi=100.0,
          meaning="back-EMF torque per wheel rad/s of eq. (2); leave out when [motor] is given"),
        K(key="I1_kgm2", unit="kg m^2", lo=0.0, hi=100.0,
          meaning="body moment of inertia about P_o (not given by the paper; a box a x c: m1 (a^2 + c^2) / 12)"),
        K(key="I2_kgm2", unit="kg m^2", lo=0.0, hi=100.0, meaning="load moment of inertia about its own centroid"),
        K(key="traction_mu", unit="-", lo=0.0, hi=5.0, lo_open=True,
          meaning="wheel-ground friction coefficient: a wheel whose ground force would exceed this times its static "
                  "normal load slips, and its encoder then measures the spinning wheel (docs/ALGORITHM.md, the plant); "
                  "left out: the wheels never slip. A file whose rates.plant_substeps are too few for a slipping "
                  "wheel's RK4 is rejected, naming the fewest that do"),
    ), note="The controllers' nominal model uses the unloaded robot from this table (b0 below)."),
    SectionSpec(name="motor", title="Datasheet motor, instead of M1/M2", required=False,
                params_class=MotorDatasheet, keys=(
        K(key="torque_constant_nm_per_a", unit="N m/A", lo=0.0, hi=100.0, lo_open=True, required=True,
          meaning="Kt at the motor shaft"),
        K(key="back_emf_v_per_radps", unit="V s/rad", lo=0.0, hi=100.0, lo_open=True, required=True,
          meaning="Ke at the motor shaft (V per motor rad/s; V/krpm divided by 104.7)"),
        K(key="winding_resistance_ohm", unit="ohm", lo=0.0, hi=1000.0, lo_open=True, required=True,
          meaning="terminal resistance Ra"),
        K(key="gear_ratio", unit="-", lo=0.0, hi=10000.0, lo_open=True, required=True,
          meaning="N: motor turns per wheel turn (1 for a direct drive)"),
        K(key="gear_efficiency", unit="-", lo=0.0, hi=1.0, lo_open=True,
          meaning="eta: wheel torque / (N x motor torque); 1 is the paper's ideal gearbox"),
    ), note=(
        "Converted per eq. (2) of the paper with the inductance neglected: M1 = eta N Kt / Ra, "
        "M2 = eta N^2 Kt Ke / Ra. Give either this table or robot.M1_nm_per_v / "
        "robot.M2_nms_per_rad, never both. Example: the paper's M1 = 0.64, M2 = 0.96 are "
        "Kt = Ke = 0.05 (SI units make the two equal), Ra = 2.34375 ohm, N = 30, eta = 1."
    )),
    SectionSpec(name="load", title="The off-centre load", required=True, keys=(
        K(key="d_m", unit="m", lo=0.0, hi=1.0, required=True,
          meaning="distance from the axle midpoint P_o to the load's centroid (the tracked point)"),
        K(key="alpha_deg", unit="deg", lo=-180.0, hi=180.0, required=True,
          meaning="angle of that offset from the heading, counter-clockwise positive (+90: to the left)"),
        K(key="ml_kg", unit="kg", lo=0.0, hi=1000.0, required=True, meaning="load mass"),
    )),
    SectionSpec(name="initial", title="The robot's initial state", required=True, keys=(
        K(key="x_m", unit="m", lo=-1e4, hi=1e4, required=True, meaning="tracked point (load centroid) x"),
        K(key="y_m", unit="m", lo=-1e4, hi=1e4, required=True, meaning="tracked point y"),
        K(key="theta0_deg", unit="deg", lo=-360.0, hi=360.0, required=True,
          meaning="heading, counter-clockwise from +x"),
        K(key="v_mps", unit="m/s", lo=-5.0, hi=5.0, required=True, meaning="forward speed of P_o"),
        K(key="w_radps", unit="rad/s", lo=-20.0, hi=20.0, required=True, meaning="yaw rate, counter-clockwise positive"),
    )),
    SectionSpec(name="trajectory", title="The reference trajectory", required=True, keys=(
        K(key="kind", unit="", choices=("circle", "line", "figure8", "path", "timed"), required=True,
          meaning="circle: constant v, w; line: constant v; figure8: a Gerono lemniscate; "
                  "path: waypoints with blended corners, timed within the limits; timed: a t_s,x_m,y_m file"),
        K(key="x0_m", unit="m", lo=-1e4, hi=1e4, required=True, kinds=_FIXED,
          meaning="reference robot's start x (its tracked point)"),
        K(key="y0_m", unit="m", lo=-1e4, hi=1e4, required=True, kinds=_FIXED, meaning="reference robot's start y"),
        K(key="theta0_deg", unit="deg", lo=-360.0, hi=360.0, required=True, kinds=_FIXED,
          meaning="reference start heading (figure8: rotates the figure; its tangent at t = 0 is 45 deg)"),
        K(key="v_mps", unit="m/s", lo=0.01, hi=5.0, required=True, kinds=("circle", "line"),
          meaning="reference forward speed"),
        K(key="w_radps", unit="rad/s", lo=-20.0, hi=20.0, required=True, kinds=("circle",),
          meaning="reference yaw rate (radius v / w; positive turns left)"),
        K(key="amplitude_m", unit="m", lo=0.1, hi=100.0, required=True, kinds=("figure8",),
          meaning="A: the figure spans 2 A by A"),
        K(key="period_s", unit="s", lo=1.0, hi=3600.0, required=True, kinds=("figure8",),
          meaning="time for one figure-eight"),
        K(key="points_m", unit="m", kinds=("path",),
          allowed="2 to 1000 [x, y] pairs, each in [-1e4, 1e4]", default_text="points_m or file",
          meaning="the waypoints, in order; the start heading is the first leg's; give this or file"),
        K(key="file", unit="", kinds=ROUTE_KINDS, allowed="a CSV file, relative to the scenario file",
          default_text="path: points_m or file; timed: required",
          meaning="path: rows x_m,y_m (the waypoints); timed: rows t_s,x_m,y_m (first t_s = 0, increasing); "
                  "an optional header line, # comments"),
        K(key="v_max_mps", unit="m/s", lo=0.01, hi=5.0, required=True, kinds=ROUTE_KINDS,
          meaning="top speed of the route point"),
        K(key="a_max_mps2", unit="m/s^2", lo=0.01, hi=20.0, required=True, kinds=ROUTE_KINDS,
          meaning="top tangential acceleration (and deceleration)"),
        K(key="j_max_mps3", unit="m/s^3", lo=0.01, hi=1000.0, kinds=("path",), default_text=f"{J_MAX_DEFAULT_MPS3:g}",
          meaning="top jerk of the speed profile"),
        K(key="a_lat_max_mps2", unit="m/s^2", lo=0.01, hi=20.0, required=True, kinds=ROUTE_KINDS,
          meaning="top lateral acceleration v^2 |kappa|"),
        K(key="w_max_radps", unit="rad/s", lo=0.01, hi=20.0, required=True, kinds=ROUTE_KINDS,
          meaning="top yaw rate v |kappa|"),
        K(key="corner_radius_m", unit="m", lo=0.01, hi=100.0, required=True, kinds=("path",),
          meaning="radius of each corner's arc (between its two clothoids); the blend may use half of each leg"),
        K(key="route_point", unit="", choices=ROUTE_POINTS, kinds=ROUTE_KINDS, default_text='"axle"',
          meaning="axle: the waypoints are for the axle midpoint P_o; load: for the tracked point "
                  "(needs d cos(alpha) >= 0.02 m, the load ahead of the axle)"),
    ), note=("Each kind takes only its own keys; the reference robot has the scenario's d and alpha. "
             "path and timed take their start pose from the route (see \"Routes\" below).")),
    SectionSpec(name="gains", title="Gain preset", required=False, keys=(
        K(key="preset", unit="", choices=tuple(GAIN_PRESETS), default_text=f'"{DEFAULT_GAIN_PRESET}"',
          meaning="whose values the gains this file leaves out take: paper is Table 1 with sgn(s); quiet "
                  "changes only gains.smc (boundary_layer 0.02, delta 0.2, h1 10: no limit cycle and less "
                  "chatter); gao is quiet with the ESO in Gao's bandwidth form at w0 150 rad/s (beta2 4001, "
                  "delta 0.1: a large disturbance stays in fal's linear zone and is taken up faster; "
                  "docs/RESULTS.md, `ddmr results`, measures all three)"),
    ), note="The gains.* tables below override the preset key by key."),
    SectionSpec(name="gains.eso", title="Extended state observer (8)-(9)", required=False, params_class=EsoGains, keys=(
        K(key="beta1_per_s", unit="1/s", lo=0.0, hi=1e5, lo_open=True, meaning="observer gain on the velocity error"),
        K(key="beta2_per_s2", unit="1/s^2", lo=0.0, hi=1e7, lo_open=True, meaning="observer gain of the disturbance estimate"),
        K(key="sigma", unit="-", lo=0.0, hi=1.0, lo_open=True, meaning="fal exponent (0 < sigma < 1; the fixed-point firmware takes only 0.25)"),
        K(key="delta", unit="m/s", lo=0.0, hi=10.0, lo_open=True,
          meaning="fal's linear zone half-width (rad/s on the w channel: one value for both)"),
    ), note="Defaults of all gains.* tables are the preset's: the paper's Table 1, tuned for the paper's robot, with gao's ESO and SMC changes by default; `ddmr tune` retunes them for yours."),
    SectionSpec(name="gains.kinematic", title="Backstepping kinematic controller (15)", required=False,
                params_class=KinematicGains, keys=(
        K(key="k1_per_s", unit="1/s", lo=0.0, hi=1e3, lo_open=True, meaning="along-track error gain"),
        K(key="k2_per_m2", unit="1/m^2", lo=0.0, hi=1e3, lo_open=True, meaning="cross-track error gain"),
        K(key="k3_per_m", unit="1/m", lo=0.0, hi=1e3, lo_open=True, meaning="heading error gain"),
    )),
    SectionSpec(name="gains.smc", title="Integral sliding-mode controller (17)", required=False, params_class=SmcGains, keys=(
        K(key="h1", unit="-", lo=0.0, hi=1e4, lo_open=True, meaning="weight of the integral in the sliding variable"),
        K(key="h2_per_s", unit="1/s", lo=0.0, hi=1e4, lo_open=True, meaning="proportional reaching gain"),
        K(key="h3", unit="m/s^2", lo=0.0, hi=1e3, meaning="switching gain of sgn(s) (of sat(s / boundary_layer) with a boundary layer)"),
        K(key="sigma", unit="-", lo=0.0, hi=1.0, lo_open=True, meaning="fal exponent (the fixed-point firmware takes only 0.25)"),
        K(key="delta", unit="m/s", lo=0.0, hi=10.0, lo_open=True,
          meaning="fal's linear zone half-width (rad/s on the w channel: one value for both)"),
        K(key="integral_limit", unit="m", lo=0.0, hi=100.0, lo_open=True,
          meaning="anti-windup clamp of the integral of fal(eps) (not in the paper)"),
        K(key="boundary_layer", unit="m/s", lo=0.0, hi=10.0,
          meaning="boundary layer phi of the switching term (not in the paper): 0 is the paper's h3 sgn(s), "
                  "phi > 0 is h3 sat(s / phi), which removes sgn's limit cycle with the ESO (docs/ALGORITHM.md "
                  "step 5); rad/s on the w channel; the fixed point needs phi >= h3 / 1024"),
    )),
    SectionSpec(name="gains.baseline", title="Baseline PI wheel-velocity loop", required=False,
                params_class=BaselineGains, keys=(
        K(key="kp_v_per_radps", unit="V s/rad", lo=0.0, hi=1e3, meaning="proportional gain per wheel"),
        K(key="ki_v_per_rad", unit="V/rad", lo=0.0, hi=1e5, meaning="integral gain per wheel"),
    )),
    SectionSpec(name="rates", title="Loop rates", required=False, params_class=Rates, keys=(
        K(key="outer_hz", unit="Hz", lo=1, hi=10_000, integer=True, meaning="kinematic controller rate"),
        K(key="inner_hz", unit="Hz", lo=1, hi=100_000, integer=True,
          meaning="ESO + SMC rate, an integer multiple of outer_hz; `ddmr scenario check` says what the encoder calls for"),
        K(key="plant_substeps", unit="-", lo=1, hi=100, integer=True, meaning="RK4 steps of the simulated plant per inner period"),
    )),
    SectionSpec(name="drive", title="Motor drive board", required=False, params_class=DriveParams, keys=(
        K(key="supply_v", unit="V", lo=0.0, hi=1000.0, lo_open=True,
          meaning="wheel voltages saturate at +/- this; the drive rejects commands above 1.05 x this"),
        K(key="encoder_cpr", unit="counts/rev", lo=16, hi=1 << 22, integer=True,
          meaning="encoder counts per wheel revolution (after quadrature and gearbox)"),
        K(key="friction_smoothing_radps", unit="rad/s", lo=0.0, hi=10.0, lo_open=True,
          meaning="simulated Coulomb friction sign is tanh(omega / this)"),
        K(key="feedback_delay_ticks", unit="ticks", lo=0, hi=MAX_FEEDBACK_DELAY_TICKS, integer=True,
          meaning="simulated transport delay: the controller sees the counts sampled this many inner ticks ago"),
        K(key="current_limit_a", unit="A", lo=0.0, hi=1000.0, lo_open=True,
          meaning="the drive clamps each motor's current to +/- this, so the wheel torque saturates at "
                  "eta N Kt I_max (docs/ALGORITHM.md, the plant); needs [motor]; left out: no current limit"),
    )),
    SectionSpec(name="estimator", title="Wheel-speed estimator", required=False, params_class=EstimatorParams, keys=(
        K(key="kind", unit="", choices=("pll", "count-difference"),
          meaning="pll: a tracking loop on each wheel angle (kp = 2 bw, ki = bw^2); count-difference: one-tick count differences"),
        K(key="bandwidth_radps", unit="rad/s", lo=0.0, hi=1e5, lo_open=True,
          meaning="the PLL's bandwidth bw; at most inner_hz / 2 (forward-Euler guard kp T <= 1); unused by count-difference"),
    ), note="Both controllers take their wheel speeds from this estimator (docs/ALGORITHM.md step 1)."),
    SectionSpec(name="load_step", title="Load placed on the moving robot", required=False, keys=(
        K(key="t_s", unit="s", lo=0.0, hi=0.0, hi_is_duration=True, required=True,
          meaning="time the load is placed; before it the robot runs unloaded"),
    )),
    SectionSpec(name="disturbance", title="Wheel torque disturbance", required=False, keys=(
        K(key="kind", unit="", choices=("wheel-torque-sine",), required=True,
          meaning="tau_r = A sin(2 pi f t'), tau_l = A sin(4 pi f t'), t' = t - start_s, opposing the motors"),
        K(key="amplitude_nm", unit="N m", lo=0.0, hi=100.0, required=True, meaning="A, at each wheel"),
        K(key="frequency_hz", unit="Hz", lo=0.0, hi=1000.0, required=True, meaning="f"),
        K(key="start_s", unit="s", lo=0.0, hi=0.0, hi_is_duration=True, required=True, meaning="t at which it starts"),
    )),
)

_EV_ALL = ("load", "push", "slope", "friction")
SECTIONS = (*SECTIONS, SectionSpec(
    name="events", title="Disturbance events", required=False, array=True, keys=(
        K(key="t_s", unit="s", lo=0.0, hi=0.0, hi_is_duration=True, required=True,
          meaning="time of the event; the events in time order (equal times allowed)"),
        K(key="kind", unit="", choices=_EV_ALL, required=True,
          meaning="load: the tote is picked up or dropped; push: an external force for a while; slope: the floor "
                  "tilts (a ramp); friction: the floor's rolling friction (and traction) changes (a wet patch)"),
        K(key="ml_kg", unit="kg", lo=0.0, hi=1000.0, required=True, kinds=("load",),
          meaning="the load's mass from t_s on (0: dropped)"),
        K(key="d_m", unit="m", lo=0.0, hi=1.0, required=True, kinds=("load",),
          meaning="its centroid's distance from P_o (the COM point of the dynamics; the tracked point stays [load]'s)"),
        K(key="alpha_deg", unit="deg", lo=-180.0, hi=180.0, required=True, kinds=("load",),
          meaning="that offset's angle from the heading, counter-clockwise"),
        K(key="force_n", unit="N", lo=0.0, hi=10000.0, required=True, kinds=("push",),
          meaning="the push's force, on the COM point (P_o when unloaded)"),
        K(key="direction_deg", unit="deg", lo=-180.0, hi=180.0, required=True, kinds=("push", "slope"),
          meaning="push: the force's direction from the heading, body frame (0 pushes forward, +90 to the left); "
                  "slope: the downhill direction in the world frame, counter-clockwise from +x"),
        K(key="duration_s", unit="s", lo=0.001, hi=60.0, required=True, kinds=("push",),
          meaning="how long the push lasts; pushes do not overlap"),
        K(key="angle_deg", unit="deg", lo=0.0, hi=30.0, required=True, kinds=("slope",),
          meaning="the floor's tilt from t_s on (0: level again), until the next slope event"),
        K(key="mu", unit="-", lo=0.0, hi=1.0, required=True, kinds=("friction",),
          meaning="the rolling friction factor (robot.mu) from t_s on"),
        K(key="traction_mu", unit="-", lo=0.0, hi=5.0, lo_open=True, kinds=("friction",),
          default_text="unchanged",
          meaning="the wheel-ground traction coefficient (robot.traction_mu) from t_s on; turns the slip model on "
                  "when the robot had none (rates.plant_substeps is checked as for robot.traction_mu)"),
    ), note=("One `[[events]]` table per event, each taking only its kind's keys; every value is absolute (not a "
             "change) and holds until the next event of its kind. See \"Disturbance events\" below for what the "
             "plant does and which point is tracked."),
),)

_ROBOT = next(s for s in SECTIONS if s.name == "robot")
SECTIONS = (*SECTIONS, SectionSpec(
    name="plant_robot", title="The plant's true robot, when it differs from [robot]", required=False,
    params_class=RobotParams, keys=_ROBOT.keys,
    note="Keys as [robot]; a key left out keeps [robot]'s value (the defaults below are [robot]'s defaults). "
         "The plant simulates this robot while the controllers keep [robot] as their nominal model; "
         "`ddmr montecarlo` writes it for its worst samples.",
))

SECTION_NAMES: tuple[str, ...] = tuple(s.name for s in SECTIONS if s.name)
ANGLE_KEYS: frozenset[str] = frozenset({"alpha_deg", "theta0_deg"})


def section(name: str) -> SectionSpec:
    for s in SECTIONS:
        if s.name == name:
            return s
    raise KeyError(name)


def sections_of_key(key: str) -> list[str]:
    """The sections (TOML table names, "" for the top level) that take `key`."""
    return [s.name for s in SECTIONS if any(k.key == key for k in s.keys)]


def default_of(sec: SectionSpec, key: KeySpec, *, preset: str = DEFAULT_GAIN_PRESET) -> object:
    """The default of a key (None if the key is required or has none): a gains.* key's is the
    gain preset's (a file without `[gains] preset` takes DEFAULT_GAIN_PRESET's), any other's
    its dataclass default."""
    if sec.params_class is None:
        return None
    group = sec.name.removeprefix("gains.") if sec.name.startswith("gains.") else None
    if group is not None and hasattr(GAIN_PRESETS[preset], group):
        return getattr(getattr(GAIN_PRESETS[preset], group), key.key)
    for f in dataclasses.fields(sec.params_class):
        if f.name == key.key and f.default is not dataclasses.MISSING:
            return f.default
    return None


def _fmt_default(v: object) -> str:
    if v is None:
        return "off"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def markdown() -> str:
    """docs/SCENARIOS.md."""
    out = [
        "# Scenario files",
        "",
        "<!-- Generated by `python -m cli.schema_doc --write docs/SCENARIOS.md` from sim/schema.py;",
        "tests/sim/test_schema.py fails if this file, the table or the loader disagree. -->",
        "",
        "A scenario is one TOML file: the robot, its load, the controller's gains, the loop",
        "rates, the drive and the trajectory. `ddmr scenario new [--from NAME] > my.toml` prints",
        "a template with every key below and its current value; `ddmr scenario check my.toml`",
        "validates it and prints what the robot can do against what the trajectory demands.",
        "Every command that takes `--scenario` takes a shipped name (`paper-a`, ...) or a path.",
        "",
        "Rules: a key left out of an optional section keeps the default below; a section marked",
        "required must be present with all its required keys. Angles are degrees in the file",
        "(`*_deg`). A misspelt key gets a \"did you mean\", a key in the wrong section is told its",
        "section, and any bad value gets one line naming `file:section.key`, the value and the",
        "allowed range (exit 2).",
        "",
        "## Sign conventions",
        "",
        "- World frame: x, y in metres; angles counter-clockwise from +x; yaw rate w > 0 turns left.",
        "- Positive wheel voltage drives that wheel forward; both wheels positive drive the robot",
        "  forward. `u_r > u_l` turns it left (counter-clockwise).",
        "- Each encoder counts up while its wheel turns forward (the direction that moves the",
        "  robot forward), as a wrapping counter; `encoder_cpr` counts per wheel turn. The counter",
        "  is 24 bits wide in the simulators and the controller (uint24, sim.encoder); on the bus",
        "  EncoderFeedback carries its low 16 bits (`enc_r`, `enc_l`: 16-bit fields, PROTOCOL.md),",
        "  which the controller node unwraps by wrap-safe difference: right while a wheel turns",
        "  less than 32768 counts between two accepted frames.",
        "- The load's `alpha_deg` is measured from the heading, counter-clockwise positive: 0 puts",
        "  the load ahead of the axle, +90 to the left, -90 to the right, +/-180 behind.",
        "- The tracked point is the load's centroid (the paper's COM point), offset d at alpha",
        "  from the axle midpoint P_o; `initial` and `trajectory` positions are of that point.",
        "",
    ]
    for sec in SECTIONS:
        head = "Top level keys" if not sec.name else f"`[{sec.name}]` - {sec.title}"
        if sec.array:
            head = f"`[[{sec.name}]]` - {sec.title}"
        req = "required" if sec.required else "optional"
        out += [f"## {head}", "", f"Section {req}." if sec.name else "All required.", ""]
        if sec.note:
            out += [sec.note, ""]
        kinds_col = any(k.kinds for k in sec.keys)
        hdr = "| key | unit | range | default | meaning |"
        sep = "|---|---|---|---|---|"
        if kinds_col:
            hdr = "| key | kinds | unit | range | default | meaning |"
            sep = "|---|---|---|---|---|---|"
        out += [hdr, sep]
        for k in sec.keys:
            dflt = _fmt_default(default_of(sec, k)) if not k.required else "required"
            paper = default_of(sec, k, preset="paper")
            if sec.name.startswith("gains.") and paper != default_of(sec, k):
                dflt += f" (paper preset: {_fmt_default(paper)})"
            if k.default_text and not k.required:
                dflt = k.default_text
            unit = k.unit if k.unit else "-"
            cells = [f"`{k.key}`"]
            if kinds_col:
                cells.append(", ".join(k.kinds) if k.kinds else "all")
            cells += [unit, k.range_text(), dflt, k.meaning]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    out += [
        "## What `ddmr scenario check` derives",
        "",
        "- nominal b0 = (b01, b02), the controllers' input gains from the unloaded robot:",
        "  b01 = M1 / (r (m1 + 2 mw)), b02 = M1 b / (r (2 mw b^2 + I1)).",
        "- top wheel speed at the supply: the no-load steady state M1 supply_v / M2 [rad/s];",
        "  top acceleration: the stall torque at the supply on the loaded mass,",
        "  2 M1 supply_v / (r m) [m/s^2].",
        "- demand: the reference's wheel speeds (v +/- b w) / r, and the voltage the loaded",
        "  plant needs to follow it exactly (inverse dynamics of eq. (3) + (2) with friction).",
        "- feasibility: infeasible when that voltage exceeds the supply, or the demanded",
        "  wheel speed exceeds the top wheel speed.",
        "- limits: the motor current of that inverse dynamics, (M1 u - M2 omega) / (eta N Kt)",
        "  (with `[motor]`), and the ground force each wheel needs, its torque net of rolling",
        "  friction over r, as a multiple of the wheel's static normal load. A warning names the",
        "  wheel and the first time where the current exceeds `drive.current_limit_a` or the",
        "  force exceeds `robot.traction_mu` times the normal load (the verdict stays feasible:",
        "  the plant then clamps the torque or lets the wheel slip).",
        "- the inner rate the encoder calls for: the scenario's own `rates.inner_hz` if one",
        "  count per inner period is at most 30 mm/s at the rim (r 2 pi inner_hz / encoder_cpr)",
        "  and beta1 / inner_hz <= 1.5, else the highest of 200, 500, 1000, 2000 Hz that is.",
        "  The 30 mm/s comes from `ddmr study rates` on paper-a with velocity from count",
        "  differences (`[estimator] kind = \"count-difference\"`: steps up to 23 mm/s tracked",
        "  within 0.32 mm, 37 mm/s and coarser 1.2 mm and worse); check your robot with",
        "  `ddmr study rates --scenario FILE --cpr N --inner-hz 200 500 1000`.",
        "",
        "Warnings (one `warning:` line each in `ddmr scenario check`, `ddmr sim` and",
        "`ddmr hil run`, and the `warnings` list of their JSON): an infeasible trajectory, less",
        "than 20 % voltage headroom, a poor encoder/rate pairing, a reference over the current",
        "limit or the traction, and (runs only) more than 1 % of the metrics window at the",
        "voltage limit and (`ddmr sim`) any time at the current limit or slipping. `ddmr scenario check` exits 1 when the",
        "trajectory is infeasible, 2 when the file is invalid.",
        "",
        "## Routes: `kind = \"path\"` and `kind = \"timed\"`",
        "",
        "A route becomes what every other kind is: the reference robot's start pose and its inputs",
        "(v_r(t), w_r(t)), here a table of polynomial phases built when the file loads",
        "(sim/route.py). Every command that takes a scenario runs it (`ddmr sim`, `compare`, `hil run`",
        "lockstep and realtime, `sweep`, `montecarlo`, `tune`, both batch engines); the firmware",
        "receives the reference samples as for any kind (docs/ALGORITHM.md).",
        "",
        "- Geometry: straight legs between the waypoints; each corner a clothoid - arc - clothoid",
        "  blend (curvature continuous, piecewise linear in arc length), the arc of radius",
        "  `corner_radius_m`, the two clothoids taking half the turn. A blend may use at most half of",
        "  each leg it shares: one that needs more is an error naming the waypoint, the length it",
        "  needs and the length available. A corner sharper than 170 deg is refused; a U-turn is",
        "  two 90-degree corners a short leg apart (at R = 0.3 m a 90-degree blend needs 0.425 m",
        "  of each leg, so the short leg must be at least 0.85 m).",
        "- Speed: each straight is capped at `v_max_mps`, each whole corner at its arc's",
        "  min(v_max, sqrt(a_lat_max R), w_max R), which bounds v^2 |kappa| and v |kappa| on its",
        "  clothoids too. Speed changes are jerk-limited S-curves (|jerk| <= `j_max_mps3`,",
        "  |a| <= `a_max_mps2`) that start and end at a = 0, so v(t) and a(t) are continuous; a",
        "  forward and a backward pass set the speeds at the piece boundaries (rest at both ends),",
        "  then each piece runs at the highest speed that fits. w_r = kappa(s(t)) v_r(t). The",
        "  profile is not time-optimal (it holds the corner cap over the whole corner).",
        "- After the route the reference robot rests at the end pose (v_r = w_r = 0);",
        "  `ddmr scenario check` warns when `duration_s` ends the run before the route does.",
        "- Reverse segments (backing into a bay) are not supported: a route runs forward (v_r >= 0).",
        "- `kind = \"timed\"`: rows `t_s,x_m,y_m` (first t_s = 0, strictly increasing; an optional",
        "  header line). Velocities come from a natural cubic spline through the rows in time",
        "  (v = |p'|, w = (p' x p'') / |p'|^2, heading held below 1 mm/s); speed, tangential and",
        "  lateral acceleration and yaw rate are checked against the limits at every row and three",
        "  points between rows, and a violation names the file's row and the limit. Between 5 ms",
        "  samples of the spline, (v, w) is linear. The start heading is that of the first",
        "  displacement; the reference stops at the last row (end the file at rest).",
        "- In a batch run over other loads (`ddmr sweep`), every lane's reference robot starts from",
        "  the scenario's start pose, as for every kind: a lane whose d, alpha differ from the",
        "  file's drives the same route translated by the difference of the two offsets.",
        "  `ddmr montecarlo`'s `trajectory.speed_scale` takes no route (vary the limits in the file).",
        "",
        "`route_point` says which point of the robot the waypoints are for:",
        "",
        "```",
        "  route_point = \"axle\" (default)            route_point = \"load\"",
        "  (warehouse-aisle: alpha = 180 deg)          (needs the load ahead: alpha = 0 here)",
        "",
        "            ^ route                                     ^ route",
        "            |                                           |",
        "            o  P_o (axle midpoint) on it                @  tracked point (load) on it",
        "           /   heading along the route                 /   heading along the route",
        "          @    tracked point, d behind:               o    P_o, d behind it:",
        "   ------'     inside the turn, on the legs    ------'     inside the turn, on the legs",
        "",
        "   o = P_o, the axle midpoint    @ = the tracked point (the load's centroid)",
        "```",
        "",
        "- `axle`: the reference robot's axle midpoint P_o drives the blended path as a unicycle;",
        "  its tracked point (the load's centroid, the point the controller tracks) starts at",
        "  P_o + d (cos(theta + alpha), sin(theta + alpha)), the offset of the robot's own S(q).",
        "- `load`: the tracked point drives the path, and the reference robot's (v, w) come from",
        "  inverting the offset point's kinematics: w = (-sin theta x' + cos theta y') / (d cos alpha),",
        "  v = cos theta x' + sin theta y' + w d sin alpha, the heading integrated from the first",
        "  leg's direction (RK4, then (v, w) sampled every 5 ms). The heading's zero dynamics are",
        "  stable only with the load ahead of the axle going forward: `load` needs",
        "  d cos(alpha) >= 0.02 m and is refused otherwise (behind the axle they diverge; near the",
        "  axle line w has no bound).",
        "",
        "Why not a library: toppra parameterises a path time-optimally under velocity and",
        "acceleration constraints, but takes no jerk limit (its authors suggest smoothing the",
        "profile afterwards) and brings a solver stack; ruckig is jerk-limited and time-optimal",
        "for state-to-state motion of independent axes, but knows no path curvature (a per-axis",
        "x, y trajectory would cut corners by its own rule, not a stated radius), and its",
        "intermediate waypoints are in its paid edition. The route needs a curvature-continuous",
        "path of a stated radius and a speed profile whose lateral acceleration and yaw rate",
        "follow from that curvature, evaluated exactly and identically by three engines: a",
        "phase table of a few dozen rows does that with no dependency.",
        "",
        "`sim/scenarios/warehouse-aisle.toml`: the 14 kg tote robot (r 0.075 m, half-track 0.18 m,",
        "Kt = Ke = 0.0369, Ra 0.61 ohm, 19:1, 38,912 counts/rev, 24 V, a 6 kg tote 0.08 m behind the",
        "axle) down a 5 m aisle, a U-turn (two 90-degree corners 1 m apart), 3 m back and a right",
        "turn into a bay; waypoints for the axle, v_max 0.8 m/s, a_max 0.5 m/s^2, j_max 1 m/s^3,",
        "a_lat_max 0.3 m/s^2, w_max 1 rad/s, corner radius 0.3 m. `ddmr scenario check",
        "warehouse-aisle`: 10.07 m in 21.32 s, peak 0.8 m/s, 0.5 m/s^2, curvature 3.33 1/m, yaw",
        "rate 1.0 rad/s, 7.62 V of the 24 V supply. `ddmr sim --scenario warehouse-aisle",
        "--controller C` (t >= 5 s, the default gains: the gao preset):",
        "",
        "| controller | position RMS [mm] | max [mm] | peak [V] | mean abs du [V] | time at the limit [s] |",
        "|---|---:|---:|---:|---:|---:|",
        "| eso-smc | 0.243 | 0.443 | 7.7 | 0.017 | 0 |",
        "| baseline | 1.438 | 2.674 | 7.7 | 0.021 | 0 |",
        "",
        "`ddmr compare --scenario warehouse-aisle` passes: fixed-point vs float max position",
        "deviation 0.0057 mm, tracking RMS 0.2431 (fixed) vs 0.2430 mm (float), no overflow.",
        "",
        "## Disturbance events: `[[events]]`",
        "",
        "Each `[[events]]` table is one disturbance from `t_s` on; docs/ALGORITHM.md (the plant's",
        "events) gives the equations. In short:",
        "",
        "- `load`: the load becomes (`ml_kg`, `d_m`, `alpha_deg`) in one step (a tote picked up or",
        "  dropped). The *tracked point* stays `[load]`'s (d, alpha) point: the reference and the",
        "  controllers are unchanged, and the COM moves relative to it. Start empty with a load",
        "  event at t = 0 with `ml_kg = 0.0, d_m = 0.0`. A file with `[load_step]` takes no load event.",
        "- `push`: `force_n` at `direction_deg` from the heading (body frame: 0 pushes forward, +90",
        "  to the left) for `duration_s`, through the COM point (the body and load's centre of",
        "  mass; P_o when unloaded). A sideways push through P_o is taken by the wheels; with the",
        "  COM off the axle it also turns the robot. Pushes do not overlap.",
        "- `slope`: the floor tilts by `angle_deg`, downhill towards `direction_deg` in the world",
        "  frame (counter-clockwise from +x): g sin(angle) along the floor on every mass, and the",
        "  normal loads (rolling friction, traction) times cos(angle). `angle_deg = 0` is level again.",
        "- `friction`: `mu` (robot.mu) from t_s on, and `traction_mu` when given (a wet patch).",
        "",
        "Every command that runs a scenario runs its events: `ddmr sim`, `compare`, `hil run`",
        "(the drive emulator runs sim.plant), `sweep`, `montecarlo`, `tune` and both batch engines",
        "(the same events in every lane). `ddmr scenario check` lists them (its feasibility",
        "figures are for the trajectory without them), the plots mark them, and `ddmr sim`",
        "reports per event (`events` in summary.json, docs/OUTPUTS.md): the peak position error",
        "in the event's window (to the next event, at most 5 s), the time until the error stays",
        "within 1 cm and within 1 mm, and the integral of the error over the 2 s after it.",
        "",
        "Three shipped scenarios put the warehouse-aisle tote robot (above) on short routes:",
        "`warehouse-pickup` (sets off empty, the 6 kg tote goes on at 3 s at 0.8 m/s, a left turn",
        "at the end of a 4 m straight), `warehouse-push` (a 6 m straight: 150 N from the left for",
        "0.2 s at 3 s, 100 N against it for 1 s at 6 s) and `warehouse-ramp` (the same straight, a",
        "5 deg climb from 2.5 s, level again at 6 s). Measured with the default gains (gao) and the",
        "baseline's defaults, `ddmr sim --scenario NAME --controller C --json` (`events[]`); the",
        "\"calm\" columns are the same windows of the run without those events (the pick-up's",
        "calm run stays empty), so the difference is the event's:",
        "",
        "| scenario, event | controller | peak [mm] | calm peak [mm] | within 1 mm after [s] | calm [s] | integral 2 s [mm s] | calm [mm s] |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
        "| pickup, 6 kg at 3 s | eso-smc | 0.399 | 0.396 | 0 | 0 | 0.092 | 0.091 |",
        "| pickup, 6 kg at 3 s | baseline | 2.377 | 2.360 | never (in 5 s) | never | 0.539 | 0.486 |",
        "| push, 150 N sideways at 3 s | eso-smc | 0.528 | 0.123 | 0 | 0 | 0.162 | 0.086 |",
        "| push, 150 N sideways at 3 s | baseline | 1.888 | 0.519 | 0.487 | 0 | 1.057 | 0.316 |",
        "| push, 100 N against at 6 s | eso-smc | 1.328 | 0.495 | 1.064 | 0 | 0.289 | 0.020 |",
        "| push, 100 N against at 6 s | baseline | 3.403 | 2.942 | 4.183 | 4.165 | 3.860 | 0.200 |",
        "| ramp, 5 deg climb at 2.5 s | eso-smc | 0.249 | 0.249 | 0 | 0 | 0.168 | 0.168 |",
        "| ramp, 5 deg climb at 2.5 s | baseline | 1.520 | 1.119 | 0.416 | 0.074 | 1.132 | 0.692 |",
        "| ramp, level at 6 s | eso-smc | 0.495 | 0.495 | 0 | 0 | 0.029 | 0.020 |",
        "| ramp, level at 6 s | baseline | 2.948 | 2.942 | 4.166 | 4.165 | 0.637 | 0.200 |",
        "",
        "No error reaches 1 cm (every 1 cm recovery is 0) and no run touches the 24 V supply",
        "(peak 7.6 / 7.6 V pickup, 12.5 / 11.2 V push, 8.4 / 8.2 V ramp, eso-smc / baseline;",
        "position RMS over t >= 5 s 0.275 / 1.644, 0.281 / 1.908, 0.222 / 1.393 mm). For",
        "eso-smc the pick-up and the climb stay within the route's own error; the pushes cost it",
        "0.4 and 0.8 mm (the paper preset's sgn(s) holds them to 0.3 and 0.5 mm at six times the",
        "chatter: docs/RESULTS.md). The baseline PI loop, with no disturbance estimate, shows the",
        "climb (+0.4 mm) and the pushes (+1.4 mm, and 19x the integral while held back). A",
        "window that reaches the route's end (the last events) also holds the stop's own error,",
        "which sets the baseline's 1 mm recovery there (about 4.2 s with or without the event).",
        "The calm figures come from the same runs with `events` removed from the scenario",
        "(`dataclasses.replace(sc, events=())`, the pick-up's keeping its t = 0 event).",
        "",
        "`warehouse-blocked` holds that robot back at full speed: 500 N against its heading for 1.5 s",
        "from 3 s, about what its motors give at 0.8 m/s at 24 V, so both wheels sit at the voltage",
        "limit for ~1.5 s (the case the SMC integral's anti-windup is for; docs/RESULTS.md measures",
        "it). A push is a force, not a wall: with `drive.current_limit_a` set below what it needs",
        "the robot is pushed backwards instead of held.",
        "",
        "## Your own robot, step by step",
        "",
        "1. `ddmr scenario new > mine.toml` (or `--from figure8` for the figure-eight). Every key",
        "   is in the file with its unit, range and default as a comment.",
        "2. Edit `[robot]` (masses, wheel radius, half-track, body inertia I1), give the motor",
        "   either as `[motor]` from its datasheet or as `robot.M1_nm_per_v` /",
        "   `robot.M2_nms_per_rad`, set `[drive]` (supply, counts per wheel turn), `[load]`",
        "   (alpha from the heading, counter-clockwise) and the trajectory.",
        "3. `ddmr scenario check mine.toml`: fix what it warns about (often `rates.inner_hz`).",
        "4. `ddmr sim --scenario mine.toml --out out/mine` for a first run with the default gains",
        "   (the gao preset: Table 1's kinematic gains, tuned for the paper's robot, the SMC's boundary",
        "   layer and the ESO in Gao's bandwidth form),",
        "5. `ddmr tune --scenario mine.toml --out out/tune-mine`: a gain search for your robot",
        "   on the batch simulator (many candidates per generation as lanes of one batch run;",
        "   by default the ESO, SMC and kinematic gains, and the PLL's `estimator.bandwidth_radps`",
        "   when the estimator is the PLL, kept at most inner_hz / 2; `--gains` picks groups),",
        "   minimising tracking RMS with penalties on chatter (mean |u[k] - u[k-1]|) and on time",
        "   at the voltage limit, and (from the second half of the generations on) on tracking",
        "   two validation paths (a circle and a line) worse than the start gains, keeping only",
        "   gains the fixed-point quantizer accepts (sigma stays 0.25), scored afterwards on a",
        "   held-out circle and line it never ran. It writes",
        "   `mine-tuned.toml`, `tune.md` (before/after table, PASS/FAIL against: RMS at least",
        "   2x better, no more chatter, held-out paths no worse), `tune.json` and plots.",
        "   `mine-tuned.toml` is your file with only the searched gains' lines (and `name`,",
        "   `description`) rewritten: its comments stay. `tune.md` names each validation and",
        "   held-out path's geometry (circle radius and side, line, speed, duration).",
        "   `--controller baseline` searches the PI baseline's `[gains.baseline]` the same way",
        "   (on baseline runs), so that a comparison with the baseline is between two tuned",
        "   controllers. `ddmr tune --apply out/tune-mine/mine-tuned.toml --to mine-aisle.toml`",
        "   carries the tuned `[gains.*]` into another scenario of the same robot (refused, naming",
        "   the key, when `[robot]`, `[motor]` or `[drive]` differ) as `mine-aisle-tuned.toml`.",
        "",
        "`sim/scenarios/examples/box-12v.toml` was written this way (6 kg body, 0.08 m wheels, 0.2 m",
        "half-track, 8192 counts/rev, 12 V, a 3 kg box 0.1 m off-centre at 90 deg, the",
        "figure-eight, the paper's motor given by its datasheet).",
        "",
    ]
    return "\n".join(out)
