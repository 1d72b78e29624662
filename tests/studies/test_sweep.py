"""studies.sweep grid, summary and `ddmr sweep` (CLI, JSON, files, errors)."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from common.errors import ConfigError
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.metrics import compute_metrics
from sim.params import LoadOffset
from sim.scenario import load_scenario
from studies.sweep import SweepSpec, parse_range, run_sweep


@pytest.mark.parametrize(
    ("text", "expected"),
    [("0:0.1", (0.0, 0.1)), ("0.05", (0.05, 0.05)), ("0.1:0.1", (0.1, 0.1)), ("1e-2:2e-2", (0.01, 0.02))],
)
def test_parse_range_accepts(text: str, expected: tuple[float, float]) -> None:
    assert parse_range("--d", text, 0.0, 1.0, "m") == expected


@pytest.mark.parametrize("text", ["0.2:0.1", "x", "1:2:3", "nan", "-0.1:0.1", "0:2", "", "0:inf"])
def test_parse_range_rejects_with_field_value_and_range(text: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_range("--d", text, 0.0, 1.0, "m")
    assert exc.value.field == "--d"
    assert exc.value.value == text
    assert "0 <= A <= B <= 1 [m]" in exc.value.allowed


def test_grid_is_n_per_varied_axis() -> None:
    spec = SweepSpec(d_m=(0.0, 0.1), alpha_deg=(-30.0, 30.0), ml_kg=(0.0, 2.0), n_per_axis=3)
    assert spec.n_cases == 27 and spec.shape == (3, 3, 3)
    c = spec.cases()
    assert c.n == 27
    # C order over (d, alpha, m_l): m_l varies fastest
    np.testing.assert_allclose(c.ml_kg[:3], [0.0, 1.0, 2.0])
    np.testing.assert_allclose(c.d_m[::9], [0.0, 0.05, 0.1])
    np.testing.assert_allclose(np.degrees(c.alpha_rad[:9:3]), [-30.0, 0.0, 30.0])
    fixed = dataclasses.replace(spec, ml_kg=(2.0, 2.0))
    assert fixed.n_cases == 9 and fixed.shape == (3, 3, 1)
    assert np.all(fixed.cases().ml_kg == 2.0)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"n_per_axis": 0}, "--n"),
        ({"n_per_axis": 47}, "--n"),  # 47^3 > 100,000 cases
        ({"controllers": ("pid",)}, "--controller"),
        ({"duration_s": 0.0}, "--duration"),
        ({"d_m": (0.2, 0.1)}, "--d"),
        ({"alpha_deg": (-200.0, 0.0)}, "--alpha"),
    ],
)
def test_spec_validation(changes: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        dataclasses.replace(SweepSpec(), **changes).validate()  # type: ignore[arg-type]
    assert exc.value.field == field


def test_sweep_worst_case_matches_the_scalar_simulator() -> None:
    """The map's worst RMS is a real case: re-running it with sim.closed_loop gives the same number."""
    spec = SweepSpec(d_m=(0.0, 0.12), alpha_deg=(-60.0, 60.0), ml_kg=(1.0, 1.0), n_per_axis=2, duration_s=0.4)
    seen: list[float] = []
    res = run_sweep(spec, progress=seen.append)
    assert seen[-1] == 1.0 and all(a <= b for a, b in itertools.pairwise(seen))
    s = res.summary()
    assert s["n"] == 4 and s["grid_shape"] == [2, 2, 1]
    assert math.isfinite(s["robot_steps_per_s"]) and s["robot_steps_per_s"] > 0
    assert set(s["controllers"]) == {"eso-smc", "baseline"}
    for ctl, cs in s["controllers"].items():
        grid = res.grid(ctl, "rms_position_error_m")
        assert cs["rms_position_error_m"] == float(grid.max())
        w = cs["worst_case"]
        sc0 = load_scenario("paper-a")
        sc = dataclasses.replace(
            sc0, load=LoadOffset(d_m=w["d_m"], alpha_rad=math.radians(w["alpha_deg"]), ml_kg=w["ml_kg"])
        )
        m = compute_metrics(simulate(sc, make_controller(ctl, sc), duration_s=0.4))
        assert cs["rms_position_error_m"] == pytest.approx(m.rms_position_error_m, rel=1e-9)
        assert cs["mean_abs_du_v"] == float(np.max(res.results[ctl].mean_abs_du_v)) > 0.0
    assert "| eso-smc |" in res.markdown()


def test_cli_json_and_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sw"
    rc = main(["sweep", "--d", "0:0.1", "--alpha", "0:45", "--ml", "2", "--n", "2", "--duration", "0.2",
               "--controller", "both", "--out", str(out), "--json"])
    assert rc == 0
    cap = capsys.readouterr()
    s = json.loads(cap.out)
    assert s["n"] == 4
    assert s["robot_steps_per_s"] > 0
    for ctl in ("eso-smc", "baseline"):
        v = s["controllers"][ctl]["rms_position_error_m"]
        assert isinstance(v, float) and math.isfinite(v) and v > 0
    assert "100%" in cap.err  # the progress display ends on stderr
    for name in ("sweep.json", "sweep.md", "sweep.npz", "sweep_rms_position_error_m.png",
                 "sweep_settling_time_s.png", "sweep_time_saturated_s.png"):
        assert (out / name).stat().st_size > 0, name
    assert json.loads((out / "sweep.json").read_text())["n"] == 4
    with np.load(out / "sweep.npz") as z:
        assert z["eso_smc_rms_position_error_m"].shape == (2, 2, 1)


def test_cli_single_controller(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sweep", "--d", "0.05", "--alpha", "30", "--ml", "0:2", "--n", "2", "--duration", "0.1",
               "--controller", "baseline", "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert list(s["controllers"]) == ["baseline"] and s["n"] == 2


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--d", "0.3:0.1"], "--d = '0.3:0.1' is invalid: allowed A:B or A with 0 <= A <= B <= 1 [m]"),
        (["--alpha=-270:0"], "--alpha = '-270:0' is invalid: allowed A:B or A with -180 <= A <= B <= 180 [deg]"),
        (["--ml", "abc"], "--ml = 'abc' is invalid"),
        (["--n", "0"], "--n = 0 is invalid"),
        (["--duration", "-1"], "--duration = -1.0 is invalid"),
    ],
)
def test_cli_bad_ranges_exit_2(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert "Traceback" not in err


def test_alpha_is_an_angle_no_duplicate_at_180() -> None:
    spec = SweepSpec(d_m=(0.05, 0.05), alpha_deg=(-180.0, 180.0), ml_kg=(1.0, 1.0), n_per_axis=4)
    assert spec.axis_values("alpha_deg").tolist() == [-180.0, -90.0, 0.0, 90.0]
    assert spec.n_cases == 4
    half = dataclasses.replace(spec, alpha_deg=(-90.0, 90.0), n_per_axis=3)
    assert half.axis_values("alpha_deg").tolist() == [-90.0, 0.0, 90.0]  # both ends kept


def test_negative_alpha_range_parses_and_cases_are_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sw"
    rc = main(["sweep", "--d", "0.05", "--alpha", "-45:45", "--ml", "0:2", "--n", "2", "--duration", "0.3",
               "--controller", "eso-smc", "--out", str(out), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["grid"]["alpha_deg"] == [-45.0, 45.0]
    assert s["scenario_case"] == {"d_m": 0.05, "alpha_deg": pytest.approx(30.0), "ml_kg": 2.0}
    lines = (out / "sweep_cases.csv").read_text().splitlines()
    assert lines[0].startswith("case,d_m,alpha_deg,ml_kg,eso-smc.rms_position_error_m")
    assert len(lines) == 1 + 4
    rows = [ln.split(",") for ln in lines[1:]]
    assert {float(r[2]) for r in rows} == {-45.0, 45.0}
    md = (out / "sweep_cases.md").read_text().splitlines()
    assert len(md) == 2 + 4 and md[0].startswith("| case | d [m] | alpha [deg]")
    # the CSV's RMS is the JSON's worst case, same digits
    worst = s["controllers"]["eso-smc"]["rms_position_error_m"]
    assert max(float(r[4]) for r in rows) == worst


def test_sweep_in_chunks_on_the_executor_matches_one_batch() -> None:
    """Chunked on the montecarlo engine (serial here; tests/studies/montecarlo runs the same
    Executor.map on a real LocalCluster) gives the one-batch figures bit for bit."""
    from studies.executor import Executor

    spec = SweepSpec(d_m=(0.0, 0.1), alpha_deg=(-90.0, 90.0), ml_kg=(2.0, 2.0), n_per_axis=3, duration_s=0.3)
    ref = run_sweep(spec)
    with Executor("serial") as ex:
        got = run_sweep(spec, executor=ex, chunk=4)
    for c in spec.controllers:
        for m in ("rms_position_error_m", "settling_time_s", "max_abs_voltage_v", "time_saturated_s", "diverged"):
            a, b = getattr(ref.results[c], m), getattr(got.results[c], m)
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (c, m)
