"""From samples to what runs: per-trajectory base scenarios and sim.batch inputs, and back
to a scenario file per sample (the replay of a worst case).

One function per direction, both from the same per-sample values with the same float
arithmetic (speed scale: v * s, w * s, figure-8 period / s; alpha: math.radians of the
degrees the file holds), so a sample's scenario file loads into exactly the values its
batch lane ran with.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.batch import CaseParams, LoadCases
from sim.scenario import Scenario, read_toml
from studies.montecarlo.sampling import Samples
from studies.montecarlo.spec import UncertaintySpec

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


def group_scenario(spec: UncertaintySpec, group: int) -> Scenario:
    """The base scenario with trajectory.which choice `group`'s trajectory and initial state."""
    sc = spec.scenario
    if spec.trajectories:
        t = spec.trajectories[group]
        sc = dataclasses.replace(sc, trajectory=t.trajectory, initial=t.initial)
    dur = spec.run_duration_s
    return dataclasses.replace(sc, duration_s=dur)


def groups(spec: UncertaintySpec, samples: Samples) -> list[tuple[int, I64]]:
    """(trajectory choice, lane indices) for each choice present in `samples`."""
    if "trajectory.which" not in samples.values:
        return [(0, np.arange(samples.n))]
    which = samples.values["trajectory.which"].astype(np.int64)
    return [(g, np.nonzero(which == g)[0]) for g in range(len(spec.trajectories)) if np.any(which == g)]


def _scaled_trajectory(sc: Scenario, s: F64) -> dict[str, F64]:
    t = sc.trajectory
    if t.kind == "circle":
        return {"v_mps": t.v_mps * s, "w_radps": t.w_radps * s}
    if t.kind == "line":
        return {"v_mps": t.v_mps * s}
    return {"period_s": t.period_s / s}


def batch_inputs(spec: UncertaintySpec, sc: Scenario, vals: dict[str, F64], n: int) -> tuple[LoadCases, CaseParams]:
    """sim.batch inputs for n lanes of one group (`vals`: this group's sample values)."""
    ld = sc.load

    def col(key: str, default: float) -> F64:
        v = vals.get(key)
        return np.full(n, default) if v is None else np.asarray(v, dtype=np.float64)

    if "load.alpha_deg" in vals:
        alpha = np.array([math.radians(a) for a in vals["load.alpha_deg"].tolist()])
    else:
        alpha = np.full(n, ld.alpha_rad)
    cases = LoadCases(d_m=col("load.d_m", ld.d_m), alpha_rad=alpha, ml_kg=col("load.ml_kg", ld.ml_kg))
    robot = {k.split(".")[1]: np.asarray(v, dtype=np.float64) for k, v in vals.items() if k.startswith("robot.")}

    def opt_int(key: str) -> I64 | None:
        return vals[key].astype(np.int64) if key in vals else None

    params = CaseParams(
        plant_robot=robot or None,
        supply_v=np.asarray(vals["drive.supply_v"], dtype=np.float64) if "drive.supply_v" in vals else None,
        encoder_cpr=opt_int("drive.encoder_cpr"),
        load_step_s=np.asarray(vals["load.placed_s"], dtype=np.float64) if "load.placed_s" in vals else None,
        feedback_delay_ticks=opt_int("timing.feedback_delay_ticks"),
        trajectory=_scaled_trajectory(sc, vals["trajectory.speed_scale"]) if "trajectory.speed_scale" in vals else None,
    )
    return cases, params


# --- one sample as a scenario file ------------------------------------------------------


def sample_document(spec: UncertaintySpec, row: dict[str, float], *, name: str, description: str) -> dict[str, Any]:
    """The scenario document (a TOML table tree) of one sample."""
    assert spec.scenario_file is not None
    doc = copy.deepcopy(read_toml(spec.scenario_file))
    group = int(row.get("trajectory.which", 0))
    if spec.trajectory_files:
        tdoc = read_toml(spec.trajectory_files[group])
        doc["trajectory"] = copy.deepcopy(tdoc["trajectory"])
        doc["initial"] = copy.deepcopy(tdoc["initial"])
    doc["name"] = name
    doc["description"] = description
    doc["duration_s"] = spec.run_duration_s
    for key, v in row.items():
        sec, field = key.split(".")
        if sec == "robot":
            doc.setdefault("plant_robot", {})[field] = v
        elif key == "load.placed_s":
            doc["load_step"] = {"t_s": v}
        elif sec == "load":
            doc["load"][field] = v
        elif key == "drive.supply_v":
            doc.setdefault("drive", {})["supply_v"] = v
        elif key == "drive.encoder_cpr":
            doc.setdefault("drive", {})["encoder_cpr"] = int(v)
        elif key == "timing.feedback_delay_ticks":
            doc.setdefault("drive", {})["feedback_delay_ticks"] = int(v)
        elif key == "trajectory.speed_scale":
            t = doc["trajectory"]
            if t["kind"] in ("circle", "line"):
                t["v_mps"] = float(t["v_mps"]) * v
                if t["kind"] == "circle":
                    t["w_radps"] = float(t["w_radps"]) * v
            else:
                t["period_s"] = float(t["period_s"]) / v
    return doc


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"non-finite value {v!r} has no scenario-file form")
        return repr(v)  # shortest repr: reads back to the same double
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string (same escapes)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def dump_toml(doc: dict[str, Any], *, header: str = "") -> str:
    """A table tree of scalars, lists and tables as TOML (values first, then sub-tables)."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []

    def emit(tbl: dict[str, Any], path: str) -> None:
        scalars = {k: v for k, v in tbl.items() if not isinstance(v, dict)}
        subs = {k: v for k, v in tbl.items() if isinstance(v, dict)}
        if path and (scalars or not subs):
            lines.append("")
            lines.append(f"[{path}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {_toml_value(v)}")
        for k, v in subs.items():
            emit(v, f"{path}.{k}" if path else k)

    emit(doc, "")
    return "\n".join(lines) + "\n"
