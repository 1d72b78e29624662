"""studies.study_encoders and `ddmr study encoders`: a small real grid, the pick, the files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cli.main import main
from studies.study_encoders import grid, pick_default, run_cell


def test_grid_covers_every_combination_once() -> None:
    cells = grid(scenarios=("paper-a", "figure8"), encoder_cprs=(1024, 4096), inner_rates_hz=(500, 1000),
                 estimators=("count-difference", "pll"), controllers=("eso-smc", "baseline"),
                 pll_bandwidths_radps=(200.0, 300.0))
    assert len(cells) == 2 * 2 * 2 * (1 + 2) * 2
    assert len({c.label for c in cells}) == len(cells)


def test_pll_bandwidth_is_lowered_to_the_guard_at_low_rates() -> None:
    (cell,) = grid(scenarios=("paper-a",), encoder_cprs=(4096,), inner_rates_hz=(200,), estimators=("pll",),
                   controllers=("baseline",), duration_s=0.3)
    row = run_cell(cell)
    assert row["pll_bandwidth_radps"] == 100.0 and row["variant"] == "pll 300"


def test_small_study_picks_the_pll_and_writes_its_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """paper-a at 4096 counts, 1 kHz, the default (gao) gains: the count difference misses
    the study's 1 V mean step (3.1 V measured over 20 s; 8.8 V with the paper preset), the PLL meets
    both targets, so the pick is the PLL."""
    rc = main(["study", "encoders", "--out", str(tmp_path), "--scenario", "paper-a", "--cpr", "4096",
               "--inner-hz", "1000", "--controller", "eso-smc", "--duration", "6", "--jobs", "1"])
    assert rc == 0
    data = json.loads((tmp_path / "encoders.json").read_text())
    rows = {r["variant"]: r for r in data["rows"]}
    assert rows["count-difference"]["mean_abs_du_v"] > 2.0
    assert rows["pll 300"]["mean_abs_du_v"] < 1.0 and rows["pll 300"]["rms_position_error_m"] < 1e-3
    assert data["chosen_estimator"] == "pll 300"
    assert pick_default(data["rows"])[0] == "pll 300"
    assert (tmp_path / "encoders.png").stat().st_size > 0
    cap = capsys.readouterr()
    assert "Chosen default: **pll 300**" in cap.out and (tmp_path / "encoders.md").read_text() in cap.out
    assert "2/2 done" in cap.err  # the progress display


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--cpr", "5"], "--cpr = 5"),
        (["--inner-hz", "150"], "--inner-hz = 150"),
        (["--jobs", "0"], "--jobs = 0"),
        (["--pll-bw", "-1"], "--pll-bw = -1.0"),
        (["--scenario", "nope"], "scenario = 'nope'"),
        (["--estimator", "kalman"], "invalid choice"),
    ],
)
def test_bad_arguments_exit_2_without_traceback(tmp_path: Path, args: list[str], needle: str) -> None:
    res = subprocess.run([sys.executable, "-m", "cli.main", "study", "encoders", "--out", str(tmp_path), *args],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and needle in res.stderr and "Traceback" not in res.stderr
