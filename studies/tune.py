"""Gain search for one scenario's robot on the batch simulator (`ddmr tune`).

A cross-entropy search in log-gain space: each generation runs `population` candidate
gain sets as the lanes of one sim.batch.run_batch call per path (the training path, then
each validation path; every lane the same robot and load; the gains, and the PLL bandwidth,
are passed to the batch as per-lane arrays, which its numpy arithmetic broadcasts, and
tests/studies/test_tune.py checks that a lane equals a scalar run of its own gains). The elite fraction sets the next generation's mean and spread; the
best candidate so far is always re-entered.

Cost of a candidate (lower is better), from its lanes:

    J = r_train + P_train + sum over the validation paths of (VALIDATION_WEIGHT max(0, r_p - 1) + P_p)
    r = max(rms / rms_start, rms_early / rms_early_start)
    P = CHATTER_WEIGHT max(0, du / du_start - 1) + SAT_WEIGHT t_sat / window

rms: position RMS over the metrics window (t >= 5 s), the target's own figure; rms_early:
the same over t >= 2.5 s (SEARCH_WINDOW_START_S), so that a slow transient cannot hide
before the window opens; du: mean |u[k] - u[k-1]| over both wheels (mean_abs_du_v); t_sat:
time at the voltage limit in the window; every ratio against the start gains on the same
path. The validation paths (validation_scenarios: a tighter circle turning the other way
and a slower line) cost nothing while a candidate tracks them no worse and chatters no more than
the start gains: tracking the training path better is the objective, the others are
constraints, from the second half of the generations on (WARM_FRACTION: the first half
scores the training path alone, so the search is not held at the start gains by the
constraints before it has moved). A candidate the fixed-point quantizer rejects (the caller's `accept`) is never
simulated; a diverged lane costs inf. The winner is then scored with the scalar simulator
on the training trajectory and on two held-out trajectories (a circle and a line at the
training path's mean speed, started as the training run starts relative to its
reference) that the search never ran.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from common.errors import ConfigError
from sim.batch import LoadCases, resolve_engine, run_batch
from sim.closed_loop import SimResult
from sim.feasibility import analyse
from sim.params import BaselineGains, EsoGains, EstimatorParams, KinematicGains, SmcGains
from sim.reference import velocity_profile
from sim.scenario import InitialState, Scenario, TrajectorySpec
from sim.velocity import pll_max_bandwidth_radps

F64 = NDArray[np.float64]
AcceptFn = Callable[[Scenario], "str | None"]  # None: accepted; else the reason
ProgressFn = Callable[[str, float], None]

CONTROLLERS: tuple[str, ...] = ("eso-smc", "baseline")
GROUPS: tuple[str, ...] = ("eso", "smc", "kinematic", "estimator")
# The PI baseline's gain groups: its own [gains.baseline] (kp, ki), and the two it shares with
# eso-smc (the kinematic law and the wheel-speed estimator)
BASELINE_GROUPS: tuple[str, ...] = ("baseline", "kinematic", "estimator")
# All the controller's gains by default. The kinematic gains shape how fast the robot
# converges onto a path, and that depends on the path: searched on the training path alone
# they could overfit it, which is what the validation paths in the cost are there to guard
# against (on sim/scenarios/examples/box-12v.toml the search without them, `--no-validation`,
# tracks the held-out paths about as well: better with the PLL, worse with count
# differences, README "Your own robot").
# They are also what the tracking RMS from 5 s mostly measures there: the tail of the
# convergence from the start offset (box-12v with the PLL, Table 1 gains: RMS 1.55 mm over
# 5-7.5 s, 0.11-0.23 mm per 2.5 s after 10 s), which the inner loop's gains alone
# (`--gains eso,smc,estimator`) reduced 1.6x. With the PLL (default_groups) its bandwidth
# is searched too.
DEFAULT_GROUPS: tuple[str, ...] = ("eso", "smc", "kinematic")
# The baseline's own gains only by default: the kinematic gains and the estimator are shared
# with eso-smc, so a baseline tuned on the file eso-smc was tuned on compares the two inner
# loops on the same outer loop (`--gains baseline,kinematic` searches that too, for both).
BASELINE_DEFAULT_GROUPS: tuple[str, ...] = ("baseline",)
CHATTER_WEIGHT = 2.0
SAT_WEIGHT = 2.0
SEARCH_WINDOW_START_S = 2.5
VALIDATION_WEIGHT = 4.0
VALIDATION_DURATION_S = 20.0
# The search's first half scores the training path alone. With the validation paths in the
# cost from generation 0, a step that tracks the training path better but a validation path
# a little worse pays VALIDATION_WEIGHT for it, the elite stays near the start gains and
# the search stalls: on box-12v (PLL) it ended at J 0.26 with candidates of J 0.16 (under
# that same cost) in reach, the gains a training-only search finds. Warmed up on the
# training path, the second half starts from those and keeps the validation paths as
# constraints.
WARM_FRACTION = 0.5


@dataclass(frozen=True)
class GainSpec:
    group: str  # "eso", "kinematic", "smc" (fields of sc.gains.<group>), "estimator" (of sc.estimator)
    name: str
    lo: float  # search box (log-uniform); inside the schema's allowed range
    hi: float


# The gains searched. sigma stays 0.25 (the fixed-point fal implements only that) and the
# anti-windup limit stays as given. beta1's upper bound is set per scenario (beta1 T <= 1.5),
# and so is the PLL bandwidth's: the forward-Euler guard bw <= inner_hz / 2 (sim.velocity).
SEARCHED: tuple[GainSpec, ...] = (
    GainSpec("eso", "beta1_per_s", 10.0, 1e4),
    GainSpec("eso", "beta2_per_s2", 10.0, 1e6),
    GainSpec("eso", "delta", 1e-3, 1.0),
    GainSpec("kinematic", "k1_per_s", 0.1, 20.0),
    GainSpec("kinematic", "k2_per_m2", 0.1, 100.0),
    GainSpec("kinematic", "k3_per_m", 0.1, 50.0),
    GainSpec("smc", "h1", 0.5, 200.0),
    GainSpec("smc", "h2_per_s", 0.5, 200.0),
    GainSpec("smc", "h3", 1e-3, 10.0),
    GainSpec("smc", "delta", 1e-3, 1.0),
    GainSpec("estimator", "bandwidth_radps", 30.0, 1e5),
)
# The baseline's search: its PI gains (the box around BaselineGains' textbook 3 V/(rad/s)
# and 60 V/rad, inside the schema's ranges) and the gains it shares with eso-smc, searched
# as SEARCHED searches them. A tuple of its own (not SEARCHED extended) so that an eso-smc
# search draws exactly the random numbers it always drew.
BASELINE_SEARCHED: tuple[GainSpec, ...] = (
    GainSpec("baseline", "kp_v_per_radps", 0.05, 100.0),
    GainSpec("baseline", "ki_v_per_rad", 0.5, 5000.0),
    *(s for s in SEARCHED if s.group in ("kinematic", "estimator")),
)


def searched_for(controller: str) -> tuple[GainSpec, ...]:
    """The gains a search for `controller` can move (the groups pick among them)."""
    if controller not in CONTROLLERS:
        raise ConfigError("--controller", controller, f"one of {', '.join(CONTROLLERS)}")
    return BASELINE_SEARCHED if controller == "baseline" else SEARCHED


def groups_for(controller: str) -> tuple[str, ...]:
    return BASELINE_GROUPS if controller == "baseline" else GROUPS


def default_groups(sc: Scenario, controller: str = "eso-smc") -> tuple[str, ...]:
    """DEFAULT_GROUPS, plus "estimator" when sc's wheel-speed estimator is the PLL (the
    count difference has no gain); the baseline: BASELINE_DEFAULT_GROUPS."""
    if controller == "baseline":
        return BASELINE_DEFAULT_GROUPS
    return DEFAULT_GROUPS + (("estimator",) if sc.estimator.kind == "pll" else ())


@dataclass(frozen=True, kw_only=True)
class Score:
    rms_m: float
    mean_abs_du_v: float
    time_saturated_s: float  # inside the metrics window
    window_s: float
    diverged: bool
    rms_search_m: float = math.nan  # position RMS over t >= SEARCH_WINDOW_START_S (batch lanes only)


@dataclass(frozen=True, kw_only=True)
class PathScores:
    """Start and tuned gains on one other path (held-out or validation), scalar simulator."""

    name: str
    scenario: Scenario
    before: Score
    after: Score


@dataclass(frozen=True, kw_only=True)
class TuneResult:
    scenario: Scenario  # as given
    tuned: Scenario  # same, with the tuned gains
    before: Score  # start gains, scalar simulator
    after: Score
    heldout: tuple[PathScores, ...]
    best_cost_per_generation: tuple[float, ...]
    candidates_run: int
    rejected_by_quantizer: int
    wall_time_s: float
    engine: str  # where the batches ran
    groups: tuple[str, ...] = DEFAULT_GROUPS  # the gain groups searched (default_groups(scenario) by default)
    validation: tuple[PathScores, ...] = ()  # the paths the search scored besides training (validation_scenarios)
    warm_generations: int = 0  # generations that scored the training path alone before the validation paths
    controller: str = "eso-smc"  # whose gains were searched (the runs are that controller's)
    before_run: SimResult | None = field(default=None, repr=False)  # training path, for plots
    after_run: SimResult | None = field(default=None, repr=False)


def field_value(sc: Scenario, spec: GainSpec) -> Any:
    """The value of one searched gain in sc."""
    owner = sc.estimator if spec.group == "estimator" else getattr(sc.gains, spec.group)
    return getattr(owner, spec.name)


def search_vector(sc: Scenario, specs: tuple[GainSpec, ...] = SEARCHED) -> F64:
    """The gains `specs` name in sc, in their order."""
    return np.array([field_value(sc, s) for s in specs], dtype=np.float64)


def _with_fields(sc: Scenario, values: Sequence[Any], specs: tuple[GainSpec, ...] = SEARCHED) -> Scenario:
    groups: dict[str, dict[str, Any]] = {g: {} for g in (*GROUPS, "baseline")}
    for s, v in zip(specs, values, strict=True):
        groups[s.group][s.name] = v
    g = sc.gains
    # rebuilt with the constructors (not dataclasses.replace) so that per-lane arrays pass
    gains = replace(
        g,
        eso=EsoGains(**{**vars(g.eso), **groups["eso"]}),
        kinematic=KinematicGains(**{**vars(g.kinematic), **groups["kinematic"]}),
        smc=SmcGains(**{**vars(g.smc), **groups["smc"]}),
        baseline=BaselineGains(**{**vars(g.baseline), **groups["baseline"]}),
    )
    est = EstimatorParams(**{**vars(sc.estimator), **groups["estimator"]})
    return replace(sc, gains=gains, estimator=est)


def with_vector(sc: Scenario, x: Sequence[float] | F64, specs: tuple[GainSpec, ...] = SEARCHED) -> Scenario:
    """sc with the gains `specs` name replaced by x (floats)."""
    return _with_fields(sc, [float(v) for v in x], specs)


def _lane_scenario(sc: Scenario, xs: F64, specs: tuple[GainSpec, ...] = SEARCHED) -> Scenario:
    """sc whose searched fields are arrays (one element per lane) for run_batch."""
    return _with_fields(sc, [cast(Any, np.ascontiguousarray(xs[:, j])) for j in range(len(specs))], specs)


def score_lanes(sc: Scenario, xs: F64, *, controller: str = "eso-smc", specs: tuple[GainSpec, ...] = SEARCHED) -> list[Score]:
    """Run every row of xs (n x len(specs) gains) as one lane of one batch run of `controller`."""
    n = xs.shape[0]
    ld = sc.load
    cases = LoadCases.from_lists([ld.d_m] * n, [ld.alpha_rad] * n, [ld.ml_kg] * n)
    lane_sc = _lane_scenario(sc, xs, specs)
    res = run_batch(lane_sc, cases, controller=controller, record=True)
    tr = res.trace
    assert tr is not None
    win = tr.t_s >= res.window_start_s - 1e-12
    # the search's own RMS starts earlier (SEARCH_WINDOW_START_S) so that a candidate cannot
    # buy a quiet steady state with a slow transient that the 5 s window hides
    early = tr.t_s >= min(SEARCH_WINDOW_START_S, res.window_start_s) - 1e-12
    err = tr.position_error_m[early]
    rms_search = np.sqrt(np.mean(err * err, axis=0))
    du = 0.5 * (np.abs(np.diff(tr.u_r_v, axis=0)) + np.abs(np.diff(tr.u_l_v, axis=0)))
    du_win = du[win[1:]]
    mean_du = du_win.mean(axis=0) if du_win.size else np.zeros(n)
    sat = np.count_nonzero(tr.saturated[win], axis=0) * res.dt_s
    window = float(np.count_nonzero(win) * res.dt_s)
    return [
        Score(rms_m=float(res.rms_position_error_m[i]), mean_abs_du_v=float(mean_du[i]),
              time_saturated_s=float(sat[i]), window_s=window, diverged=bool(res.diverged[i]),
              rms_search_m=float(rms_search[i]))
        for i in range(n)
    ]


def score_scalar(sc: Scenario, controller: str = "eso-smc") -> Score:
    """The same figures from the scalar float simulator (sim.closed_loop)."""
    return simulate_scored(sc, controller)[0]


def simulate_scored(sc: Scenario, controller: str = "eso-smc") -> tuple[Score, SimResult | None]:
    """(Score, the run) from the scalar float simulator; (diverged Score, None) if it diverged."""
    from common.errors import SimulationDiverged
    from sim.closed_loop import simulate
    from sim.controllers import make_controller
    from sim.metrics import compute_metrics

    try:
        res = simulate(sc, make_controller(controller, sc))
    except SimulationDiverged:
        return Score(rms_m=math.inf, mean_abs_du_v=math.inf, time_saturated_s=math.inf, window_s=0.0,
                     diverged=True), None
    m = compute_metrics(res)
    win = res.t_s >= m.window_start_s - 1e-12
    du = 0.5 * (np.abs(np.diff(res.u_r_v)) + np.abs(np.diff(res.u_l_v)))
    dt = sc.rates.inner_dt_s
    return Score(
        rms_m=m.rms_position_error_m, mean_abs_du_v=float(du[win[1:]].mean()),
        time_saturated_s=float(np.count_nonzero(res.saturated[win]) * dt),
        window_s=float(np.count_nonzero(win) * dt), diverged=False,
    ), res


def rms_ratio(s: Score, start: Score) -> float:
    """s's tracking RMS relative to start's: the worse of the metrics window's ratio and the
    search window's (t >= SEARCH_WINDOW_START_S, when both Scores have it). The window's
    ratio is the target's own figure; the earlier one keeps a slow transient from hiding
    before the window opens. (The earlier window alone let the search buy a faster
    transient with a worse steady state: on box-12v with the PLL, J 0.58 while the
    window's RMS rose 0.685 -> 0.765 mm.)"""
    if s.diverged or not math.isfinite(s.rms_m):
        return math.inf
    r = s.rms_m / start.rms_m
    if math.isfinite(s.rms_search_m) and math.isfinite(start.rms_search_m):
        r = max(r, s.rms_search_m / start.rms_search_m)
    return r


def penalties(s: Score, start: Score) -> float:
    """Chatter above start's and time at the voltage limit, weighted."""
    sat = s.time_saturated_s / s.window_s if s.window_s > 0 else 0.0
    return CHATTER_WEIGHT * max(0.0, s.mean_abs_du_v / start.mean_abs_du_v - 1.0) + SAT_WEIGHT * sat


def cost(s: Score, start: Score) -> float:
    """The training path's cost: RMS ratio plus penalties (module docstring)."""
    r = rms_ratio(s, start)
    return r if not math.isfinite(r) else r + penalties(s, start)


def validation_cost(s: Score, start: Score) -> float:
    """A validation path's cost: nothing while it tracks no worse than with the start gains
    and chatters no more, then VALIDATION_WEIGHT per unit of RMS ratio above 1."""
    r = rms_ratio(s, start)
    return r if not math.isfinite(r) else VALIDATION_WEIGHT * max(0.0, r - 1.0) + penalties(s, start)


def _path_speed_mps(sc: Scenario) -> float:
    """The training path's mean speed, at most half the top speed at the supply."""
    vel = velocity_profile(sc.trajectory)
    ts = np.linspace(0.0, sc.duration_s, 400)
    v_mean = float(np.mean([vel(float(t))[0] for t in ts]))
    top = analyse(sc).top_speed_mps
    return float(np.clip(v_mean, 0.05, 0.5 * top))


def _steady_path(sc: Scenario, name: str, kind: str, v_mps: float, w_radps: float, duration_s: float) -> Scenario:
    """sc on a circle or line from the origin, started where the training run starts
    relative to its reference: the same offset in the reference's frame, heading error and
    initial velocities."""
    tr, ini = sc.trajectory, sc.initial
    c, s = math.cos(tr.theta0_rad), math.sin(tr.theta0_rad)
    dx, dy = ini.x_m - tr.x0_m, ini.y_m - tr.y0_m
    along, cross = c * dx + s * dy, -s * dx + c * dy
    start = InitialState(x_m=along, y_m=cross, theta_rad=ini.theta_rad - tr.theta0_rad,
                         v_mps=ini.v_mps, w_radps=ini.w_radps)
    traj = TrajectorySpec(kind=kind, x0_m=0.0, y0_m=0.0, theta0_rad=0.0, v_mps=v_mps, w_radps=w_radps)
    return replace(sc, name=f"{sc.name}-{name}", trajectory=traj, initial=start, load_step_s=None,
                   disturbance=None, duration_s=duration_s)


def heldout_scenarios(sc: Scenario) -> list[tuple[str, Scenario]]:
    """A circle (radius 1 m, turning left) and a line at the training path's mean speed
    (_path_speed_mps), as long as the training run, started as it starts (_steady_path).
    The search never runs them."""
    v = _path_speed_mps(sc)
    return [(f"heldout-{kind}", _steady_path(sc, f"heldout-{kind}", kind, v, w, sc.duration_s))
            for kind, w in (("circle", v / 1.0), ("line", 0.0))]


def validation_scenarios(sc: Scenario) -> list[tuple[str, Scenario]]:
    """The paths the search scores besides the training one, unlike the held-out paths: a
    circle of radius 0.8 m turning right (the load's side matters: it sits off-centre) at the
    training path's mean speed, and a line at 0.6 of it, as long as the training run (at most
    VALIDATION_DURATION_S): the RMS from 5 s of a short run is mostly the convergence tail,
    and it is the whole run's window that the held-out paths are judged on. (A first choice,
    a 2 m circle and 12 s, let gains through that converged more slowly onto 1 m circles:
    box-12v with the PLL, held-out circle 0.065 -> 0.343 mm.)"""
    v = _path_speed_mps(sc)
    dur = min(sc.duration_s, VALIDATION_DURATION_S)
    return [("validation-circle", _steady_path(sc, "validation-circle", "circle", v, -v / 0.8, dur)),
            ("validation-line", _steady_path(sc, "validation-line", "line", 0.6 * v, 0.0, dur))]


def bounds(sc: Scenario, specs: tuple[GainSpec, ...] = SEARCHED) -> tuple[F64, F64]:
    """(lo, hi) of every gain of `specs` for sc (the search box, with the per-scenario limits)."""
    lo = np.array([s.lo for s in specs], dtype=np.float64)
    hi = np.array([s.hi for s in specs], dtype=np.float64)
    names = [(s.group, s.name) for s in specs]
    limits = {("eso", "beta1_per_s"): 1.5 * sc.rates.inner_hz,
              ("estimator", "bandwidth_radps"): pll_max_bandwidth_radps(sc.rates.inner_hz)}
    for name, limit in limits.items():
        if name in names:
            j = names.index(name)
            hi[j] = min(hi[j], limit)
    return lo, hi


def tune(
    sc: Scenario,
    *,
    accept: AcceptFn,
    population: int = 64,
    generations: int = 10,
    elite: int = 8,
    seed: int = 1,
    groups: tuple[str, ...] | None = None,
    validation: bool = True,
    warm_generations: int | None = None,
    progress: ProgressFn | None = None,
    controller: str = "eso-smc",
) -> TuneResult:
    """Search the SEARCHED gains of the given groups (default_groups(sc) if None) for sc's
    own trajectory (the others stay as given); see the module docstring. With validation,
    the first warm_generations (default: half of them, WARM_FRACTION) score the training
    path alone and the rest add the validation paths' costs. `controller` "baseline" searches
    the PI baseline's gains (BASELINE_SEARCHED) on baseline runs."""
    specs = searched_for(controller)
    allowed = groups_for(controller)
    groups = default_groups(sc, controller) if groups is None else groups
    bad = [g for g in groups if g not in allowed]
    if bad or not groups:
        raise ConfigError("--gains", ",".join(groups), f"one or more of {', '.join(allowed)} (--controller {controller})")
    if "estimator" in groups and sc.estimator.kind != "pll":
        raise ConfigError("--gains", ",".join(groups),
                          f"groups without estimator: estimator.kind = '{sc.estimator.kind}' has no gain to search")
    if not 4 <= population <= 1024:
        raise ConfigError("--population", population, "an integer in [4, 1024]")
    if not 1 <= generations <= 100:
        raise ConfigError("--generations", generations, "an integer in [1, 100]")
    elite = max(2, min(elite, population // 2))
    if warm_generations is None:
        warm_generations = int(generations * WARM_FRACTION) if validation else 0
    if not 0 <= warm_generations < generations:
        raise ConfigError("warm_generations", warm_generations, f"an integer in [0, {generations - 1}] (generations - 1)")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    x_lo, x_hi = bounds(sc, specs)
    lo, hi = np.log(x_lo), np.log(x_hi)
    x0 = search_vector(sc, specs)
    z0 = np.clip(np.log(np.maximum(x0, 1e-12)), lo, hi)
    active = np.array([sp.group in groups for sp in specs])
    mean, spread = z0.copy(), np.where(active, 0.6, 0.0)
    rejected = 0
    run = 0
    best_z, best_j = z0.copy(), math.inf
    start: Score | None = None
    history: list[float] = []
    val_paths = validation_scenarios(sc) if validation else []
    val_start: list[Score | None] = [None] * len(val_paths)

    def to_x(z: F64) -> F64:
        """Gains of a search point: the searched groups from z, the others exactly as given
        (clipped in x too: exp(log(hi)) can exceed hi by an ulp, and the guards are inclusive)."""
        return np.where(active, np.clip(np.exp(z), x_lo, x_hi), x0)

    def ok(x: F64) -> bool:
        return accept(with_vector(sc, x, specs)) is None

    reason = accept(sc)
    if reason is not None:
        raise ConfigError("scenario gains", sc.name, f"gains the fixed-point quantizer accepts ({reason})")
    best_x = x0.copy()
    for gen in range(generations):
        if gen == warm_generations and gen > 0 and val_paths:
            best_j = math.inf  # J changes meaning here: the best so far is re-scored with the validation paths
        # lane 0: the start gains exactly (generation 0), then the best so far
        zs, xs = [best_z.copy()], [best_x.copy()]
        tries = 0
        while len(zs) < population and tries < 50 * population:
            tries += 1
            z = np.clip(mean + spread * rng.standard_normal(z0.size), lo, hi)
            x = to_x(z)
            if ok(x):
                zs.append(z)
                xs.append(x)
            else:
                rejected += 1
        zarr, xarr = np.array(zs), np.array(xs)
        scores = score_lanes(sc, xarr, controller=controller, specs=specs)
        run += len(zs)
        if start is None:
            start = scores[0]
            if start.diverged or not start.rms_m > 0:
                raise ConfigError("scenario", sc.name, "a scenario its own gains run without diverging")
        costs = np.array([cost(s, start) for s in scores])
        for j, (name, vsc) in enumerate(val_paths if gen >= warm_generations else []):
            # only the lanes still in the running: a diverged training lane is out anyway
            live = np.flatnonzero(np.isfinite(costs))
            if live.size == 0:
                break
            if val_start[j] is None:
                s0 = score_lanes(vsc, x0[None, :], controller=controller, specs=specs)[0]  # the start gains on this path
                if s0.diverged or not s0.rms_m > 0:
                    raise ConfigError("scenario", sc.name, f"a scenario its own gains run without diverging on {name}")
                val_start[j] = s0
            ref = val_start[j]
            assert ref is not None
            vscores = score_lanes(vsc, xarr[live], controller=controller, specs=specs)
            costs[live] += np.array([validation_cost(v, ref) for v in vscores])
        order = np.argsort(costs)
        if costs[order[0]] < best_j:
            best_j, best_z, best_x = float(costs[order[0]]), zarr[order[0]].copy(), xarr[order[0]].copy()
        history.append(best_j)
        good = order[:elite]
        good = good[np.isfinite(costs[good])]
        if good.size >= 2:
            mean = zarr[good].mean(axis=0)
            spread = np.where(active, np.maximum(zarr[good].std(axis=0), 0.03), 0.0)
        if progress is not None:
            progress(f"generation {gen + 1}/{generations}: best J {best_j:.3f}", (gen + 1) / generations)
    tuned = with_vector(sc, best_x, specs)
    (before, before_run), (after, after_run) = simulate_scored(sc, controller), simulate_scored(tuned, controller)

    def other(name: str, h: Scenario) -> PathScores:
        return PathScores(name=name, scenario=h, before=score_scalar(h, controller),
                          after=score_scalar(replace(h, gains=tuned.gains, estimator=tuned.estimator), controller))

    held = [other(name, h) for name, h in heldout_scenarios(sc)]
    val = [other(name, h) for name, h in val_paths]
    return TuneResult(
        scenario=sc, tuned=tuned, before=before, after=after, heldout=tuple(held),
        best_cost_per_generation=tuple(history), candidates_run=run, rejected_by_quantizer=rejected,
        wall_time_s=time.perf_counter() - t0, engine=f"local (sim.batch.run_batch in this process, batch engine {resolve_engine('auto')})",
        before_run=before_run, after_run=after_run, groups=tuple(groups),
        validation=tuple(val), warm_generations=warm_generations if val_paths else 0, controller=controller,
    )


def path_geometry(sc: Scenario) -> dict[str, Any]:
    """What a validation or held-out path is (they are circles and lines, _steady_path): its
    kind, speed, turn rate, radius (None on a line) and turning side, and its duration."""
    tr = sc.trajectory
    w = float(tr.w_radps) if tr.kind == "circle" else 0.0
    return {
        "kind": tr.kind, "v_mps": float(tr.v_mps), "w_radps": w,
        "radius_m": abs(float(tr.v_mps) / w) if w else None,
        "turn": "left" if w > 0 else "right" if w < 0 else None,
        "duration_s": float(sc.duration_s),
    }


def geometry_text(g: dict[str, Any]) -> str:
    """One path's geometry in words: `circle r 0.80 m turning right at 0.30 m/s, 20 s`."""
    if g["radius_m"] is None:
        return f"{g['kind']} at {g['v_mps']:.3g} m/s, {g['duration_s']:g} s"
    return f"{g['kind']} r {g['radius_m']:.2f} m turning {g['turn']} at {g['v_mps']:.3g} m/s, {g['duration_s']:g} s"


def gain_values(tuned: Scenario, controller: str, groups: Sequence[str]) -> dict[tuple[str, str], float]:
    """(scenario table, key) -> value of every gain a search of `groups` could move."""
    return {("estimator" if s.group == "estimator" else f"gains.{s.group}", s.name): float(field_value(tuned, s))
            for s in searched_for(controller) if s.group in groups}


def all_gain_values(sc: Scenario) -> dict[tuple[str, str], Any]:
    """(table, key) -> value of every [gains.*] entry of sc (what `ddmr tune --apply` carries)."""
    import dataclasses

    out: dict[tuple[str, str], Any] = {}
    for group in dataclasses.fields(sc.gains):
        owner = getattr(sc.gains, group.name)
        for f in dataclasses.fields(owner):
            out[(f"gains.{group.name}", f.name)] = getattr(owner, f.name)
    return out


# The sections that say which robot a scenario is: gains carry over between scenarios only
# when these agree (the trajectory, load, start and rates may differ)
ROBOT_SECTIONS: tuple[str, ...] = ("robot", "motor", "drive")


def robot_difference(a: Scenario, b: Scenario) -> str | None:
    """The first key of ROBOT_SECTIONS whose value differs between a and b, with both values
    (None: the same robot)."""
    import dataclasses

    for section in ROBOT_SECTIONS:
        va, vb = getattr(a, section), getattr(b, section)
        if va == vb:
            continue
        if va is None or vb is None:
            return f"[{section}] is given in only one of them"
        for f in dataclasses.fields(va):
            x, y = getattr(va, f.name), getattr(vb, f.name)
            if x != y:
                return f"{section}.{f.name} differs: {x!r} in the first, {y!r} in the second"
    return None
