"""Scenario files: shipped ones load; bad ones name file:field, value and allowed range."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from common.errors import ConfigError
from sim.scenario import SCENARIO_DIR, list_scenarios, load_scenario

PAPER_A = (SCENARIO_DIR / "paper-a.toml").read_text()


def test_shipped_scenarios() -> None:
    names = list_scenarios()
    for required in ("paper-a", "paper-b", "unloaded", "load-step", "figure8", "line", "disturbance"):
        assert required in names
    a, b = load_scenario("paper-a"), load_scenario("paper-b")
    assert (a.load.d_m, a.load.ml_kg) == (0.05, 2.0)
    assert a.load.alpha_rad == pytest.approx(math.radians(30.0))
    assert a.initial.theta_rad == pytest.approx(math.radians(15.0))  # "15 rad" read as degrees
    assert b.load.d_m > a.load.d_m and b.load.alpha_rad < 0
    assert load_scenario("load-step").load_step_s == 10.0


def test_load_by_path(tmp_path: Path) -> None:
    p = tmp_path / "mine.toml"
    p.write_text(PAPER_A.replace('name = "paper-a"', 'name = "mine"'))
    assert load_scenario(p).name == "mine"
    assert load_scenario(str(p)).source == "mine.toml"


def _bad(tmp_path: Path, text: str) -> ConfigError:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    return ei.value


@pytest.mark.parametrize(
    ("old", "new", "field", "value_text", "allowed_text"),
    [
        ("d_m = 0.05", "d_m = 0.05\nd_mm = 3", "bad.toml:load.d_mm", "3", "known keys"),
        ("d_m = 0.05", "d_m = 2.5", "bad.toml:load.d_m", "2.5", "[0.0, 1.0]"),
        ("d_m = 0.05", "d_m = nan", "bad.toml:load.d_m", "nan", "finite"),
        ("ml_kg = 2.0", "ml_kg = inf", "bad.toml:load.ml_kg", "inf", "finite"),
        ("ml_kg = 2.0", 'ml_kg = "two"', "bad.toml:load.ml_kg", "'two'", "number"),
        ("alpha_deg = 30.0", "alpha_deg = 270.0", "bad.toml:load.alpha_deg", "270.0", "[-180.0, 180.0]"),
        ("alpha_deg = 30.0\n", "", "bad.toml:load.alpha_deg", "<missing>", "required"),
        ('kind = "circle"', 'kind = "spiral"', "bad.toml:trajectory.kind", "'spiral'", "circle, line, figure8"),
        ("w_radps = 0.6", "w_radps = 0.6\namplitude_m = 1.0", "bad.toml:trajectory.amplitude_m", "1.0", "known keys"),
        ("duration_s = 20.0", "duration_s = -1.0", "bad.toml:duration_s", "-1.0", "[0.01, 3600.0]"),
        ("duration_s = 20.0", "duration_s = 20.0\n[rates]\ninner_hz = 1000.5", "bad.toml:rates.inner_hz", "1000.5", "integer"),
        ("duration_s = 20.0", "duration_s = 20.0\n[rates]\ninner_hz = 1050", "bad.toml:rates.inner_hz", "1050", "multiple of outer_hz"),
        ("duration_s = 20.0", "duration_s = 20.0\n[drive]\nsupply_v = -24.0", "bad.toml:drive.supply_v", "-24.0", "(0.0, 1000.0]"),
        ("duration_s = 20.0", "duration_s = 20.0\n[gains.eso]\nbeta1 = 3.0", "bad.toml:gains.eso.beta1", "3.0", "beta1_per_s"),
        ("duration_s = 20.0", "duration_s = 20.0\n[load_step]\nt_s = 30.0", "bad.toml:load_step.t_s", "30.0", "[0.0, 20.0]"),
        ("duration_s = 20.0", "duration_s = 20.0\ncolour = 1", "bad.toml:colour", "1", "known keys"),
        ("duration_s = 20.0", "duration_s = 20.0\n[gains.smc]\nboundary_layer = -0.01", "bad.toml:gains.smc.boundary_layer",
         "-0.01", "[0.0, 10.0]"),
        ("duration_s = 20.0", 'duration_s = 20.0\n[gains]\npreset = "loud"', "bad.toml:gains.preset", "'loud'",
         "one of paper, quiet"),
        ("duration_s = 20.0", 'duration_s = 20.0\n[gains]\npreset = "quiet"\n[gains.smc]\nh_1 = 3.0',
         "bad.toml:gains.smc.h_1", "3.0", "h1"),
    ],
)
def test_bad_file_names_field_value_and_range(
    tmp_path: Path, old: str, new: str, field: str, value_text: str, allowed_text: str
) -> None:
    assert old in PAPER_A
    err = _bad(tmp_path, PAPER_A.replace(old, new, 1))
    assert err.field == field
    msg = str(err)
    assert field in msg and value_text in msg and allowed_text in msg


def test_missing_section_and_syntax_error(tmp_path: Path) -> None:
    start = PAPER_A.index("[initial]")
    end = PAPER_A.index("[trajectory]")
    err = _bad(tmp_path, PAPER_A[:start] + PAPER_A[end:])
    assert err.field == "bad.toml:initial" and "required" in str(err)
    err = _bad(tmp_path, "name = \n")
    assert err.field == "bad.toml" and "valid TOML" in str(err)


def test_unknown_scenario_name_lists_the_choices() -> None:
    with pytest.raises(ConfigError) as ei:
        load_scenario("paper-z")
    assert "paper-a" in str(ei.value) and "paper-z" in str(ei.value)


def test_gain_preset_fills_the_gains_the_file_leaves_out(tmp_path: Path) -> None:
    """[gains] preset = "quiet": its SMC values where the file gives none, the file's own
    where it does; the other tables keep Table 1; no preset is gao, "paper" is Table 1,
    and load_scenario's gains_preset overrides the file's."""
    from sim.params import GAIN_PRESETS, Gains

    assert load_scenario("paper-a").gains == GAIN_PRESETS["gao"] and load_scenario("paper-a").gains_preset == "gao"
    paper = load_scenario("paper-a", gains_preset="paper")
    assert paper.gains == Gains() and paper.gains_preset == "paper"
    p = tmp_path / "q.toml"
    p.write_text(PAPER_A + '\n[gains]\npreset = "quiet"\n\n[gains.smc]\nh2_per_s = 30.0\n')
    assert load_scenario(p, gains_preset="paper").gains.smc.h2_per_s == 30.0  # the file's own table still wins
    sc = load_scenario(p)
    quiet = GAIN_PRESETS["quiet"]
    assert sc.gains_preset == "quiet"
    assert sc.gains.smc.boundary_layer == quiet.smc.boundary_layer == 0.02
    assert (sc.gains.smc.h1, sc.gains.smc.delta) == (quiet.smc.h1, quiet.smc.delta)
    assert sc.gains.smc.h2_per_s == 30.0
    assert sc.gains.eso == Gains().eso and sc.gains.baseline == Gains().baseline
