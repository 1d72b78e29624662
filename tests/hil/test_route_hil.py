"""A route over the bus: the lockstep HIL run of warehouse-aisle (kind path) matches the
in-process run bit for bit, as the other trajectory kinds do in test_runner.py. The
reference samples come from the same sim.reference table on both sides."""

from __future__ import annotations

from pathlib import Path

from hil.runner import HilRunConfig, run_hil


def test_warehouse_aisle_lockstep_matches_inprocess(tmp_path: Path) -> None:
    s = run_hil(HilRunConfig(scenario="warehouse-aisle", bus="virtual", mode="lockstep", duration_s=1.5,
                             out_dir=tmp_path, plots=True)).summary
    assert s["steps"] == 1500
    assert s["matches_inprocess"] is True, {k: s.get(k) for k in ("first_mismatch_step", "end_reason", "timeouts")}
    assert s["crc_errors"] == 0 and s["counter_errors"] == 0 and s["timeouts"] == 0
    assert s["rms_position_error_m"] == s["inprocess_rms_position_error_m"]
    assert (tmp_path / "xy.png").is_file()  # drawn over the route (sim.plots.plot_xy)
