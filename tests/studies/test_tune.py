"""studies.tune and `ddmr tune`: candidates as batch lanes equal scalar runs; the search keeps only
gains the fixed-point quantizer takes, never returns worse than its start, writes its outputs."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from cli.tune import quantizer_accepts
from common.errors import ConfigError
from sim.batch import LoadCases, run_batch
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.params import EstimatorParams, Rates
from sim.scenario import Scenario, load_scenario
from studies.tune import (
    SEARCHED,
    Score,
    _lane_scenario,
    bounds,
    cost,
    default_groups,
    heldout_scenarios,
    score_lanes,
    score_scalar,
    search_vector,
    tune,
    validation_cost,
    validation_scenarios,
    with_vector,
)

BOX = str(Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "examples" / "box-12v.toml")


@pytest.fixture(scope="module")
def short_box() -> Scenario:
    return replace(load_scenario(BOX), duration_s=6.0)


@pytest.fixture(scope="module")
def short_pll_box() -> Scenario:
    """The same robot with the default estimator, the PLL (box-12v.toml runs count differences),
    and Table 1's gains (the premise below was measured with them)."""
    sc = replace(load_scenario(BOX, gains_preset="paper"), duration_s=6.0, estimator=EstimatorParams())
    assert sc.estimator.kind == "pll"
    return sc


BW = SEARCHED.index(next(s for s in SEARCHED if s.group == "estimator"))


def test_each_lane_is_a_scalar_run_of_its_own_gains(short_box: Scenario) -> None:
    x0 = search_vector(short_box)
    xs = np.array([x0, x0 * 1.3, x0 * 0.7])
    lanes = score_lanes(short_box, xs)
    for i in range(3):
        ref = score_scalar(with_vector(short_box, xs[i]))
        # batch vs scalar: numpy's tanh/power differ from libm by an ulp (tests/sim/test_batch.py)
        assert lanes[i].rms_m == pytest.approx(ref.rms_m, rel=1e-6)
        assert lanes[i].mean_abs_du_v == pytest.approx(ref.mean_abs_du_v, rel=1e-6)
        assert lanes[i].time_saturated_s == pytest.approx(ref.time_saturated_s, abs=2e-3)
    assert lanes[1].rms_m != lanes[0].rms_m  # the lanes really ran different gains


def test_the_pll_bandwidth_reaches_each_lane(short_pll_box: Scenario) -> None:
    """Lanes that differ only in the PLL bandwidth: each lane's trace is the scalar run of
    its own bandwidth, and the traces differ."""
    sc = replace(short_pll_box, duration_s=1.5)
    x0 = search_vector(sc)
    assert x0[BW] == 300.0
    xs = np.repeat(x0[None, :], 3, axis=0)
    xs[1, BW], xs[2, BW] = 120.0, 500.0
    n = xs.shape[0]
    ld = sc.load
    res = run_batch(_lane_scenario(sc, xs), LoadCases.from_lists([ld.d_m] * n, [ld.alpha_rad] * n, [ld.ml_kg] * n),
                    record=True)
    tr = res.trace
    assert tr is not None
    for i in range(n):
        one = with_vector(sc, xs[i])
        assert one.estimator.bandwidth_radps == xs[i, BW] and one.gains == sc.gains
        r = simulate(one, make_controller("eso-smc", one))
        np.testing.assert_array_equal(tr.enc_r[:, i], r.enc_r)
        np.testing.assert_allclose(tr.u_r_v[:, i], r.u_r_v, rtol=0, atol=1e-9)
        np.testing.assert_allclose(tr.u_l_v[:, i], r.u_l_v, rtol=0, atol=1e-9)
    for i in (1, 2):
        assert np.max(np.abs(tr.u_r_v[:, i] - tr.u_r_v[:, 0])) > 1e-3


def test_a_lane_bandwidth_past_the_guard_is_refused(short_pll_box: Scenario) -> None:
    xs = search_vector(short_pll_box)[None, :].repeat(2, axis=0)
    xs[1, BW] = 501.0  # inner 1 kHz: bw <= 500 rad/s
    with pytest.raises(ConfigError, match=r"estimator\.bandwidth_radps"):
        score_lanes(short_pll_box, xs)


def test_the_search_keeps_the_pll_guard(short_pll_box: Scenario) -> None:
    """At 500 Hz the guard is bw <= 250 rad/s: the search box ends there, and every candidate
    offered to the quantizer (and so every one simulated) is inside it."""
    sc = replace(short_pll_box, rates=Rates(inner_hz=500, outer_hz=100),
                 estimator=EstimatorParams(bandwidth_radps=200.0))
    assert default_groups(sc) == ("eso", "smc", "kinematic", "estimator")
    assert bounds(sc)[1][BW] == 250.0
    seen: list[float] = []

    def accept(c: Scenario) -> str | None:
        seen.append(c.estimator.bandwidth_radps)
        return quantizer_accepts(c)

    res = tune(sc, accept=accept, population=8, generations=2, seed=5, groups=("estimator",), validation=False)
    assert res.groups == ("estimator",) and res.validation == ()
    assert len(set(seen)) > 5 and max(seen) <= 250.0 and min(seen) >= 30.0
    assert res.tuned.gains == sc.gains and res.tuned.estimator.bandwidth_radps <= 250.0
    assert quantizer_accepts(res.tuned) is None


def test_a_short_pll_tune_improves_its_own_objective(short_pll_box: Scenario) -> None:
    # the objective here is the training path's cost alone (the validation paths' constraints
    # need a longer search than a test's to pay off; test_cli_json_and_files runs them)
    res = tune(short_pll_box, accept=quantizer_accepts, population=8, generations=2, seed=1, validation=False)
    assert res.groups == ("eso", "smc", "kinematic", "estimator") and res.validation == ()
    start = score_lanes(short_pll_box, search_vector(short_pll_box)[None, :])[0]
    assert res.best_cost_per_generation[-1] < cost(start, start)
    assert search_vector(res.tuned)[BW] != 300.0 or res.tuned.gains != short_pll_box.gains


def _score(rms: float, du: float, *, early: float = float("nan")) -> Score:
    return Score(rms_m=rms, mean_abs_du_v=du, time_saturated_s=0.0, window_s=10.0, diverged=False, rms_search_m=early)


def test_costs_follow_the_targets() -> None:
    start = _score(1e-3, 0.2, early=2e-3)
    assert cost(start, start) == 1.0 and validation_cost(start, start) == 0.0
    # the training cost is the worse of the window's ratio and the earlier window's:
    # a faster transient does not buy a worse steady state, nor the reverse
    assert cost(_score(1.2e-3, 0.2, early=1e-3), start) == pytest.approx(1.2)
    assert cost(_score(0.5e-3, 0.2, early=3e-3), start) == pytest.approx(1.5)
    # a validation path costs nothing while it is no worse, then VALIDATION_WEIGHT per unit
    assert validation_cost(_score(0.5e-3, 0.1, early=1e-3), start) == 0.0
    assert validation_cost(_score(1.5e-3, 0.2, early=2e-3), start) == pytest.approx(2.0)
    assert validation_cost(_score(1e-3, 0.3, early=2e-3), start) == pytest.approx(1.0)  # chatter 1.5x: 2 x 0.5
    diverged = Score(rms_m=float("inf"), mean_abs_du_v=0.0, time_saturated_s=0.0, window_s=0.0, diverged=True)
    assert cost(diverged, start) == float("inf") and validation_cost(diverged, start) == float("inf")


def test_validation_paths_are_not_the_held_out_ones(short_pll_box: Scenario) -> None:
    val = validation_scenarios(short_pll_box)
    held = heldout_scenarios(short_pll_box)
    assert [n for n, _ in val] == ["validation-circle", "validation-line"]
    assert {v.trajectory for _, v in val}.isdisjoint({h.trajectory for _, h in held})
    for _, v in val:
        assert v.initial == held[0][1].initial and v.robot == short_pll_box.robot


def test_estimator_group_needs_the_pll(short_box: Scenario) -> None:
    assert short_box.estimator.kind == "count-difference" and default_groups(short_box) == ("eso", "smc", "kinematic")
    with pytest.raises(ConfigError, match="--gains"):
        tune(short_box, accept=quantizer_accepts, population=4, generations=1, groups=("eso", "estimator"))


def test_search_respects_the_quantizer_and_never_gets_worse(short_box: Scenario) -> None:
    seen: list[float] = []

    def accept(sc: Scenario) -> str | None:
        seen.append(sc.gains.eso.beta1_per_s)
        if sc.gains.eso.beta1_per_s > 400.0:  # a stricter quantizer than the firmware's
            return "beta1 too large for this test"
        return quantizer_accepts(sc)

    res = tune(short_box, accept=accept, population=8, generations=2, seed=3, groups=("eso", "smc"))
    assert res.tuned.gains.eso.beta1_per_s <= 400.0
    assert quantizer_accepts(res.tuned) is None
    assert res.rejected_by_quantizer > 0 and len(seen) > res.candidates_run
    # generation 0 scores the training path alone (the warm-up half), generation 1 adds the
    # validation paths: J is never worse within a phase and only its own phase's J is compared
    assert res.warm_generations == 1 and len(res.best_cost_per_generation) == 2
    assert cost(res.after, res.before) <= cost(res.before, res.before) + 1e-9
    assert [h.name for h in res.heldout] == ["heldout-circle", "heldout-line"]
    for h in res.heldout:
        assert h.scenario.trajectory.kind in ("circle", "line") and np.isfinite(h.before.rms_m)
    untouched = {("smc", "sigma"), ("eso", "sigma"), ("smc", "integral_limit")}
    assert not untouched & {(s.group, s.name) for s in SEARCHED}
    assert res.tuned.gains.smc.sigma == 0.25
    # the groups not searched come back exactly as given
    assert res.groups == ("eso", "smc")
    assert res.tuned.gains.kinematic == short_box.gains.kinematic
    assert res.tuned.gains.eso != short_box.gains.eso or res.tuned.gains.smc != short_box.gains.smc or \
        res.best_cost_per_generation[-1] == res.best_cost_per_generation[0]


def test_warm_up_then_validation(short_pll_box: Scenario) -> None:
    res = tune(short_pll_box, accept=quantizer_accepts, population=6, generations=4, seed=2)
    assert res.warm_generations == 2 and len(res.validation) == 2
    hist = list(res.best_cost_per_generation)
    assert hist[:2] == sorted(hist[:2], reverse=True) and hist[2:] == sorted(hist[2:], reverse=True)
    # from the switch on J carries the validation costs (>= 0 each) on top of the training cost
    assert hist[2] >= cost(res.after, res.before) - 1e-9 or not np.isfinite(hist[2])
    off = tune(short_pll_box, accept=quantizer_accepts, population=6, generations=2, seed=2, validation=False)
    assert off.warm_generations == 0 and off.validation == ()


def test_after_the_warm_up_the_cost_carries_the_validation_paths(short_pll_box: Scenario) -> None:
    """The best J of the last generation is the winner's training cost plus its validation
    paths' costs, recomputed here from batch runs of the start and the winning gains on each
    path (lanes are independent, so the figures are the search's own). Seed 1's winner
    tracks the training path better and both validation paths worse than the start gains
    (validation costs ~1.0 and ~4.9), so a search that dropped them would record J ~0.77."""
    res = tune(short_pll_box, accept=quantizer_accepts, population=6, generations=4, seed=1)
    assert res.warm_generations == 2
    xs = np.array([search_vector(short_pll_box), search_vector(res.tuned)])
    start, best = score_lanes(short_pll_box, xs)
    j_train = cost(best, start)
    j_val = [validation_cost(b, s0)
             for s0, b in (score_lanes(v, xs) for _n, v in validation_scenarios(short_pll_box))]
    assert len(j_val) == 2 and min(j_val) > 0.5  # the premise: the winner pays on both paths
    assert res.best_cost_per_generation[-1] == pytest.approx(j_train + sum(j_val), rel=1e-12)


@pytest.mark.parametrize("warm", [-1, 4, 9])
def test_bad_warm_generations_is_a_user_error(short_box: Scenario, warm: int) -> None:
    with pytest.raises(ConfigError, match="warm_generations"):
        tune(short_box, accept=quantizer_accepts, population=4, generations=4, warm_generations=warm)


def test_cli_json_and_files(tmp_path: Path, capsys: pytest.CaptureFixture[str], short_box: Scenario) -> None:
    from sim.template import scenario_toml

    src = tmp_path / "box6.toml"
    src.write_text(scenario_toml(short_box), encoding="utf-8")
    out = tmp_path / "tuned"
    rc = main(["tune", "--scenario", str(src), "--out", str(out), "--json", "--population", "6", "--generations", "1"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("rms_before_m", "rms_after_m", "mean_abs_du_before_v", "mean_abs_du_after_v", "tuned_scenario"):
        assert key in s
    assert len(s["heldout"]) == 2 and {"rms_before_m", "rms_after_m"} <= set(s["heldout"][0])
    assert [v["name"] for v in s["validation"]] == ["validation-circle", "validation-line"]
    assert s["warm_generations"] == 0  # one generation: no warm-up half
    assert s["gain_groups"] == ["eso", "smc", "kinematic"]  # box-12v.toml runs count differences: no estimator gain
    assert {g["gain"] for g in s["gains"]} == {f"gains.{p.group}.{p.name}" for p in SEARCHED if p.group != "estimator"}
    tuned = load_scenario(s["tuned_scenario"])
    assert tuned.name == "box-12v-tuned" and tuned.robot == short_box.robot
    for f in ("tune.md", "tune.json", "xy.png", "errors.png", "voltages.png", "convergence.png"):
        assert (out / f).stat().st_size > 0
    md = (out / "tune.md").read_text()
    assert "PASS" in md or "FAIL" in md


def test_bad_population_is_a_user_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", "--scenario", "paper-a", "--population", "2"]) == 2
    assert "--population = 2" in capsys.readouterr().err


def test_bad_gain_group_is_a_user_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", "--scenario", "paper-a", "--gains", "eso,kinematc"]) == 2
    assert "--gains = 'eso,kinematc'" in capsys.readouterr().err


def test_baseline_lanes_are_scalar_baseline_runs_of_their_own_gains(short_box: Scenario) -> None:
    """--controller baseline searches the PI gains as the eso-smc search searches its own:
    lane i of one batch run of the baseline is the scalar baseline run of lane i's gains."""
    from studies.tune import BASELINE_SEARCHED

    x0 = search_vector(short_box, BASELINE_SEARCHED)
    assert list(x0[:2]) == [short_box.gains.baseline.kp_v_per_radps, short_box.gains.baseline.ki_v_per_rad]
    xs = np.array([x0, np.r_[x0[:2] * 1.5, x0[2:]]])
    lanes = score_lanes(short_box, xs, controller="baseline", specs=BASELINE_SEARCHED)
    for i in range(2):
        ref = score_scalar(with_vector(short_box, xs[i], BASELINE_SEARCHED), "baseline")
        assert lanes[i].rms_m == pytest.approx(ref.rms_m, rel=1e-6)
        assert lanes[i].mean_abs_du_v == pytest.approx(ref.mean_abs_du_v, rel=1e-6)
    assert lanes[1].rms_m != lanes[0].rms_m
    # and not the eso-smc run of the same file
    assert lanes[0].rms_m != pytest.approx(score_scalar(short_box).rms_m, rel=1e-3)
    with pytest.raises(ConfigError, match="--gains"):
        tune(short_box, accept=quantizer_accepts, population=4, generations=1, groups=("eso",), controller="baseline")


def _commented_box(tmp_path: Path) -> Path:
    """box-12v.toml as shipped (its comments), shortened to 6 s."""
    import re

    text = re.sub(r"^duration_s = .*$", "duration_s = 6.0", Path(BOX).read_text(encoding="utf-8"), flags=re.M)
    src = tmp_path / "box6.toml"
    src.write_text(text, encoding="utf-8")
    return src


def _comments(path: Path) -> list[str]:
    return [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.lstrip().startswith("#")]


def test_tune_baseline_keeps_comments_reports_paths_and_applies_to_the_same_robot(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = _commented_box(tmp_path)
    out = tmp_path / "tb"
    assert main(["tune", "--scenario", str(src), "--controller", "baseline", "--out", str(out),
                 "--population", "4", "--generations", "1"]) == 0
    text = capsys.readouterr().out
    tuned_path = (out / "box-12v-tuned.toml").resolve()
    assert f"tuned scenario: {tuned_path}\n" in text  # the full path, last
    # the validation paths' geometry: kind and parameters, in the table and the summary
    assert "| validation-circle | circle r 0.80 m turning right at " in text
    assert "| heldout-line | line at " in text
    assert "# Gain tuning: box-12v (baseline)" in text
    # the tuned copy: every comment of the source kept, only the searched gains and the name changed
    assert set(_comments(src)) <= set(_comments(tuned_path))
    src_sc, tuned = load_scenario(src), load_scenario(tuned_path)
    d = json.loads((out / "tune.json").read_text())
    assert d["controller"] == "baseline" and d["gain_groups"] == ["baseline"] and d["comments_kept"] is True
    assert [g["gain"] for g in d["gains"]] == ["gains.baseline.kp_v_per_radps", "gains.baseline.ki_v_per_rad"]
    assert (tuned.gains.baseline.kp_v_per_radps, tuned.gains.baseline.ki_v_per_rad) == tuple(g["tuned"] for g in d["gains"])
    assert (tuned.gains.eso, tuned.gains.smc, tuned.gains.kinematic) == (src_sc.gains.eso, src_sc.gains.smc,
                                                                        src_sc.gains.kinematic)
    assert replace(tuned, name=src_sc.name, description=src_sc.description, gains=src_sc.gains,
                   source=src_sc.source) == src_sc
    geo = {v["name"]: v["geometry"] for v in d["validation"] + d["heldout"]}
    assert geo["validation-circle"]["kind"] == "circle" and geo["validation-circle"]["turn"] == "right"
    assert geo["validation-circle"]["radius_m"] == pytest.approx(0.8)
    assert geo["heldout-line"]["radius_m"] is None and geo["heldout-line"]["duration_s"] == 6.0

    # --apply: the tuned gains into another scenario of the same robot (the shipped 20 s file)
    other = tmp_path / "box20.toml"
    other.write_text(Path(BOX).read_text(encoding="utf-8"), encoding="utf-8")
    assert main(["tune", "--apply", str(tuned_path), "--to", str(other)]) == 0
    lines = capsys.readouterr().out.splitlines()
    applied = (tmp_path / "box20-tuned.toml").resolve()
    assert lines[-1] == f"tuned scenario: {applied}"
    got = load_scenario(applied)
    assert got.gains == tuned.gains and got.duration_s == 20.0 and got.name == "box-12v-tuned"
    assert set(_comments(other)) <= set(_comments(applied))
    # another robot is refused, naming the key that differs; nothing written
    assert main(["tune", "--apply", str(tuned_path), "--to", "paper-a", "--out", str(tmp_path / "no")]) == 2
    err = capsys.readouterr().err
    assert "robot.m1_kg differs: 6.0 in --apply, 3.6 in --to" in err and not (tmp_path / "no").exists()
    with pytest.raises(SystemExit) as ex:  # --to alone: argparse wants --scenario or --apply
        main(["tune", "--to", str(other)])
    assert ex.value.code == 2 and "one of the arguments --scenario --apply is required" in capsys.readouterr().err
