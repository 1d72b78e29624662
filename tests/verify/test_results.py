"""verify.results / `ddmr results`: docs/RESULTS.md from its runs, and the repository's copy
in step with the product (its presets, its command, a full run)."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.metrics import compute_metrics
from sim.params import GAIN_PRESETS
from verify.results import (
    CONFIGS,
    PRESETS,
    Results,
    markdown,
    preset_scenario,
    run_results,
    targets,
    write,
)

DOC = Path(__file__).resolve().parents[2] / "docs" / "RESULTS.md"


@pytest.fixture(scope="module")
def quick() -> Results:
    return run_results(quick=True)


def test_preset_scenario_takes_the_presets_gains() -> None:
    for p in PRESETS:
        sc = preset_scenario("paper-a", p)
        assert sc.gains_preset == p and sc.gains == GAIN_PRESETS[p]
    assert preset_scenario("paper-a", "quiet", encoder_cpr=4096).drive.encoder_cpr == 4096


def test_tables_hold_the_runs_figures(quick: Results) -> None:
    """A row of the paper-a table is the same run as `ddmr sim` makes: recomputed here."""
    row = next(r for r in quick.paper_a["65536 counts/rev"] if r.label == "eso-smc, quiet")
    sc = preset_scenario("paper-a", "quiet")
    m = compute_metrics(simulate(sc, make_controller("eso-smc", sc), duration_s=6.0))
    assert row.metrics.mean_abs_du_v == m.mean_abs_du_v and row.metrics.du_peak_v == m.du_peak_v
    md = markdown(quick)
    assert f"| eso-smc, quiet | {m.rms_position_error_m * 1e3:.3f} |" in md
    for title in ("## Targets (issue 25)", "## paper-a, 65536 counts/rev", "## paper-a, 4096 counts/rev",
                  "## paper-a, 4096 counts/rev, PLL bandwidth 150 rad/s",
                  "## Disturbance events", "## The load sweep", "## What the sweep's window measures",
                  "## Tuned against tuned (warehouse-push)", "## The twins, quiet preset (paper-a)",
                  "## The twins, gao preset (paper-a)"):
        assert title in md
    assert [label for label, _c, _p in CONFIGS] == [r.label for r in quick.paper_a["4096 counts/rev"]]
    # the matched-estimator run is the 4096-count scenario with only the PLL's bandwidth changed
    sc150 = next(r for r in quick.paper_a["4096 counts/rev, PLL bandwidth 150 rad/s"]
                 if r.label == "eso-smc, gao").result.scenario
    sc300 = next(r for r in quick.paper_a["4096 counts/rev"] if r.label == "eso-smc, gao").result.scenario
    assert sc150.estimator.bandwidth_radps == 150.0 and sc300.estimator.bandwidth_radps == 300.0
    assert replace(sc150, estimator=sc300.estimator) == sc300
    # the on-reference sweep is its own runs (a robot started on the path tracks closer) and its own table
    assert set(quick.sweep_on_reference) == set(quick.sweep)
    for label in quick.sweep:
        assert quick.sweep_on_reference[label]["median_rms_m"] < quick.sweep[label]["median_rms_m"]
    assert "The same sweep started on the reference" in md
    # the outer loop alone: paper-a by inner-loop model, and the perfect one over the sweep
    assert quick.outer_loop[0][0] == "perfect inner loop (V = V_p)" and len(quick.outer_loop) == 3
    o = quick.outer_loop_sweep
    assert o["cases"] == quick.sweep_cases and 0 <= o["wins"] <= o["cases"]
    assert f"in {o['wins']} of {o['cases']} cases" in md and "The outer loop alone" in md


def test_targets_are_judged_from_the_numbers(quick: Results) -> None:
    rows = targets(quick)
    by = {t: (m, ok) for t, m, ok in rows}
    # every event of every event scenario has its row, and "met" is the comparison itself
    n_events = sum(len(r[0].events) for r in quick.events.values())
    assert sum(1 for t in by if " better than the baseline (peak" in t) == 2 * n_events  # quiet and gao
    for t, (m, ok) in by.items():
        if "better than the baseline (peak" in t:
            q, b = (float(x) for x in re.findall(r"peak ([\d.]+) vs ([\d.]+) mm", m)[0])
            assert (not ok) or q < b
    for label in ("eso-smc, quiet", "eso-smc, gao"):  # both judged, each from its own runs
        q = quick.sweep[label]
        wins_ok = by[f"{label}: better than the baseline in >= 90 % of the sweep"][1]
        assert wins_ok == (q["wins"] >= 0.9 * quick.sweep_cases)
    # each side's search moved only its own inner loop's gains and kept the firmware's quantizer happy
    from firmware.fixed_controller import quantizer_accepts

    for t in quick.tuned:
        assert all(k.split(".")[0] in t["groups"] for k in t["gains"])
        tuned_sc = t["after"].result.scenario
        assert tuned_sc.gains.kinematic == t["before"].result.scenario.gains.kinematic
        assert quantizer_accepts(tuned_sc) is None
    # the twins ran and agree, for both judged presets
    assert set(quick.twins) == {"quiet", "gao"}
    for tw in quick.twins.values():
        assert tw["c"].get("mismatched_ticks") == 0
        assert tw["hil"]["matches_inprocess"] is True
        assert tw["compare"]["overflow_events"] == 0


def test_written_document_and_plots(quick: Results, tmp_path: Path) -> None:
    """verify.results.write, as `ddmr results --out DIR` calls it after the runs: RESULTS.md
    with its plots beside it (the CLI's own path: the bad --out test below)."""
    paths = write(quick, tmp_path)
    assert paths == [tmp_path / "RESULTS.md", tmp_path / "results" / "du_spectrum.png",
                     tmp_path / "results" / "events.png"]
    text = (tmp_path / "RESULTS.md").read_text()
    assert "a `--quick` run" in text and "![events](results/events.png)" in text
    for p in paths[1:]:
        assert p.stat().st_size > 10_000


def test_bad_out_is_a_named_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["results", "--quick", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err


def test_the_repositorys_copy_is_a_full_run_of_todays_presets() -> None:
    """docs/RESULTS.md: made by the full command (not --quick), over the 125-case sweep,
    with the presets' gains as they are now (a preset changed without `ddmr results --out
    docs` fails here), and its plots next to it."""
    text = DOC.read_text()
    assert "`ddmr results --out docs`" in text and "--quick` run" not in text
    assert "## The load sweep (125 cases" in text
    from sim.params import DEFAULT_GAIN_PRESET
    from verify.results import _gains_text

    for p in PRESETS:
        mark = " (the default)" if p == DEFAULT_GAIN_PRESET else ""
        assert f"| {p}{mark} | {_gains_text(p)} |" in text
    for png in re.findall(r"\]\((results/[\w.]+\.png)\)", text):
        assert (DOC.parent / png).is_file()


def test_every_table_row_has_its_headers_cells(quick: Results) -> None:
    """A '|' inside a cell (say "mean |du|") would split it: each row has as many cells as
    its table's header."""
    cells = None
    for line in markdown(quick).splitlines():
        if not line.startswith("|"):
            cells = None
            continue
        n = line.count("|")
        if cells is None:
            cells = n
        assert n == cells, line


def test_held_back_at_the_supply_the_integral_stays_off_its_clamp(quick: Results) -> None:
    """warehouse-blocked: 500 N against the robot for 1.5 s keeps both wheels at the supply
    for over a second (measured 1.47 s), and the SMC integral, frozen while saturated, stays
    far from its 0.5 clamp (measured 0.030 quiet) in both presets: the anti-windup's case."""
    runs = [r for r in quick.events["warehouse-blocked"] if r.controller == "eso-smc"]
    assert len(runs) == 3
    for r in runs:
        t_sat = float(np.count_nonzero(r.result.saturated)) * r.result.scenario.rates.inner_dt_s
        assert t_sat > 1.0
        assert r.smc_integral_peak is not None and r.smc_integral_peak < 0.2 * r.result.scenario.gains.smc.integral_limit
    assert "| warehouse-blocked | eso-smc, quiet |" in markdown(quick)
