"""`ddmr sim`, `ddmr study rates`, `ddmr paper`: JSON keys, files, exit codes, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cli.main import main

ROOT = Path(__file__).resolve().parents[2]
KEYS = {"scenario", "controller", "rms_position_error_m", "max_position_error_m", "settling_time_s",
        "rms_velocity_error", "max_abs_voltage_v"}


def _ddmr(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=ROOT, capture_output=True, text=True)


def test_sim_json_and_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "--scenario", "paper-a", "--controller", "baseline", "--duration", "6", "--json",
               "--out", str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert KEYS <= set(out)
    assert (out["scenario"], out["controller"]) == ("paper-a", "baseline")
    assert out["rms_position_error_m"] < 0.01
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scenario_params"]["load"]["d_m"] == 0.05
    for f in ("timeseries.npz", "xy.png", "errors.png", "velocities.png", "eso.png", "voltages.png"):
        assert (tmp_path / f).stat().st_size > 0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["sim", "--scenario", "nope"], "scenario = 'nope'"),
        (["sim", "--scenario", "paper-a", "--duration", "-3"], "--duration = -3.0"),
        (["sim", "--scenario", "paper-a", "--controller", "pid"], "invalid choice"),
        (["sim", "--scenario", "paper-a", "--gains-preset", "fast"], "--gains-preset: invalid choice: 'fast'"),
        (["sim"], "required"),
        (["study", "rates", "--out", "/tmp/x", "--inner-hz", "150"], "--inner-hz = 150"),
    ],
)
def test_bad_arguments_exit_2_without_traceback(args: list[str], needle: str) -> None:
    res = _ddmr(*args)
    assert res.returncode == 2
    assert needle in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize(("flag", "preset", "phi"), [([], "gao", 0.02), (["--gains-preset", "paper"], "paper", 0.0)])
def test_gains_preset_flag_overrides_the_scenarios(capsys: pytest.CaptureFixture[str], flag: list[str], preset: str,
                                                   phi: float) -> None:
    """paper-a has no [gains] preset: gao by default, Table 1 with --gains-preset paper."""
    assert main(["sim", "--scenario", "paper-a", "--duration", "0.5", "--json", *flag]) == 0
    sp = json.loads(capsys.readouterr().out)["scenario_params"]
    assert sp["gains_preset"] == preset and sp["gains"]["smc"]["boundary_layer"] == phi


def test_bad_scenario_file_exits_2(tmp_path: Path) -> None:
    p = tmp_path / "x.toml"
    p.write_text("name = 'x'\n")
    res = _ddmr("sim", "--scenario", str(p))
    assert res.returncode == 2 and "x.toml:description" in res.stderr and "Traceback" not in res.stderr


def test_study_rates_small_sweep(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["study", "rates", "--out", str(tmp_path), "--inner-hz", "100", "500", "--cpr", "65536",
               "--duration", "12"])
    assert rc == 0
    data = json.loads((tmp_path / "rates.json").read_text())
    by_hz = {r["inner_hz"]: r for r in data["rows"]}
    assert by_hz[100]["diverged_at_s"] is not None  # forward-Euler ESO at beta1 T = 3
    assert by_hz[500]["rms_position_error_m"] < 1e-3
    assert data["recommended_inner_hz"] == 500
    assert (tmp_path / "rates.png").stat().st_size > 0 and "| 500 | 65536 |" in capsys.readouterr().out


@pytest.mark.slow
def test_paper(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["paper", "--out", str(tmp_path)]) == 0
    md = (tmp_path / "paper_metrics.md").read_text()
    assert "| paper-a | eso-smc |" in md and "| paper-b | eso-smc |" in md
    for f in ("fig4a_xy.png", "fig4a_errors.png", "fig4b_xy.png", "fig4b_errors.png"):
        assert (tmp_path / f).stat().st_size > 0


def test_sim_summary_reports_time_at_the_limits(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """paper-a with a 1 A current limit (the paper's motor) on a 0.05 traction floor."""
    text = (ROOT / "sim" / "scenarios" / "paper-a.toml").read_text(encoding="utf-8")
    text += ("\n[motor]\ntorque_constant_nm_per_a = 0.05\nback_emf_v_per_radps = 0.05\n"
             "winding_resistance_ohm = 2.34375\ngear_ratio = 30.0\n"
             "[drive]\ncurrent_limit_a = 1.0\n[robot]\ntraction_mu = 0.05\n")
    path = tmp_path / "slippery.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["sim", "--scenario", str(path), "--duration", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    lim = out["limits"]
    assert set(lim) == {"time_current_limited_r_s", "time_current_limited_l_s", "time_slipping_r_s", "time_slipping_l_s"}
    assert all(0.0 < v <= 0.5 for v in lim.values())
    assert any(w.startswith("at the current limit (+/-1 A)") for w in out["warnings"])
    assert any(w.startswith("wheels slipping (traction_mu 0.05)") for w in out["warnings"])
    assert main(["sim", "--scenario", "paper-a", "--duration", "0.2", "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert set(plain["limits"].values()) == {0.0}
    assert not [w for w in plain["warnings"] if "current limit" in w or "slipping" in w]
