"""A scenario as commented TOML: every key of sim.schema with its unit, range and meaning.

`scenario_toml(sc)` writes a Scenario back as a file that sim.scenario loads to the same
parameters (tests/sim/test_template.py); optional sections the scenario does not use
(and the other trajectory kinds' keys) are written commented out, so the template shows
every key.
"""

from __future__ import annotations

import json
import math

from sim.params import DEFAULT_GAIN_PRESET, MotorDatasheet
from sim.scenario import Scenario
from sim.schema import SECTIONS, KeySpec, SectionSpec, default_of

# The paper's motor as a datasheet gives it; shown commented out when a scenario has no [motor].
PAPER_MOTOR = MotorDatasheet(
    torque_constant_nm_per_a=0.05, back_emf_v_per_radps=0.05, winding_resistance_ohm=2.34375,
    gear_ratio=30.0, gear_efficiency=1.0,
)
# Shown (commented out) for the keys of the trajectory kinds a scenario does not use.
_OTHER_KIND_EXAMPLES: dict[str, object] = {
    "x0_m": 0.0, "y0_m": 0.0, "theta0_deg": 0.0, "v_mps": 0.4, "w_radps": 0.6, "amplitude_m": 1.2, "period_s": 20.0,
    "points_m": [[0.0, 0.0], [3.0, 0.0], [3.0, 2.0]], "file": "route.csv", "v_max_mps": 0.8, "a_max_mps2": 0.5,
    "j_max_mps3": 1.0, "a_lat_max_mps2": 0.3, "w_max_radps": 1.0, "corner_radius_m": 0.3, "route_point": "axle",
}
_ROUTE_LIMITS = ("v_max_mps", "a_max_mps2", "j_max_mps3", "a_lat_max_mps2", "w_max_radps")
# Shown (commented out) for the limits a scenario leaves off (sim.params: None).
_OFF_EXAMPLES: dict[str, object] = {"traction_mu": 0.6, "current_limit_a": 10.0}


def _value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        text = f"{v:.12g}"
        return text if any(c in text for c in ".en") else text + ".0"
    return json.dumps(v)


def _deg(rad: float) -> float:
    return round(math.degrees(rad), 9)


def section_values(sc: Scenario, name: str) -> dict[str, object] | None:
    """The values a scenario gives a section's keys; None if the scenario has no such section."""
    tr = sc.trajectory
    if name == "":
        return {"name": sc.name, "description": sc.description, "duration_s": sc.duration_s}
    if name == "robot":
        return {f: getattr(sc.robot, f) for f in vars(sc.robot)}
    if name == "motor":
        return None if sc.motor is None else dict(vars(sc.motor))
    if name == "load":
        return {"d_m": sc.load.d_m, "alpha_deg": _deg(sc.load.alpha_rad), "ml_kg": sc.load.ml_kg}
    if name == "initial":
        i = sc.initial
        return {"x_m": i.x_m, "y_m": i.y_m, "theta0_deg": _deg(i.theta_rad), "v_mps": i.v_mps, "w_radps": i.w_radps}
    if name == "trajectory" and tr.route is not None:
        # a path's waypoints go inline (the template then needs no CSV beside it)
        out: dict[str, object] = {"kind": tr.kind}
        if tr.kind == "path":
            out["points_m"] = [list(p) for p in tr.route.waypoints]
            out["corner_radius_m"] = tr.corner_radius_m
        else:
            out["file"] = tr.file
        out.update({k: getattr(tr, k) for k in _ROUTE_LIMITS if tr.kind == "path" or k != "j_max_mps3"})
        out["route_point"] = tr.route_point
        return out
    if name == "trajectory":
        return {"kind": tr.kind, "x0_m": tr.x0_m, "y0_m": tr.y0_m, "theta0_deg": _deg(tr.theta0_rad),
                "v_mps": tr.v_mps, "w_radps": tr.w_radps, "amplitude_m": tr.amplitude_m, "period_s": tr.period_s}
    if name == "gains":
        return {"preset": sc.gains_preset}
    if name.startswith("gains."):
        return dict(vars(getattr(sc.gains, name.split(".", 1)[1])))
    if name == "rates":
        return dict(vars(sc.rates))
    if name == "drive":
        return dict(vars(sc.drive))
    if name == "estimator":
        return dict(vars(sc.estimator))
    if name == "load_step":
        return None if sc.load_step_s is None else {"t_s": sc.load_step_s}
    if name == "disturbance":
        d = sc.disturbance
        return None if d is None else dict(vars(d))
    if name == "plant_robot":
        return None if sc.plant_robot is None else dict(vars(sc.plant_robot))
    raise KeyError(name)


def _example_values(sc: Scenario, name: str) -> dict[str, object]:
    """Values shown (commented out) for an optional section the scenario does not use."""
    if name == "motor":
        return dict(vars(PAPER_MOTOR))
    if name == "load_step":
        return {"t_s": round(sc.duration_s / 2.0, 3)}
    if name == "plant_robot":
        return dict(vars(sc.robot))
    if name == "disturbance":
        return {"kind": "wheel-torque-sine", "amplitude_nm": 0.3, "frequency_hz": 0.5,
                "start_s": round(sc.duration_s / 2.0, 3)}
    return {}


# One of each kind, shown commented out in a scenario without events (every key appears).
_EVENT_EXAMPLES: tuple[dict[str, object], ...] = (
    {"t_s": 8.0, "kind": "load", "ml_kg": 6.0, "d_m": 0.08, "alpha_deg": 180.0},
    {"t_s": 10.0, "kind": "push", "force_n": 40.0, "direction_deg": 90.0, "duration_s": 0.5},
    {"t_s": 12.0, "kind": "slope", "angle_deg": 3.0, "direction_deg": 180.0},
    {"t_s": 14.0, "kind": "friction", "mu": 0.03, "traction_mu": 0.4},
)


def _event_lines(sc: Scenario, sec: SectionSpec) -> list[str]:
    """[[events]]: the key comments, then the scenario's events (or one example per kind, commented out)."""
    from sim.events import file_values

    lines = [f"# --- {sec.title} (optional)", f"# {sec.note}"]
    lines += [_comment(sec, k) for k in sec.keys]
    tables = [file_values(e) for e in sc.events]
    pre = "" if tables else "# "
    for tbl in tables or list(_EVENT_EXAMPLES):
        lines.append(f"{pre}[[{sec.name}]]")
        lines += [f"{pre}{k} = {_value(v)}" for k, v in tbl.items()]
    lines.append("")
    return lines


def _comment(sec: SectionSpec, k: KeySpec, preset: str = DEFAULT_GAIN_PRESET) -> str:
    unit = f" [{k.unit}]" if k.unit else ""
    dflt = default_of(sec, k, preset=preset)  # the file's own `[gains] preset`
    if k.required:
        tail = "required"
    elif k.default_text:
        tail = f"default {k.default_text}"
    elif dflt is None:
        tail = "default off (key left out)" if k.key in _OFF_EXAMPLES else "required"
    else:
        tail = f"default {_value(dflt)}"
    kinds = f"; {'/'.join(k.kinds)} only" if k.kinds else ""
    return f"# {k.key}{unit}: {k.meaning}. {k.range_text()}, {tail}{kinds}"


def scenario_toml(sc: Scenario, *, header: tuple[str, ...] = ()) -> str:
    """The scenario as a commented TOML file with every key of docs/SCENARIOS.md; `header`
    lines go first, as comments."""
    lines = [f"# {h}" for h in header] + [
        f"# Scenario {sc.name}: every key with its unit, range and meaning (docs/SCENARIOS.md).",
        "# Check it with `ddmr scenario check FILE`; optional sections are commented out.",
        "",
    ]
    for sec in SECTIONS:
        if sec.array:
            lines += _event_lines(sc, sec)
            continue
        vals = section_values(sc, sec.name)
        active = vals is not None
        if vals is None:
            vals = _example_values(sc, sec.name)
        pre = "" if active else "# "
        if sec.name:
            lines.append(f"# --- {sec.title}{'' if sec.required else ' (optional)'}")
            if sec.note:
                lines.append(f"# {sec.note}")
            lines.append(f"{pre}[{sec.name}]")
        for k in sec.keys:
            lines.append(_comment(sec, k, sc.gains_preset))
            off = not active
            if sec.name == "trajectory" and k.kinds and sc.trajectory.kind not in k.kinds:
                off = True
            if sec.name == "trajectory" and k.key not in vals and sc.trajectory.route is not None:
                off = True  # path: points_m inline, file shown commented out
            if sec.name == "robot" and sc.motor is not None and k.key in ("M1_nm_per_v", "M2_nms_per_rad"):
                off = True  # converted from [motor]; giving both is an error
            v = vals.get(k.key)
            if sec.name == "trajectory" and off:
                v = _OTHER_KIND_EXAMPLES.get(k.key, v)
            if v is None and k.key in _OFF_EXAMPLES:  # an optional limit left off: shown commented out
                off, v = True, _OFF_EXAMPLES[k.key]
            if v is None:
                continue
            lines.append(f"{'# ' if off else ''}{k.key} = {_value(v)}")
        lines.append("")
    return "\n".join(lines)
