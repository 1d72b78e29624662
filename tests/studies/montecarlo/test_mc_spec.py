"""studies.montecarlo.spec (parsing, errors) and studies.montecarlo.sampling (random, LHS)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from common.errors import ConfigError
from studies.montecarlo.sampling import draw, uniforms
from studies.montecarlo.spec import PARAMS, list_specs, load_spec, parse_spec


def _doc(**sections: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {"name": "t", "description": "test", "scenario": "paper-a", "seed": 3, "sampling": "lhs"}
    doc.update(sections)
    return doc


@pytest.mark.parametrize("name", list_specs())
def test_shipped_specs_load_and_vary_something(name: str) -> None:
    spec = load_spec(name)
    assert spec.varied
    s = draw(spec, 50)
    for d in spec.dists:
        v = s.values[d.param]
        assert v.shape == (50,) and np.all(np.isfinite(v))


def test_distributions_stay_in_bounds_and_rel_scales_the_nominal() -> None:
    spec = parse_spec(_doc(
        robot={"m1_kg": {"dist": "uniform", "rel": [-0.2, 0.2]},
               "M1_nm_per_v": {"dist": "loguniform", "range": [0.4, 0.9]},
               "mu": {"dist": "normal", "std_rel": 0.5, "rel": [-0.5, 0.5]}},
        drive={"encoder_cpr": {"dist": "choice", "values": [4096, 65536]},
               "supply_v": {"dist": "fixed", "value": 20.0}},
        timing={"feedback_delay_ticks": {"dist": "uniform", "range": [0, 3]}},
    ), "t.toml")
    s = draw(spec, 2000)
    m1 = s.values["robot.m1_kg"]
    assert 3.6 * 0.8 <= m1.min() and m1.max() <= 3.6 * 1.2
    assert 0.4 <= s.values["robot.M1_nm_per_v"].min() and s.values["robot.M1_nm_per_v"].max() <= 0.9
    mu = s.values["robot.mu"]
    assert 0.0075 <= mu.min() and mu.max() <= 0.0225 and abs(float(np.median(mu)) - 0.015) < 0.001
    assert set(s.values["drive.encoder_cpr"].tolist()) == {4096.0, 65536.0}
    assert set(s.values["timing.feedback_delay_ticks"].tolist()) == {0.0, 1.0, 2.0, 3.0}
    assert np.all(s.values["drive.supply_v"] == 20.0)
    assert not spec.dist("drive.supply_v").varied  # type: ignore[union-attr]


def test_lhs_puts_one_sample_in_each_stratum_and_is_seeded() -> None:
    spec = load_spec("uncertain-robot")
    u = uniforms(spec, 300)
    for j in range(u.shape[1]):
        assert sorted(np.floor(u[:, j] * 300).astype(int).tolist()) == list(range(300))
    assert np.array_equal(u, uniforms(spec, 300))
    assert not np.array_equal(u, uniforms(spec, 300, seed=spec.seed + 1))
    r = uniforms(spec, 300, sampling="random")
    assert not np.array_equal(u, r) and 0.0 <= r.min() and r.max() < 1.0


def test_samples_do_not_depend_on_key_order_in_the_file() -> None:
    a = parse_spec(_doc(load={"d_m": {"dist": "uniform", "range": [0, 0.1]}, "ml_kg": {"dist": "uniform", "range": [0, 5]}}), "a")
    b = parse_spec(_doc(load={"ml_kg": {"dist": "uniform", "range": [0, 5]}, "d_m": {"dist": "uniform", "range": [0, 0.1]}}), "b")
    sa, sb = draw(a, 64), draw(b, 64)
    for k in sa.values:
        assert np.array_equal(sa.values[k], sb.values[k])


@pytest.mark.parametrize(
    ("sections", "field", "allowed_part"),
    [
        ({"robot": {"m1": {"dist": "uniform", "range": [1, 2]}}}, "t.toml:robot.m1", "known in [robot]"),
        ({"robot": {"m1_kg": {"dist": "gauss"}}}, "t.toml:robot.m1_kg.dist", "one of fixed, uniform"),
        ({"robot": {"m1_kg": {"dist": "uniform"}}}, "t.toml:robot.m1_kg", "exactly one of range"),
        ({"robot": {"m1_kg": {"dist": "uniform", "range": [2, 1]}}}, "t.toml:robot.m1_kg.range", "lo <= hi"),
        ({"robot": {"m1_kg": {"dist": "uniform", "range": [-1, 1]}}}, "t.toml:robot.m1_kg.range", "bounds inside"),
        ({"robot": {"m1_kg": {"dist": "uniform", "range": [1, 2], "std": 1}}}, "t.toml:robot.m1_kg.std", "no such key"),
        ({"robot": {"m1_kg": {"dist": "normal", "range": [1, 5]}}}, "t.toml:robot.m1_kg.std", "exactly one of std"),
        ({"robot": {"mu": {"dist": "loguniform", "range": [0, 0.1]}}}, "t.toml:robot.mu.range", "> 0"),
        ({"load": {"alpha_deg": {"dist": "uniform", "rel": [-0.1, 0.1]}}}, "t.toml:load.alpha_deg.rel", "no nominal"),
        ({"load": {"alpha_deg": {"dist": "uniform", "range": [-200, 0]}}}, "t.toml:load.alpha_deg.range", "[-180, 180] deg"),
        ({"drive": {"encoder_cpr": {"dist": "normal", "std": 3}}}, "t.toml:drive.encoder_cpr.dist", "fixed, uniform, choice"),
        ({"drive": {"encoder_cpr": {"dist": "choice", "values": [4096.5]}}}, "t.toml:drive.encoder_cpr.values", "integers"),
        ({"trajectory": {"which": {"dist": "choice", "values": ["nope"]}}}, "t.toml:trajectory.which.values", "scenario names"),
        ({"trajectory": {"speed_scale": {"dist": "uniform", "range": [0.01, 1.0]}}}, "t.toml:trajectory.speed_scale", "v_mps * s"),
        ({"load": {"placed_s": {"dist": "uniform", "range": [0, 30]}}}, "t.toml:load.placed_s", "duration"),
        ({"bogus": 1}, "t.toml:bogus", "no such key"),
    ],
)
def test_bad_specs_name_the_field(sections: dict[str, Any], field: str, allowed_part: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_spec(_doc(**sections), "t.toml")
    assert exc.value.field == field, str(exc.value)
    assert allowed_part in exc.value.allowed, str(exc.value)


@pytest.mark.parametrize(("key", "value"), [("seed", -1), ("seed", 1.5), ("sampling", "sobol"), ("samples", 0), ("scenario", "nope")])
def test_bad_top_level(key: str, value: object) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_spec({**_doc(), key: value}, "t.toml")
    assert exc.value.field == f"t.toml:{key}"


def test_spec_files_and_relative_scenario_paths(tmp_path: Path) -> None:
    (tmp_path / "mine.toml").write_text(
        (Path(__file__).resolve().parents[3] / "sim" / "scenarios" / "paper-a.toml").read_text().replace('name = "paper-a"', 'name = "mine"'))
    (tmp_path / "spec.toml").write_text(
        'name = "s"\ndescription = "d"\nscenario = "mine.toml"\nseed = 1\n[load.ml_kg]\ndist = "uniform"\nrange = [0.0, 1.0]\n')
    spec = load_spec(tmp_path / "spec.toml")
    assert spec.scenario.name == "mine" and spec.sampling == "lhs"
    (tmp_path / "bad.toml").write_text("name = \n")
    with pytest.raises(ConfigError, match="valid TOML"):
        load_spec(tmp_path / "bad.toml")
    with pytest.raises(ConfigError, match="--spec"):
        load_spec("no-such-spec")


def test_every_parameter_is_known_to_the_table() -> None:
    assert {k.split(".")[0] for k in PARAMS} == {"robot", "load", "drive", "timing", "trajectory"}
    assert all(math.isfinite(p.lo) and p.lo <= p.hi for p in PARAMS.values())


def test_speed_scale_takes_no_route() -> None:
    doc = {**_doc(trajectory={"speed_scale": {"dist": "uniform", "range": [0.9, 1.1]}}), "scenario": "warehouse-aisle"}
    with pytest.raises(ConfigError) as exc:
        parse_spec(doc, "t.toml")
    assert exc.value.field == "t.toml:trajectory.speed_scale"
    assert "circle, line or figure8" in exc.value.allowed and "warehouse-aisle is a path route" in str(exc.value)
