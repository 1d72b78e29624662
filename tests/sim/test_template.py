"""`scenario_toml` writes a file that loads back to the same parameters, showing every key."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from sim.scenario import list_scenarios, load_scenario
from sim.schema import SECTIONS
from sim.template import scenario_toml


@pytest.mark.parametrize("name", list_scenarios())
def test_template_round_trips(tmp_path: Path, name: str) -> None:
    sc = load_scenario(name)
    p = tmp_path / "t.toml"
    p.write_text(scenario_toml(sc), encoding="utf-8")
    back = load_scenario(p)
    assert replace(back, source="") == replace(sc, source="")


def test_template_shows_every_key() -> None:
    text = scenario_toml(load_scenario("paper-a"))
    for sec in SECTIONS:
        if sec.name:
            assert f"[{sec.name}]" in text
        for k in sec.keys:
            assert f"{k.key} = " in text, (sec.name, k.key)


def test_no_section_title_says_optional_twice() -> None:
    """The template adds "(optional)" to every optional section's title itself: a title that
    carries it as well would read "(optional) (optional)"."""
    from sim.schema import SECTIONS
    from sim.template import scenario_toml

    assert [s.name for s in SECTIONS if "(optional)" in s.title] == []
    text = scenario_toml(load_scenario("disturbance"))
    assert "(optional) (optional)" not in text and "# --- Wheel torque disturbance" in text
