"""verify.compare and `ddmr compare`: short real runs of float vs fixed on the same closed loop."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli.main import main
from sim.scenario import load_scenario
from verify.compare import CompareResult, compare, report_markdown

BOX = str(Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "examples" / "box-12v.toml")  # the newcomer's robot

REQUIRED_KEYS = {
    "max_position_deviation_m", "rms_position_deviation_m", "max_voltage_deviation_v",
    "float_rms_position_error_m", "fixed_rms_position_error_m", "saturation_events", "overflow_events",
    "float_mean_abs_du_v", "fixed_mean_abs_du_v",
}


@pytest.fixture(scope="module")
def short_compare() -> CompareResult:
    return compare(load_scenario("figure8"), duration_s=2.0)


def test_fixed_stays_within_a_millimetre_of_float(short_compare: CompareResult) -> None:
    r = short_compare
    assert r.max_position_deviation_m < 1e-3
    assert r.overflow_events == 0
    assert r.position_deviation_m.shape == r.float_run.t_s.shape
    assert set(r.summary()) >= REQUIRED_KEYS
    # the deviation is measured, not zero: the two runs really are different controllers
    assert r.max_position_deviation_m > 0.0
    assert r.fixed_run.controller == "fixed" and r.float_run.controller == "eso-smc"
    # chatter of both, same definition (sim.metrics), and of the same size
    assert r.float_mean_abs_du_v > 0.0 and r.fixed_mean_abs_du_v > 0.0
    assert 0.5 < r.fixed_mean_abs_du_v / r.float_mean_abs_du_v < 2.0


def test_report_lists_every_signal_and_headroom(short_compare: CompareResult) -> None:
    md = report_markdown(short_compare)
    for d in short_compare.deviations:
        assert f"| {d.name} |" in md
    assert "| x1hat_v |" in md and "headroom" in md
    assert all(h.headroom_bits >= 0 or h.name == "e_th" for h in short_compare.headroom)


def test_cli_json_and_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rep"
    rc = main(["compare", "--scenario", "paper-a", "--duration", "0.5", "--out", str(out), "--json"])
    assert rc == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) >= REQUIRED_KEYS
    assert obj["max_position_deviation_m"] < 1e-3
    assert (out / "compare.md").read_text().startswith("# Fixed point vs float: paper-a")
    for png in ("compare_xy.png", "compare_deviation.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_unknown_scenario_is_a_user_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", "--scenario", "no-such-scenario", "--json"]) == 2
    assert "error" in capsys.readouterr().err


def test_report_texts_are_computed_from_the_run(short_compare: CompareResult) -> None:
    """The voltage explanation quotes this run's figures, the window is the one used, and
    each stated target gets a verdict that follows the figures."""
    r = short_compare
    md = report_markdown(r)
    assert "~1 V" not in md
    assert f"{r.max_voltage_deviation_v:.2f} V" in md and f"{r.floor_max_voltage_deviation_v:.2f} V" in md
    assert "t >= 5 s" not in md and "t = 0-" in md  # a 2 s run uses all of it
    assert "- PASS: max position deviation" in md
    assert "- PASS: no overflow events: 0" in md
    targets = r.summary()["targets"]
    assert isinstance(targets, list) and len(targets) == 3 and all(t["pass"] for t in targets)


def test_a_saturating_robot_says_so(tmp_path: Path) -> None:
    from sim.scenario import load_scenario as load

    r = compare(load(BOX), duration_s=1.5)
    md = report_markdown(r)
    assert r.saturation_events > 0  # its transient hits the 12 V supply
    assert f"with {r.saturation_events} fixed / {r.float_saturation_ticks} float ticks at the supply" in md


def _rms_verdict(r: CompareResult, *, float_m: float, fixed_m: float, floor_m: float) -> bool:
    import dataclasses

    from verify.compare import compare_targets

    moved = dataclasses.replace(r, float_rms_position_error_m=float_m, fixed_rms_position_error_m=fixed_m,
                                floor_max_position_deviation_m=floor_m)
    (verdict,) = [ok for key, _text, ok in compare_targets(moved) if key == "fixed_over_float_rms_error"]
    return verdict


def test_rms_target_has_the_floor_run_as_absolute_floor(short_compare: CompareResult) -> None:
    """The trial's well-tuned robot: 0.0061 vs 0.0052 mm is 17 % apart but both sit below the
    0.0105 mm floor, so it passes; a fixed run really worse (beyond 10 % and beyond the floor)
    fails, and so does one 20 % off when the floor is smaller than the difference."""
    assert _rms_verdict(short_compare, float_m=0.0052e-3, fixed_m=0.0061e-3, floor_m=0.0105e-3)
    assert not _rms_verdict(short_compare, float_m=0.0052e-3, fixed_m=0.0200e-3, floor_m=0.0105e-3)
    assert not _rms_verdict(short_compare, float_m=0.2000e-3, fixed_m=0.2400e-3, floor_m=0.0105e-3)
    assert _rms_verdict(short_compare, float_m=0.2000e-3, fixed_m=0.2150e-3, floor_m=0.0105e-3)  # 7.5 %
    md = report_markdown(short_compare)
    assert f"floor run's max position deviation {short_compare.floor_max_position_deviation_m * 1e3:.4f} mm" in md


def test_fixed_follows_float_with_a_boundary_layer() -> None:
    """gains.smc.boundary_layer in both twins: the fixed point stays within a millimetre of the
    float, and the layer quiets both alike (compared with the same run without it: Table 1's
    sgn(s), the paper preset)."""
    import dataclasses

    sc = load_scenario("figure8", gains_preset="paper")
    bl = dataclasses.replace(sc, gains=dataclasses.replace(
        sc.gains, smc=dataclasses.replace(sc.gains.smc, boundary_layer=0.01)))
    r = compare(bl, duration_s=2.0)
    r0 = compare(sc, duration_s=2.0)
    assert r.max_position_deviation_m < 1e-3 and r.overflow_events == 0
    assert r.float_mean_abs_du_v < 0.9 * r0.float_mean_abs_du_v
    assert r.fixed_mean_abs_du_v < 0.9 * r0.fixed_mean_abs_du_v
    assert 0.5 < r.fixed_mean_abs_du_v / r.float_mean_abs_du_v < 2.0


def test_fixed_follows_float_held_back_at_the_supply() -> None:
    """warehouse-blocked (500 N against the robot for 1.5 s, both wheels at the supply):
    the fixed point saturates as the float does and stays within a millimetre of it."""
    r = compare(load_scenario("warehouse-blocked"), duration_s=6.0)
    assert r.overflow_events == 0 and r.max_position_deviation_m < 1e-3
    assert r.float_saturation_ticks > 1000
