"""`ddmr hil run` writes its plots and prints texts computed from the run (window, verdicts, warnings)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cli.hil import format_summary, hil_targets
from cli.main import main
from hil.runner import HilRunConfig, run_hil

BOX = str(Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "examples" / "box-12v.toml")  # the newcomer's robot


def test_short_run_writes_plots_and_honest_texts(tmp_path: Path) -> None:
    res = run_hil(HilRunConfig(scenario=BOX, bus="virtual", mode="lockstep", duration_s=1.0, out_dir=tmp_path,
                                plots=True))
    s = res.summary
    for name in ("xy.png", "errors.png", "voltages.png", "timing.png"):
        assert (tmp_path / name).stat().st_size > 10_000
        assert s["paths"][f"plot_{name[:-4]}"] == str(tmp_path / name)
    text = format_summary(s)
    assert "after 5 s" not in text
    assert "(t = 0-0.999 s;" in text
    # box-12v at 1 kHz with 8192 counts: the scenario's warning reaches the HIL output
    assert any(w.startswith("poor encoder/rate pairing") for w in s["warnings"])
    assert "warning: poor encoder/rate pairing" in text
    verdicts = dict(hil_targets(s))
    rms_line = next(t for t in verdicts if t.startswith("tracking RMS"))
    assert verdicts[rms_line] == (s["rms_position_error_m"] < 1e-3)
    assert ("PASS" if verdicts[rms_line] else "FAIL") + ": " + rms_line in text


def test_cli_writes_plots_unless_told_not_to(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hil", "run", "--bus", "virtual", "--duration", "0.2", "--out", str(tmp_path / "a")]) == 0
    assert (tmp_path / "a" / "timing.png").stat().st_size > 0
    assert "xy/errors/voltages/timing.png" in capsys.readouterr().out
    assert main(["hil", "run", "--bus", "virtual", "--duration", "0.2", "--out", str(tmp_path / "b"), "--no-plots"]) == 0
    assert not (tmp_path / "b" / "xy.png").exists()
    # the library writes none unless asked (bench, tests and the VM runs stay fast)
    s = run_hil(HilRunConfig(scenario="paper-a", bus="virtual", duration_s=0.2, out_dir=tmp_path / "c")).summary
    assert "plot_xy" not in s["paths"] and not (tmp_path / "c" / "xy.png").exists()
