"""Disturbance events over the bus: the drive emulator (hil.plant_node) runs sim.plant, so a
lockstep HIL run of a scenario with all four event kinds matches the in-process run bit for
bit, and the HIL plots mark the events."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from hil.runner import HilRunConfig, run_hil
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.metrics import compute_metrics
from sim.scenario import SCENARIO_DIR, load_scenario

EVENTS = """
[[events]]
t_s = 0.3
kind = "push"
force_n = 150.0
direction_deg = -90.0
duration_s = 0.2

[[events]]
t_s = 0.6
kind = "slope"
angle_deg = 5.0
direction_deg = 180.0

[[events]]
t_s = 0.9
kind = "friction"
mu = 0.03

[[events]]
t_s = 1.2
kind = "load"
ml_kg = 0.0
d_m = 0.0
alpha_deg = 0.0
"""


def test_a_run_with_every_event_kind_lockstep_matches_inprocess(tmp_path: Path) -> None:
    text = (SCENARIO_DIR / "warehouse-push.toml").read_text(encoding="utf-8")
    head, _, _ = text.partition("[[events]]")
    path = tmp_path / "events-short.toml"
    path.write_text(head.replace("duration_s = 11.0", "duration_s = 1.5") + EVENTS, encoding="utf-8")
    sc = load_scenario(path)
    assert [e.kind for e in sc.events] == ["push", "slope", "friction", "load"]
    s = run_hil(HilRunConfig(scenario=str(path), bus="virtual", mode="lockstep", out_dir=tmp_path, plots=True)).summary
    assert s["steps"] == 1500 and s["complete"] is True
    assert s["matches_inprocess"] is True, {k: s.get(k) for k in ("first_mismatch_step", "end_reason", "timeouts")}
    assert s["rms_position_error_m"] == s["inprocess_rms_position_error_m"]
    assert (tmp_path / "voltages.png").is_file()
    calm = dataclasses.replace(sc, events=())  # the events act on the emulated plant
    m = compute_metrics(simulate(calm, make_controller("eso-smc", calm)))
    assert abs(m.rms_position_error_m - s["rms_position_error_m"]) > 1e-6
