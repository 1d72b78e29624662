"""A route over the bus: a lockstep HIL run of a whole route with 90-degree corners and a
U-turn (kind path) matches the in-process run bit for bit, as the other trajectory kinds do
in test_runner.py, within the supply. The reference samples come from the same
sim.reference table on both sides."""

from __future__ import annotations

from pathlib import Path

from hil.runner import HilRunConfig, run_hil
from sim.scenario import load_scenario

UTURN = Path(__file__).resolve().parent / "data" / "uturn-short.toml"


def test_a_whole_uturn_route_lockstep_matches_inprocess(tmp_path: Path) -> None:
    sc = load_scenario(str(UTURN))
    route = sc.trajectory.route
    assert route is not None
    s = run_hil(HilRunConfig(scenario=str(UTURN), bus="virtual", mode="lockstep", out_dir=tmp_path, plots=True)).summary
    assert s["steps"] == round(sc.duration_s * 1000) and s["complete"] is True
    assert s["matches_inprocess"] is True, {k: s.get(k) for k in ("first_mismatch_step", "end_reason", "timeouts")}
    assert s["crc_errors"] == 0 and s["counter_errors"] == 0 and s["timeouts"] == 0
    assert s["rms_position_error_m"] == s["inprocess_rms_position_error_m"]
    assert s["max_position_error_m"] < 5e-3  # tracked through both corners, not just along the first leg
    assert (tmp_path / "xy.png").is_file()  # drawn over the route (sim.plots.plot_xy)
