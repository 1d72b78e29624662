"""Scenarios: one TOML file each in sim/scenarios/, loaded into a frozen `Scenario`.

A file has top-level `name`, `description`, `duration_s` and the sections
`[load]`, `[initial]`, `[trajectory]` (required), and `[robot]`, `[motor]` (a datasheet
motor instead of robot.M1/M2, never both), `[gains.eso]`,
`[gains.kinematic]`, `[gains.smc]`, `[gains.baseline]`, `[rates]`, `[drive]`,
`[estimator]`, `[load_step]`, `[disturbance]`, `[plant_robot]`, `[[events]]` (optional; a key left out keeps the sim.params default,
and summary.json records every value used). Angles are in degrees in the file
(`*_deg`) and radians in the dataclasses. Any unknown key, missing field, wrong type,
NaN/inf or out-of-range value raises ConfigError naming `file:section.key`, the value
and the allowed range; an unknown key's message names the section that takes it, or the
nearest known keys. docs/SCENARIOS.md (from sim.schema) documents every key.

`[plant_robot]` (keys as `[robot]`; a key left out keeps `[robot]`'s value) is the robot
the plant simulates when it differs from the `[robot]` the controllers are designed for
(their nominal b0, r, b): a robot whose true parameters are off, as `ddmr montecarlo`
writes for its worst samples.
"""

from __future__ import annotations

import difflib
import math
import sys
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from sim.params import (
    DEFAULT_GAIN_PRESET,
    GAIN_PRESETS,
    BaselineGains,
    DriveParams,
    EsoGains,
    EstimatorParams,
    Gains,
    KinematicGains,
    LoadOffset,
    MotorDatasheet,
    Rates,
    RobotParams,
    SmcGains,
    motor_to_m1_m2,
    slip_min_substeps,
)
from sim.route import (
    J_MAX_DEFAULT_MPS3,
    ROUTE_KINDS,
    ROUTE_POINTS,
    Route,
    RouteLimits,
    path_route,
    read_csv_rows,
    timed_route,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
TRAJECTORY_KINDS: tuple[str, ...] = ("circle", "line", "figure8", "path", "timed")

DISTURBANCE_KINDS: tuple[str, ...] = ("wheel-torque-sine",)
EVENT_KINDS: tuple[str, ...] = ("load", "push", "slope", "friction")
MAX_EVENTS = 100


@dataclass(frozen=True, kw_only=True)
class TrajectorySpec:
    """The reference robot's start pose and its velocity inputs (sim.reference).

    circle: constant v_mps, w_radps. line: constant v_mps, w = 0. figure8: v_r(t), w_r(t)
    of a Gerono lemniscate x = A sin(2 pi t/P), y = (A/2) sin(4 pi t/P) (its speed and
    curvature), started with heading theta0_rad. path, timed: sim.route's table of
    polynomial phases (`route`), the start pose derived from the route.
    """

    kind: str
    x0_m: float
    y0_m: float
    theta0_rad: float
    v_mps: float = 0.0  # circle, line
    w_radps: float = 0.0  # circle
    amplitude_m: float = 0.0  # figure8: A
    period_s: float = 0.0  # figure8: P
    # path, timed (sim.route): waypoints [m] (path) or the timed file's path, the limits,
    # the corner radius [m] and which point the waypoints are for
    points_m: tuple[tuple[float, float], ...] = ()
    file: str = ""
    v_max_mps: float = 0.0
    a_max_mps2: float = 0.0
    j_max_mps3: float = 0.0
    a_lat_max_mps2: float = 0.0
    w_max_radps: float = 0.0
    corner_radius_m: float = 0.0
    route_point: str = "axle"
    # derived from the fields above (and the load's d, alpha): compared through them
    route: Route | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True, kw_only=True)
class InitialState:
    """The robot's initial COM-point pose and body velocities (paper Section 4)."""

    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    w_radps: float


@dataclass(frozen=True, kw_only=True)
class Disturbance:
    """Time-varying wheel torque disturbance (the paper's tau_d, which it leaves out).

    From start_s on, tau_d,r = A sin(2 pi f (t - start_s)), tau_d,l = A cos(...) - A
    (left starts at 0 too): both the v and the w channel see it. It opposes the motor
    torque in the plant; the controllers never see it.
    """

    kind: str
    amplitude_nm: float
    frequency_hz: float
    start_s: float


@dataclass(frozen=True, kw_only=True)
class Event:
    """One `[[events]]` entry: a disturbance from t_s on (sim.events says what the plant does).

    load: the load becomes (ml_kg, d_m, alpha_rad) in one step. push: a force force_n at
    direction_rad from the heading (body frame) on the COM point for duration_s. slope:
    the floor tilts by angle_rad, downhill towards direction_rad (world frame), until the
    next slope event (angle 0: level again). friction: the rolling friction factor becomes
    mu, and the wheel-ground traction coefficient traction_mu when given (None: unchanged).
    Fields other than the kind's keep their zero defaults.
    """

    t_s: float
    kind: str
    ml_kg: float = 0.0  # load
    d_m: float = 0.0
    alpha_rad: float = 0.0
    force_n: float = 0.0  # push
    duration_s: float = 0.0
    direction_rad: float = 0.0  # push (from the heading), slope (world, downhill)
    angle_rad: float = 0.0  # slope
    mu: float = 0.0  # friction
    traction_mu: float | None = None


@dataclass(frozen=True, kw_only=True)
class Scenario:
    name: str
    description: str
    robot: RobotParams
    load: LoadOffset
    gains: Gains
    rates: Rates
    drive: DriveParams
    trajectory: TrajectorySpec
    initial: InitialState
    duration_s: float
    # Time at which the load is placed on the moving robot; before it the robot runs
    # unloaded (sim.plant documents what changes). None: loaded from t = 0.
    load_step_s: float | None = None
    disturbance: Disturbance | None = None
    # The datasheet motor robot.M1_nm_per_v / M2_nms_per_rad were converted from (None: given directly).
    motor: MotorDatasheet | None = None
    # The plant's true robot when it differs from `robot` (the controllers' model).
    plant_robot: RobotParams | None = None
    source: str = ""  # file it was loaded from
    # wheel-speed estimation from the counts, shared by every controller (sim.velocity)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    # disturbance events in time order (sim.events); () leaves the plant's arithmetic untouched
    events: tuple[Event, ...] = ()
    # `[gains] preset`: whose values the gains the file leaves out take (sim.params.GAIN_PRESETS)
    gains_preset: str = DEFAULT_GAIN_PRESET

    @property
    def true_robot(self) -> RobotParams:
        """The robot the plant simulates (`plant_robot`, else `robot`)."""
        return self.robot if self.plant_robot is None else self.plant_robot


# --- schema helpers ------------------------------------------------------------------

_NUM = "a finite number"


def _join(where: str, key: str) -> str:
    """Dotted field path: "file.toml:section.key" (top level: "file.toml:key")."""
    return f"{where}{key}" if where.endswith(":") else f"{where}.{key}"


def _get_num(tbl: dict[str, Any], key: str, where: str, lo: float, hi: float) -> float:
    name = _join(where, key)
    if key not in tbl:
        raise ConfigError(name, "<missing>", f"required: {_NUM} in [{lo}, {hi}]")
    v = tbl[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(name, v, f"{_NUM} in [{lo}, {hi}]")
    if not math.isfinite(v) or not lo <= v <= hi:
        raise ConfigError(name, v, f"{_NUM} in [{lo}, {hi}]")
    return float(v)


def _get_str(tbl: dict[str, Any], key: str, where: str, choices: tuple[str, ...] | None = None) -> str:
    name = _join(where, key)
    allowed = f"one of {', '.join(choices)}" if choices else "a string"
    if key not in tbl:
        raise ConfigError(name, "<missing>", f"required: {allowed}")
    v = tbl[key]
    if not isinstance(v, str) or (choices is not None and v not in choices):
        raise ConfigError(name, v, allowed)
    return v


def _section_of(where: str) -> str:
    """The TOML table name of a `where` ("file.toml:gains.eso" -> "gains.eso", top level "")."""
    return where.split(":", 1)[1] if ":" in where else where


def unknown_key_hint(key: str, allowed: set[str], section_name: str) -> str:
    """The 'allowed ...' text for a key a section does not take: the section it belongs to,
    if another one takes it, else the nearest known keys ("did you mean"), then the list."""
    from sim.schema import SECTION_NAMES, sections_of_key

    known = f"known keys: {', '.join(sorted(allowed))}"
    homes = [s for s in sections_of_key(key) if s != section_name]
    if key in SECTION_NAMES:
        homes = []
    if homes:
        here = f"[{section_name}]" if section_name else "the top level"
        where = " or ".join(f"[{h}]" if h else "the top level" for h in homes)
        return f"no such key in {here}; {key} belongs in {where}; {known}"
    nested = [s for s in SECTION_NAMES if s.endswith(f".{key}") and s.rsplit(".", 1)[0] != section_name]
    if nested:
        return f"no such table; did you mean [{nested[0]}]? {known}"
    close = difflib.get_close_matches(key, sorted(allowed), n=3, cutoff=0.6)
    mean = f"did you mean {' or '.join(close)}? " if close else ""
    return f"no such key; {mean}{known}"


def _check_keys(tbl: object, allowed: set[str], where: str) -> dict[str, Any]:
    if not isinstance(tbl, dict):
        raise ConfigError(where, tbl, "a TOML table")
    for key in tbl:
        if key not in allowed:
            raise ConfigError(_join(where, key), tbl[key], unknown_key_hint(key, allowed, _section_of(where)))
    return tbl


def _dataclass_section(cls: type, tbl: object, where: str) -> Any:
    """Build a sim.params dataclass from an optional table of overrides, then validate()."""
    names = {f.name: f for f in fields(cls)}
    t = _check_keys(tbl, set(names), where)
    for f in fields(cls):
        if f.name not in t and f.default is MISSING and f.default_factory is MISSING:
            raise ConfigError(_join(where, f.name), "<missing>", "required in this table (docs/SCENARIOS.md)")
    kwargs: dict[str, Any] = {}
    for key, v in t.items():
        default = names[key].default
        if (isinstance(default, float) or default is None) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        kwargs[key] = v
    # validate() checks every field's type, finiteness and range, and its message names
    # the allowed range (wrong types and NaN/inf included), so nothing is rejected here.
    obj = cls(**kwargs)
    obj.validate(where)
    return obj


_TOP_KEYS = {
    "name", "description", "duration_s", "robot", "motor", "load", "gains", "rates", "drive",
    "trajectory", "initial", "load_step", "disturbance", "estimator", "plant_robot", "events",
}


_LIMIT_KEYS = {"v_max_mps", "a_max_mps2", "a_lat_max_mps2", "w_max_radps"}
_TRAJ_KEYS: dict[str, set[str]] = {
    "circle": {"kind", "x0_m", "y0_m", "theta0_deg", "v_mps", "w_radps"},
    "line": {"kind", "x0_m", "y0_m", "theta0_deg", "v_mps"},
    "figure8": {"kind", "x0_m", "y0_m", "theta0_deg", "amplitude_m", "period_s"},
    "path": {"kind", "points_m", "file", "corner_radius_m", "j_max_mps3", "route_point", *_LIMIT_KEYS},
    "timed": {"kind", "file", "route_point", *_LIMIT_KEYS},
}
MAX_WAYPOINTS = 1000


def _get_points(tbl: dict[str, Any], where: str) -> tuple[tuple[float, float], ...]:
    name = _join(where, "points_m")
    allowed = f"a list of 2 to {MAX_WAYPOINTS} [x, y] pairs of finite numbers in [-1e4, 1e4] [m]"
    v = tbl["points_m"]
    if not isinstance(v, list) or not 2 <= len(v) <= MAX_WAYPOINTS:
        raise ConfigError(name, v, allowed)
    out: list[tuple[float, float]] = []
    for i, pt in enumerate(v):
        ok = isinstance(pt, list) and len(pt) == 2 and all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) and abs(c) <= 1e4 for c in pt)
        if not ok:
            raise ConfigError(f"{name}[{i}]", pt, allowed)
        out.append((float(pt[0]), float(pt[1])))
    return tuple(out)


def _route_file(tbl: dict[str, Any], where: str, base_dir: Path | None, rows: str) -> Path:
    text = _get_str(tbl, "file", where)
    path = Path(text)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    if not path.is_file():
        raise ConfigError(_join(where, "file"), text,
                          f"an existing CSV file (rows {rows}), relative to the scenario file's folder")
    return path.resolve()


def _parse_trajectory(tt: object, w: str, load: LoadOffset, base_dir: Path | None) -> TrajectorySpec:
    every = set().union(*_TRAJ_KEYS.values())
    kind = _get_str(_check_keys(tt, every, w), "kind", w, TRAJECTORY_KINDS)
    assert isinstance(tt, dict)
    _check_keys(tt, _TRAJ_KEYS[kind], w)
    if kind in ROUTE_KINDS:
        lim = RouteLimits(
            v_max_mps=_get_num(tt, "v_max_mps", w, 0.01, 5.0),
            a_max_mps2=_get_num(tt, "a_max_mps2", w, 0.01, 20.0),
            j_max_mps3=_get_num(tt, "j_max_mps3", w, 0.01, 1000.0) if "j_max_mps3" in tt else J_MAX_DEFAULT_MPS3,
            a_lat_max_mps2=_get_num(tt, "a_lat_max_mps2", w, 0.01, 20.0),
            w_max_radps=_get_num(tt, "w_max_radps", w, 0.01, 20.0),
        )
        rp = _get_str(tt, "route_point", w, ROUTE_POINTS) if "route_point" in tt else "axle"
        if kind == "path":
            if ("points_m" in tt) == ("file" in tt):
                raise ConfigError(f"{w}.points_m", tt.get("points_m", "<missing>"),
                                  "either points_m (inline waypoints) or file (a CSV of x_m,y_m rows), not both")
            radius = _get_num(tt, "corner_radius_m", w, 0.01, 100.0)
            file = ""
            if "points_m" in tt:
                pts = _get_points(tt, w)
            else:
                fp = _route_file(tt, w, base_dir, "x_m,y_m")
                file = str(fp)
                rows = read_csv_rows(fp, 2, "x_m,y_m")
                if not 2 <= len(rows) <= MAX_WAYPOINTS:
                    raise ConfigError(fp.name, f"{len(rows)} rows", f"2 to {MAX_WAYPOINTS} rows x_m,y_m")
                pts = tuple((r[0], r[1]) for _, r in rows)
            route = path_route(pts, lim, radius, rp, load.d_m, load.alpha_rad, w)
            return TrajectorySpec(kind=kind, x0_m=route.x0_m, y0_m=route.y0_m, theta0_rad=route.theta0_rad,
                                  points_m=pts if not file else (), file=file, corner_radius_m=radius,
                                  route_point=rp, route=route, v_max_mps=lim.v_max_mps, a_max_mps2=lim.a_max_mps2,
                                  j_max_mps3=lim.j_max_mps3, a_lat_max_mps2=lim.a_lat_max_mps2,
                                  w_max_radps=lim.w_max_radps)
        fp = _route_file(tt, w, base_dir, "t_s,x_m,y_m")
        route = timed_route(fp, lim, rp, load.d_m, load.alpha_rad, w)
        return TrajectorySpec(kind=kind, x0_m=route.x0_m, y0_m=route.y0_m, theta0_rad=route.theta0_rad,
                              file=str(fp), route_point=rp, route=route, v_max_mps=lim.v_max_mps,
                              a_max_mps2=lim.a_max_mps2, j_max_mps3=lim.j_max_mps3,
                              a_lat_max_mps2=lim.a_lat_max_mps2, w_max_radps=lim.w_max_radps)
    x0 = _get_num(tt, "x0_m", w, -1e4, 1e4)
    y0 = _get_num(tt, "y0_m", w, -1e4, 1e4)
    th0 = math.radians(_get_num(tt, "theta0_deg", w, -360.0, 360.0))
    if kind == "circle":
        return TrajectorySpec(kind=kind, x0_m=x0, y0_m=y0, theta0_rad=th0,
                              v_mps=_get_num(tt, "v_mps", w, 0.01, 5.0),
                              w_radps=_get_num(tt, "w_radps", w, -20.0, 20.0))
    if kind == "line":
        return TrajectorySpec(kind=kind, x0_m=x0, y0_m=y0, theta0_rad=th0,
                              v_mps=_get_num(tt, "v_mps", w, 0.01, 5.0))
    return TrajectorySpec(kind=kind, x0_m=x0, y0_m=y0, theta0_rad=th0,
                          amplitude_m=_get_num(tt, "amplitude_m", w, 0.1, 100.0),
                          period_s=_get_num(tt, "period_s", w, 1.0, 3600.0))


_EVENT_KEYS: dict[str, set[str]] = {
    "load": {"t_s", "kind", "ml_kg", "d_m", "alpha_deg"},
    "push": {"t_s", "kind", "force_n", "direction_deg", "duration_s"},
    "slope": {"t_s", "kind", "angle_deg", "direction_deg"},
    "friction": {"t_s", "kind", "mu", "traction_mu"},
}


def _parse_events(raw: object, p: str, duration: float, has_load_step: bool) -> tuple[Event, ...]:
    """[[events]]: each entry's kind and keys, times in [0, duration_s] and in order, pushes
    that do not overlap; errors name `file:events[i].key`."""
    if not isinstance(raw, list) or not all(isinstance(e, dict) for e in raw):
        raise ConfigError(f"{p}events", raw, "an array of tables: one [[events]] table per event")
    if len(raw) > MAX_EVENTS:
        raise ConfigError(f"{p}events", f"{len(raw)} events", f"at most {MAX_EVENTS}")
    every = set().union(*_EVENT_KEYS.values())
    out: list[Event] = []
    push_end_s = -math.inf
    push_index = -1
    for i, tbl in enumerate(raw):
        w = f"{p}events[{i}]"
        kind = _get_str(_check_keys(tbl, every, w), "kind", w, EVENT_KINDS)
        _check_keys(tbl, _EVENT_KEYS[kind], w)
        t = _get_num(tbl, "t_s", w, 0.0, duration)
        if out and t < out[-1].t_s:
            raise ConfigError(f"{w}.t_s", t, f"a time in [{out[-1].t_s}, {duration}]: "
                                             f"events in time order (events[{i - 1}].t_s = {out[-1].t_s})")
        if kind == "load":
            if has_load_step:
                raise ConfigError(f"{w}.kind", kind, f"one of {', '.join(k for k in EVENT_KINDS if k != 'load')}: "
                                                     "a scenario with [load_step] takes no load event "
                                                     "(give the pick-up as a load event instead)")
            ev = Event(t_s=t, kind=kind, ml_kg=_get_num(tbl, "ml_kg", w, 0.0, 1000.0),
                       d_m=_get_num(tbl, "d_m", w, 0.0, 1.0),
                       alpha_rad=math.radians(_get_num(tbl, "alpha_deg", w, -180.0, 180.0)))
        elif kind == "push":
            if t < push_end_s - 1e-12:
                raise ConfigError(f"{w}.t_s", t, f"a time in [{push_end_s:g}, {duration}]: events[{push_index}]'s "
                                                 "push lasts until then (pushes do not overlap)")
            ev = Event(t_s=t, kind=kind, force_n=_get_num(tbl, "force_n", w, 0.0, 10000.0),
                       direction_rad=math.radians(_get_num(tbl, "direction_deg", w, -180.0, 180.0)),
                       duration_s=_get_num(tbl, "duration_s", w, 0.001, 60.0))
            push_end_s, push_index = t + ev.duration_s, i
        elif kind == "slope":
            ev = Event(t_s=t, kind=kind, angle_rad=math.radians(_get_num(tbl, "angle_deg", w, 0.0, 30.0)),
                       direction_rad=math.radians(_get_num(tbl, "direction_deg", w, -180.0, 180.0)))
        else:
            tmu = _get_num(tbl, "traction_mu", w, 0.0, 5.0) if "traction_mu" in tbl else None
            if tmu is not None and tmu <= 0.0:
                raise ConfigError(f"{w}.traction_mu", tmu, "a finite number in (0.0, 5.0]")
            ev = Event(t_s=t, kind=kind, mu=_get_num(tbl, "mu", w, 0.0, 1.0), traction_mu=tmu)
        out.append(ev)
    return tuple(out)


def _check_event_substeps(events: tuple[Event, ...], robot: RobotParams, load: LoadOffset, drive: DriveParams,
                          rates: Rates, p: str) -> None:
    """plant_substeps against a slipping wheel's RK4 under every friction and load the events
    set (as for robot.traction_mu at the start)."""
    mu, tmu, ld = robot.mu, robot.traction_mu, load
    for i, ev in enumerate(events):
        if ev.kind == "friction":
            mu = ev.mu
            tmu = ev.traction_mu if ev.traction_mu is not None else tmu
        elif ev.kind == "load":
            ld = LoadOffset(d_m=ev.d_m, alpha_rad=ev.alpha_rad, ml_kg=ev.ml_kg)
        else:
            continue
        if tmu is None:
            continue
        need = slip_min_substeps(replace(robot, mu=mu, traction_mu=tmu), ld, drive, rates.inner_hz)
        if rates.plant_substeps < need:
            raise ConfigError(f"{p}rates.plant_substeps", rates.plant_substeps,
                              f"an integer >= {need} with events[{i}] (traction_mu {tmu:g}, mu {mu:g}): a slipping "
                              "wheel's speed needs that many RK4 steps per inner period to stay stable")


def _parse(doc: dict[str, Any], src: str, base_dir: Path | None = None) -> Scenario:
    p = f"{src}:"
    _check_keys(doc, _TOP_KEYS, p)
    name = _get_str(doc, "name", p)
    description = _get_str(doc, "description", p)
    duration = _get_num(doc, "duration_s", p, 0.01, 3600.0)
    rtbl = _check_keys(doc.get("robot", {}), {f.name for f in fields(RobotParams)}, f"{p}robot")
    motor = None
    if "motor" in doc:
        motor = _dataclass_section(MotorDatasheet, doc["motor"], f"{p}motor")
        for key in ("M1_nm_per_v", "M2_nms_per_rad"):
            if key in rtbl:
                raise ConfigError(f"{p}robot.{key}", rtbl[key],
                                  "no value when [motor] is given: give the datasheet motor or M1/M2, not both")
        m1, m2 = motor_to_m1_m2(motor)
        rtbl = {**rtbl, "M1_nm_per_v": m1, "M2_nms_per_rad": m2}
    robot = _dataclass_section(RobotParams, rtbl, f"{p}robot")
    plant_robot = None
    if "plant_robot" in doc:
        # overrides of [robot]'s values (defaults included), then the same validation
        base = {f.name: getattr(robot, f.name) for f in fields(RobotParams)}
        over = _check_keys(doc["plant_robot"], set(base), f"{p}plant_robot")
        plant_robot = _dataclass_section(RobotParams, {**base, **over}, f"{p}plant_robot")
    gtbl = _check_keys(doc.get("gains", {}), {"preset", "eso", "kinematic", "smc", "baseline"}, f"{p}gains")
    preset = _get_str(gtbl, "preset", f"{p}gains", tuple(GAIN_PRESETS)) if "preset" in gtbl else DEFAULT_GAIN_PRESET
    preset_gains = GAIN_PRESETS[preset]

    def gain_table(cls: type, key: str) -> Any:
        # the file's keys checked on their own (a misspelt one is named), then over the preset's
        given = _check_keys(gtbl.get(key, {}), {f.name for f in fields(cls)}, f"{p}gains.{key}")
        return _dataclass_section(cls, {**asdict(getattr(preset_gains, key)), **given}, f"{p}gains.{key}")

    gains = Gains(
        eso=gain_table(EsoGains, "eso"), kinematic=gain_table(KinematicGains, "kinematic"),
        smc=gain_table(SmcGains, "smc"), baseline=gain_table(BaselineGains, "baseline"),
    )
    rates = _dataclass_section(Rates, doc.get("rates", {}), f"{p}rates")
    drive = _dataclass_section(DriveParams, doc.get("drive", {}), f"{p}drive")
    if drive.current_limit_a is not None and motor is None:
        raise ConfigError(f"{p}drive.current_limit_a", drive.current_limit_a,
                          "no value without a [motor] section: the wheel torque at the limit is "
                          "eta N Kt I_max, from the datasheet's torque constant, gear ratio and efficiency")
    estimator = _dataclass_section(EstimatorParams, doc.get("estimator", {}), f"{p}estimator")
    estimator.validate(f"{p}estimator", inner_hz=rates.inner_hz)

    if "load" not in doc:
        raise ConfigError(f"{p}load", "<missing>", "required table with d_m, alpha_deg, ml_kg")
    w = f"{p}load"
    lt = _check_keys(doc["load"], {"d_m", "alpha_deg", "ml_kg"}, w)
    load = LoadOffset(
        d_m=_get_num(lt, "d_m", w, 0.0, 1.0),
        alpha_rad=math.radians(_get_num(lt, "alpha_deg", w, -180.0, 180.0)),
        ml_kg=_get_num(lt, "ml_kg", w, 0.0, 1000.0),
    )

    if "initial" not in doc:
        raise ConfigError(f"{p}initial", "<missing>", "required table with x_m, y_m, theta0_deg, v_mps, w_radps")
    w = f"{p}initial"
    it = _check_keys(doc["initial"], {"x_m", "y_m", "theta0_deg", "v_mps", "w_radps"}, w)
    initial = InitialState(
        x_m=_get_num(it, "x_m", w, -1e4, 1e4),
        y_m=_get_num(it, "y_m", w, -1e4, 1e4),
        theta_rad=math.radians(_get_num(it, "theta0_deg", w, -360.0, 360.0)),
        v_mps=_get_num(it, "v_mps", w, -5.0, 5.0),
        w_radps=_get_num(it, "w_radps", w, -20.0, 20.0),
    )

    if "trajectory" not in doc:
        raise ConfigError(f"{p}trajectory", "<missing>", f"required table with kind in {TRAJECTORY_KINDS}")
    traj = _parse_trajectory(doc["trajectory"], f"{p}trajectory", load, base_dir)

    true_robot = robot if plant_robot is None else plant_robot
    if true_robot.traction_mu is not None:
        need = slip_min_substeps(true_robot, load, drive, rates.inner_hz)
        if rates.plant_substeps < need:
            key = "plant_robot" if plant_robot is not None and plant_robot.traction_mu is not None else "robot"
            raise ConfigError(f"{p}rates.plant_substeps", rates.plant_substeps,
                              f"an integer >= {need} with {key}.traction_mu set: a slipping wheel's speed "
                              f"(inertia mw r^2 / 2, rolling friction smoothed by drive.friction_smoothing_radps) "
                              f"needs that many RK4 steps per inner period to stay stable")

    load_step_s = None
    if "load_step" in doc:
        w = f"{p}load_step"
        lst = _check_keys(doc["load_step"], {"t_s"}, w)
        load_step_s = _get_num(lst, "t_s", w, 0.0, duration)

    disturbance = None
    if "disturbance" in doc:
        w = f"{p}disturbance"
        dt = _check_keys(doc["disturbance"], {"kind", "amplitude_nm", "frequency_hz", "start_s"}, w)
        disturbance = Disturbance(
            kind=_get_str(dt, "kind", w, DISTURBANCE_KINDS),
            amplitude_nm=_get_num(dt, "amplitude_nm", w, 0.0, 100.0),
            frequency_hz=_get_num(dt, "frequency_hz", w, 0.0, 1000.0),
            start_s=_get_num(dt, "start_s", w, 0.0, duration),
        )

    events = _parse_events(doc.get("events"), p, duration, load_step_s is not None) if "events" in doc else ()
    _check_event_substeps(events, true_robot, load, drive, rates, p)

    return Scenario(
        name=name, description=description, robot=robot, load=load, gains=gains,
        rates=rates, drive=drive, trajectory=traj, initial=initial, duration_s=duration,
        load_step_s=load_step_s, disturbance=disturbance, motor=motor, source=src, estimator=estimator,
        plant_robot=plant_robot, events=events, gains_preset=preset,
    )


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped in sim/scenarios/."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def scenario_path(name_or_path: str | Path) -> Path:
    """The file of a shipped scenario name (e.g. "paper-a") or of a .toml path."""
    text = str(name_or_path)
    path = Path(text)
    if not (text.endswith(".toml") or path.is_file()):
        if text not in list_scenarios():
            raise ConfigError("scenario", text, f"one of {', '.join(list_scenarios())} or a path to a .toml file")
        path = SCENARIO_DIR / f"{text}.toml"
    if not path.is_file():
        raise ConfigError("scenario", text, "an existing .toml file")
    return path


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a dict; ConfigError (naming the file) if it is not valid UTF-8 TOML."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path.name, str(exc), "valid TOML") from None
    except UnicodeDecodeError:
        raise ConfigError(path.name, "<binary>", "a UTF-8 TOML file") from None


def load_scenario(name_or_path: str | Path, *, gains_preset: str | None = None) -> Scenario:
    """Load a shipped scenario by name (e.g. "paper-a") or any TOML file by path.

    gains_preset, if given, replaces the file's `[gains] preset` (its own gain tables still
    override the preset's values): `ddmr paper` runs the paper's scenarios with "paper".
    """
    path = scenario_path(name_or_path)
    doc = read_toml(path)
    if gains_preset is not None:
        doc = with_gains_preset(doc, gains_preset)
    return _parse(doc, path.name, path.resolve().parent)


def with_gains_preset(doc: dict[str, Any], preset: str) -> dict[str, Any]:
    """A scenario document with `[gains] preset` set (its own gain tables kept)."""
    return {**doc, "gains": {**doc.get("gains", {}), "preset": preset}}


def started_on_reference(sc: Scenario) -> Scenario:
    """The scenario with its robot starting on its reference (the trajectory's start pose and
    speeds), so that a tracking figure holds no start-up offset."""
    tr = sc.trajectory
    ini = InitialState(x_m=tr.x0_m, y_m=tr.y0_m, theta_rad=tr.theta0_rad, v_mps=tr.v_mps, w_radps=tr.w_radps)
    return replace(sc, initial=ini)


def parse_scenario(doc: dict[str, Any], source: str, *, base_dir: Path | None = None) -> Scenario:
    """A scenario from an already-read TOML document (errors name `source`; a route file
    is relative to base_dir, else to the working directory)."""
    return _parse(doc, source, base_dir)
