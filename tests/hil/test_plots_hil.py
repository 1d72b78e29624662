"""`ddmr hil run` writes its plots and prints texts computed from the run (window, verdicts, warnings)."""

from __future__ import annotations

from pathlib import Path

from hil.cli.hil import format_summary, hil_targets
from hil.runner import HilRunConfig, run_hil

BOX = str(Path(__file__).resolve().parents[2] / "examples" / "box-12v.toml")  # the newcomer's robot


def test_short_run_writes_plots_and_honest_texts(tmp_path: Path) -> None:
    res = run_hil(HilRunConfig(scenario=BOX, bus="virtual", mode="lockstep", duration_s=1.0, out_dir=tmp_path))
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


def test_plots_can_be_turned_off(tmp_path: Path) -> None:
    s = run_hil(HilRunConfig(scenario="paper-a", bus="virtual", duration_s=0.2, out_dir=tmp_path, plots=False)).summary
    assert not (tmp_path / "xy.png").exists()
    assert "plot_xy" not in s["paths"]
