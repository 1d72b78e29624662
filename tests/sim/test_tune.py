"""sim.tune and `ddmr tune`: candidates as batch lanes equal scalar runs; the search keeps only
gains the fixed-point quantizer takes, never returns worse than its start, writes its outputs."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hil.cli.main import main
from sim.cli_tune import quantizer_accepts
from sim.scenario import Scenario, load_scenario
from sim.tune import (
    SEARCHED,
    _gains_vector,
    cost,
    gains_from_vector,
    score_lanes,
    score_scalar,
    tune,
)

BOX = str(Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "examples" / "box-12v.toml")


@pytest.fixture(scope="module")
def short_box() -> Scenario:
    return replace(load_scenario(BOX), duration_s=6.0)


def test_each_lane_is_a_scalar_run_of_its_own_gains(short_box: Scenario) -> None:
    x0 = _gains_vector(short_box.gains)
    xs = np.array([x0, x0 * 1.3, x0 * 0.7])
    lanes = score_lanes(short_box, xs)
    for i in range(3):
        ref = score_scalar(replace(short_box, gains=gains_from_vector(short_box.gains, xs[i])))
        # batch vs scalar: numpy's tanh/power differ from libm by an ulp (tests/sim/test_batch.py)
        assert lanes[i].rms_m == pytest.approx(ref.rms_m, rel=1e-6)
        assert lanes[i].mean_abs_du_v == pytest.approx(ref.mean_abs_du_v, rel=1e-6)
        assert lanes[i].time_saturated_s == pytest.approx(ref.time_saturated_s, abs=2e-3)
    assert lanes[1].rms_m != lanes[0].rms_m  # the lanes really ran different gains


def test_search_respects_the_quantizer_and_never_gets_worse(short_box: Scenario) -> None:
    seen: list[float] = []

    def accept(sc: Scenario) -> str | None:
        seen.append(sc.gains.eso.beta1_per_s)
        if sc.gains.eso.beta1_per_s > 400.0:  # a stricter quantizer than the firmware's
            return "beta1 too large for this test"
        return quantizer_accepts(sc)

    res = tune(short_box, accept=accept, population=8, generations=2, seed=3)
    assert res.tuned.gains.eso.beta1_per_s <= 400.0
    assert quantizer_accepts(res.tuned) is None
    assert res.rejected_by_quantizer > 0 and len(seen) > res.candidates_run
    assert list(res.best_cost_per_generation) == sorted(res.best_cost_per_generation, reverse=True)
    assert cost(res.after, res.before) <= cost(res.before, res.before) + 1e-9
    assert [h.name for h in res.heldout] == ["heldout-circle", "heldout-line"]
    for h in res.heldout:
        assert h.scenario.trajectory.kind in ("circle", "line") and np.isfinite(h.before.rms_m)
    untouched = {("smc", "sigma"), ("eso", "sigma"), ("smc", "integral_limit")}
    assert not untouched & {(s.group, s.name) for s in SEARCHED}
    assert res.tuned.gains.smc.sigma == 0.25
    # by default only the inner loop is searched: the kinematic gains come back exactly as given
    assert res.groups == ("eso", "smc")
    assert res.tuned.gains.kinematic == short_box.gains.kinematic
    assert res.tuned.gains.eso != short_box.gains.eso or res.tuned.gains.smc != short_box.gains.smc or \
        res.best_cost_per_generation[-1] == res.best_cost_per_generation[0]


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
