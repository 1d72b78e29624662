"""Uncertainty specs: which parameters of a robot are uncertain, and how (one TOML file each).

A spec names a base scenario (the controllers' nominal robot, gains, rates, initial state)
and, per uncertain parameter, a table `[section.key]` with a distribution:

    dist = "fixed"       value = V
    dist = "uniform"     range = [lo, hi]   (or rel = [a, b]: nominal * (1 + a) .. nominal * (1 + b))
    dist = "loguniform"  range | rel, lo > 0
    dist = "normal"      std = S (or std_rel: S = std_rel * nominal), mean = M (default: the
                         nominal), bounds range | rel (required: a truncated normal)
    dist = "choice"      values = [v1, v2, ...] (equally likely)

Integer parameters (drive.encoder_cpr, timing.feedback_delay_ticks) take fixed, choice or
uniform (every integer in [lo, hi] equally likely); trajectory.which takes choice of
scenario names (each brings its [trajectory] and [initial]). Top level: `name`,
`description`, `scenario`, `seed`, `sampling` ("lhs" or "random"), optional `samples`
(the default of --samples) and `duration_s`. Every bad key or value raises ConfigError
naming `file:section.key.field`, the value and what is allowed; every value a
distribution can produce must be one the scenario format accepts, so each sample can be
written out as a scenario file (studies.montecarlo.replay).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from sim.params import _ROBOT_RANGES, MAX_FEEDBACK_DELAY_TICKS
from sim.scenario import Scenario, list_scenarios, load_scenario, read_toml, scenario_path

SPEC_DIR = Path(__file__).resolve().parent / "specs"
SAMPLING_KINDS: tuple[str, ...] = ("lhs", "random")
DISTS: tuple[str, ...] = ("fixed", "uniform", "loguniform", "normal", "choice")
MAX_SAMPLES = 10_000_000


@dataclass(frozen=True)
class ParamInfo:
    """One parameter a spec can vary: its allowed range and kind."""

    lo: float
    hi: float
    kind: str = "float"  # "float", "int" or "name" (trajectory.which)
    unit: str = ""


def _param_table() -> dict[str, ParamInfo]:
    t: dict[str, ParamInfo] = {}
    for name, (lo, hi, lo_open) in _ROBOT_RANGES.items():
        # an open lower bound (mass > 0) is kept open by a tiny margin: a sample of
        # exactly 0 would be rejected by the scenario loader
        t[f"robot.{name}"] = ParamInfo(math.nextafter(lo, math.inf) if lo_open else lo, hi)
    t["load.d_m"] = ParamInfo(0.0, 1.0, unit="m")
    t["load.alpha_deg"] = ParamInfo(-180.0, 180.0, unit="deg")
    t["load.ml_kg"] = ParamInfo(0.0, 1000.0, unit="kg")
    t["load.placed_s"] = ParamInfo(0.0, 3600.0, unit="s")
    t["drive.supply_v"] = ParamInfo(math.nextafter(0.0, 1.0), 1000.0, unit="V")
    t["drive.encoder_cpr"] = ParamInfo(16, 1 << 22, kind="int")
    t["timing.feedback_delay_ticks"] = ParamInfo(0, MAX_FEEDBACK_DELAY_TICKS, kind="int")
    t["trajectory.which"] = ParamInfo(0, 0, kind="name")
    t["trajectory.speed_scale"] = ParamInfo(0.01, 10.0)
    return t


PARAMS: dict[str, ParamInfo] = _param_table()
SECTIONS: tuple[str, ...] = tuple(dict.fromkeys(k.split(".")[0] for k in PARAMS))


@dataclass(frozen=True, kw_only=True)
class Dist:
    """One parameter's distribution (values already in absolute units)."""

    param: str
    dist: str
    lo: float = 0.0  # bounds (uniform, loguniform, normal); value for fixed
    hi: float = 0.0
    mean: float = 0.0
    std: float = 0.0
    values: tuple[Any, ...] = ()  # choice (names for trajectory.which)

    @property
    def varied(self) -> bool:
        if self.dist == "fixed":
            return False
        if self.dist == "choice":
            return len(set(self.values)) > 1
        return self.hi > self.lo


@dataclass(frozen=True, kw_only=True)
class UncertaintySpec:
    name: str
    description: str
    scenario: Scenario  # the base: nominal robot, gains, rates, load, drive
    scenario_ref: str  # as written in the spec (a shipped name or a path)
    seed: int
    sampling: str
    dists: tuple[Dist, ...]  # in PARAMS order
    samples: int = 1000
    duration_s: float | None = None
    trajectories: tuple[Scenario, ...] = field(default=())  # trajectory.which choices, loaded
    scenario_file: Path | None = None  # where the base scenario was read (for replay files)
    trajectory_files: tuple[Path, ...] = field(default=())
    source: str = ""

    @property
    def varied(self) -> tuple[Dist, ...]:
        return tuple(d for d in self.dists if d.varied)

    def dist(self, param: str) -> Dist | None:
        for d in self.dists:
            if d.param == param:
                return d
        return None

    @property
    def run_duration_s(self) -> float:
        return self.scenario.duration_s if self.duration_s is None else self.duration_s


def list_specs() -> list[str]:
    return sorted(p.stem for p in SPEC_DIR.glob("*.toml"))


def spec_path(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    path = Path(text)
    if not (text.endswith(".toml") or path.is_file()):
        if text not in list_specs():
            raise ConfigError("--spec", text, f"one of {', '.join(list_specs())} or a path to a .toml file")
        path = SPEC_DIR / f"{text}.toml"
    if not path.is_file():
        raise ConfigError("--spec", text, "an existing .toml file")
    return path


def load_spec(name_or_path: str | Path) -> UncertaintySpec:
    """Load a shipped spec by name or any spec file by path (ConfigError on any problem)."""
    path = spec_path(name_or_path)
    return parse_spec(read_toml(path), path.name, base_dir=path.parent)


# --- parsing ---------------------------------------------------------------------------


def _num(v: object, where: str, allowed: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(where, v, allowed)
    return float(v)


def _pair(v: object, where: str, allowed: str) -> tuple[float, float]:
    if not isinstance(v, list) or len(v) != 2:
        raise ConfigError(where, v, allowed)
    a, b = (_num(x, where, allowed) for x in v)
    if a > b:
        raise ConfigError(where, v, allowed)
    return a, b


def _nominal(param: str, sc: Scenario) -> float | None:
    sec, key = param.split(".")
    if sec == "robot":
        return float(getattr(sc.robot, key))
    if param == "load.alpha_deg":
        return None  # an angle has no relative spread
    if sec == "load" and key in ("d_m", "ml_kg"):
        return float(getattr(sc.load, key))
    if param == "drive.supply_v":
        return sc.drive.supply_v
    if param == "trajectory.speed_scale":
        return 1.0
    return None


def _parse_dist(param: str, tbl: object, where: str, sc: Scenario) -> Dist:
    info = PARAMS[param]
    if not isinstance(tbl, dict):
        raise ConfigError(where, tbl, "a table with dist = one of " + ", ".join(DISTS))
    dist = tbl.get("dist")
    allowed_dists = {"float": DISTS, "int": ("fixed", "uniform", "choice"), "name": ("choice",)}[info.kind]
    if dist not in allowed_dists:
        raise ConfigError(f"{where}.dist", dist if dist is not None else "<missing>", f"one of {', '.join(allowed_dists)}")
    keys = {"fixed": {"value"}, "uniform": {"range", "rel"}, "loguniform": {"range", "rel"},
            "normal": {"range", "rel", "mean", "std", "std_rel"}, "choice": {"values"}}[dist] | {"dist"}
    for k in tbl:
        if k not in keys:
            raise ConfigError(f"{where}.{k}", tbl[k], f"no such key for dist = {dist!r}; known keys: {', '.join(sorted(keys))}")
    lo_ok, hi_ok = info.lo, info.hi
    rng = f"[{lo_ok:g}, {hi_ok:g}]" + (f" {info.unit}" if info.unit else "")
    if info.kind == "int":
        rng = f"integers in [{int(lo_ok)}, {int(hi_ok)}]"

    def check_value(v: object, w: str) -> float:
        if info.kind == "int":
            if isinstance(v, bool) or not isinstance(v, int) or not lo_ok <= v <= hi_ok:
                raise ConfigError(w, v, rng)
            return float(v)
        x = _num(v, w, f"a finite number in {rng}")
        if not lo_ok <= x <= hi_ok:
            raise ConfigError(w, v, f"a finite number in {rng}")
        return x

    if dist == "fixed":
        if "value" not in tbl:
            raise ConfigError(f"{where}.value", "<missing>", f"required for dist = 'fixed': {rng}")
        v = check_value(tbl["value"], f"{where}.value")
        return Dist(param=param, dist=dist, lo=v, hi=v, values=(v,))
    if dist == "choice":
        vals = tbl.get("values")
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"{where}.values", vals if vals is not None else "<missing>", "a non-empty list")
        if info.kind == "name":
            names = list_scenarios()
            for v in vals:
                if not isinstance(v, str) or not (v in names or v.endswith(".toml")):
                    raise ConfigError(f"{where}.values", v, f"scenario names ({', '.join(names)}) or .toml paths")
            return Dist(param=param, dist=dist, values=tuple(vals))
        return Dist(param=param, dist=dist, values=tuple(check_value(v, f"{where}.values") for v in vals))
    # bounded distributions
    if ("range" in tbl) == ("rel" in tbl):
        raise ConfigError(where, "range and rel" if "range" in tbl else "<neither range nor rel>",
                          "exactly one of range = [lo, hi] or rel = [a, b] (nominal * (1 + a) .. (1 + b))")
    nominal = _nominal(param, sc)
    if "range" in tbl:
        lo, hi = _pair(tbl["range"], f"{where}.range", f"[lo, hi] with lo <= hi inside {rng}")
    else:
        if nominal is None or info.kind == "int":
            raise ConfigError(f"{where}.rel", tbl["rel"], "range = [lo, hi] (this parameter has no nominal value to scale)")
        a, b = _pair(tbl["rel"], f"{where}.rel", "[a, b] with -1 < a <= b (fractions of the nominal value)")
        if a <= -1.0:
            raise ConfigError(f"{where}.rel", tbl["rel"], "[a, b] with -1 < a <= b (fractions of the nominal value)")
        lo, hi = nominal * (1.0 + a), nominal * (1.0 + b)
    where_b = f"{where}.{'range' if 'range' in tbl else 'rel'}"
    for v in (lo, hi):
        if info.kind == "int":
            if v != int(v):
                raise ConfigError(where_b, [lo, hi], rng)
            check_value(int(v), where_b)
        elif not lo_ok <= v <= hi_ok:
            raise ConfigError(where_b, [lo, hi], f"bounds inside {rng}")
    if dist == "loguniform" and lo <= 0.0:
        raise ConfigError(where_b, [lo, hi], "bounds > 0 for dist = 'loguniform'")
    if dist != "normal":
        return Dist(param=param, dist=dist, lo=lo, hi=hi)
    if ("std" in tbl) == ("std_rel" in tbl):
        raise ConfigError(f"{where}.std", "<missing>" if "std" not in tbl else "std and std_rel",
                          "exactly one of std (absolute) or std_rel (a fraction of the nominal)")
    if "std" in tbl:
        std = _num(tbl["std"], f"{where}.std", "a finite number > 0")
    else:
        if nominal is None:
            raise ConfigError(f"{where}.std_rel", tbl["std_rel"], "std (this parameter has no nominal value)")
        std = _num(tbl["std_rel"], f"{where}.std_rel", "a finite number > 0") * abs(nominal)
    if not std > 0.0:
        raise ConfigError(f"{where}.std", std, "a finite number > 0")
    if "mean" in tbl:
        mean = _num(tbl["mean"], f"{where}.mean", f"a finite number in {rng}")
    elif nominal is not None:
        mean = nominal
    else:
        raise ConfigError(f"{where}.mean", "<missing>", "required (this parameter has no nominal value)")
    return Dist(param=param, dist=dist, lo=lo, hi=hi, mean=mean, std=std)


_TOP = {"name", "description", "scenario", "seed", "sampling", "samples", "duration_s", *SECTIONS}


def parse_spec(doc: dict[str, Any], src: str, *, base_dir: Path | None = None) -> UncertaintySpec:
    p = f"{src}:"
    for k in doc:
        if k not in _TOP:
            raise ConfigError(f"{p}{k}", doc[k], f"no such key; known keys: {', '.join(sorted(_TOP))}")
    for k in ("name", "description", "scenario"):
        if not isinstance(doc.get(k), str):
            raise ConfigError(f"{p}{k}", doc.get(k, "<missing>"), "required: a string")
    seed = doc.get("seed", "<missing>")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ConfigError(f"{p}seed", seed, "required: an integer in [0, 2^63)")
    sampling = doc.get("sampling", "lhs")
    if sampling not in SAMPLING_KINDS:
        raise ConfigError(f"{p}sampling", sampling, f"one of {', '.join(SAMPLING_KINDS)}")
    samples = doc.get("samples", 1000)
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_SAMPLES:
        raise ConfigError(f"{p}samples", samples, f"an integer in [1, {MAX_SAMPLES}]")

    def resolve(ref: str) -> str:
        # a relative .toml path in a spec is relative to the spec file
        if ref.endswith(".toml") and base_dir is not None and not Path(ref).is_absolute():
            return str(base_dir / ref)
        return ref

    try:
        base = load_scenario(resolve(doc["scenario"]))
    except ConfigError as exc:
        raise ConfigError(f"{p}scenario", doc["scenario"], f"a loadable scenario ({exc})") from None
    duration = doc.get("duration_s")
    if duration is not None:
        duration = _num(duration, f"{p}duration_s", "seconds in [0.01, 3600]")
        if not 0.01 <= duration <= 3600.0:
            raise ConfigError(f"{p}duration_s", duration, "seconds in [0.01, 3600]")
    dists: dict[str, Dist] = {}
    for sec in SECTIONS:
        tbl = doc.get(sec, {})
        if not isinstance(tbl, dict):
            raise ConfigError(f"{p}{sec}", tbl, "a table of parameters")
        known = sorted(k.split(".")[1] for k in PARAMS if k.startswith(sec + "."))
        for key, sub in tbl.items():
            if key not in known:
                raise ConfigError(f"{p}{sec}.{key}", sub, f"no such parameter; known in [{sec}]: {', '.join(known)}")
            dists[f"{sec}.{key}"] = _parse_dist(f"{sec}.{key}", sub, f"{p}{sec}.{key}", base)
    ordered = tuple(dists[k] for k in PARAMS if k in dists)
    spec = UncertaintySpec(
        name=doc["name"], description=doc["description"], scenario=base, scenario_ref=doc["scenario"],
        seed=seed, sampling=sampling, dists=ordered, samples=samples, duration_s=duration, source=src,
    )
    which = spec.dist("trajectory.which")
    trajs: tuple[Scenario, ...] = ()
    if which is not None:
        loaded = []
        for ref in which.values:
            try:
                loaded.append(load_scenario(resolve(ref)))
            except ConfigError as exc:
                raise ConfigError(f"{p}trajectory.which.values", ref, f"a loadable scenario ({exc})") from None
        trajs = tuple(loaded)
        which = Dist(param=which.param, dist="choice", values=tuple(resolve(v) for v in which.values))
        ordered = tuple(which if d.param == "trajectory.which" else d for d in ordered)
    spec = dataclasses.replace(
        spec, dists=ordered, trajectories=trajs, scenario_file=scenario_path(resolve(doc["scenario"])),
        trajectory_files=tuple(scenario_path(v) for v in (which.values if which is not None else ())),
    )
    check_derived(spec, p)
    return spec


def check_derived(spec: UncertaintySpec, p: str) -> None:
    """Values that combine several parameters must still load as a scenario."""
    dur = spec.run_duration_s
    placed = spec.dist("load.placed_s")
    if placed is not None:
        hi = max(placed.values) if placed.dist == "choice" else placed.hi
        if hi > dur:
            raise ConfigError(f"{p}load.placed_s", hi, f"times in [0, {dur:g}] s (the run's duration)")
    scale = spec.dist("trajectory.speed_scale")
    if scale is None:
        return
    s_lo, s_hi = (min(scale.values), max(scale.values)) if scale.dist == "choice" else (scale.lo, scale.hi)
    for sc in spec.trajectories or (spec.scenario,):
        t = sc.trajectory
        if t.route is not None:
            raise ConfigError(f"{p}trajectory.speed_scale", f"{sc.name} is a {t.kind} route",
                              "a circle, line or figure8 trajectory (a route's speeds come from its limits: "
                              "vary trajectory.which over route scenarios instead)")
        if t.kind in ("circle", "line"):
            for s in (s_lo, s_hi):
                if not 0.01 <= t.v_mps * s <= 5.0 or not -20.0 <= t.w_radps * s <= 20.0:
                    raise ConfigError(f"{p}trajectory.speed_scale", s,
                                      f"a scale keeping {sc.name}'s v_mps * s in [0.01, 5] and w_radps * s in [-20, 20]")
        else:
            for s in (s_lo, s_hi):
                if not 1.0 <= t.period_s / s <= 3600.0:
                    raise ConfigError(f"{p}trajectory.speed_scale", s,
                                      f"a scale keeping {sc.name}'s period_s / s in [1, 3600]")
