"""`ddmr scenario check` lists a scenario's events; `ddmr sim` reports each event's figures."""

from __future__ import annotations

import json

import pytest

from cli.main import main


def test_scenario_check_lists_the_events(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "check", "warehouse-push"]) == 0
    text = capsys.readouterr().out
    assert "events (2; the figures above are without them):" in text
    assert "[0] t = 3 s: push 150 N at -90 deg from the heading for 0.2 s" in text
    assert "[1] t = 6 s: push 100 N at 180 deg from the heading for 1 s" in text
    assert main(["scenario", "check", "warehouse-ramp", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["events"] == [{"t_s": 2.5, "kind": "slope", "angle_deg": 5.0, "direction_deg": 180.0},
                             {"t_s": 6.0, "kind": "slope", "angle_deg": 0.0, "direction_deg": 180.0}]


def test_scenario_check_of_a_file_without_events_says_nothing_of_them(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "check", "paper-a"]) == 0
    assert "events" not in capsys.readouterr().out


def test_sim_reports_each_event(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", "warehouse-pickup", "--controller", "baseline", "--duration", "3.5",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    first, pick = out["events"]
    assert (first["kind"], first["t_s"], pick["kind"], pick["t_s"]) == ("load", 0.0, "load", 3.0)
    assert pick["window_end_s"] == pytest.approx(3.499)  # the run ends 0.5 s after the pick-up
    assert 0.0 < pick["peak_position_error_m"] < 0.01 and pick["recovery_1cm_s"] == 0.0
    assert pick["integral_position_error_2s_m_s"] > 0.0
    assert main(["sim", "--scenario", "warehouse-pickup", "--duration", "1.0"]) == 0
    text = capsys.readouterr().out
    assert "event 0 (load at 0 s): peak " in text and "event 1 (load at 3 s): after the run's end" in text
