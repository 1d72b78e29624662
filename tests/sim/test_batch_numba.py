"""sim.batch's two engines against each other: numba (sim.batch_numba) vs numpy.

What agrees and why: encoder counts, saturation flags and divergence are equal; the float
series agree to 1e-9 (m, V), metrics to a relative 1e-9. They are not bit-equal because
numpy's tanh (plant friction) and power (fal's |e|^sigma) are SIMD implementations that
differ from libm's, which the numba engine and the scalar simulator call, by an ulp on
some arguments (tests/sim/test_batch.py: numba equals the scalar simulator bit for bit,
numpy within those tolerances). An ulp grown through the closed loop stays ~1e-13; one
flipped count would move the voltages by ~1e-3 V, so 1e-9 still catches any real
difference.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from common.errors import ConfigError
from sim.batch import CaseParams, LoadCases, numba_available, resolve_engine, run_batch
from sim.params import EstimatorParams
from sim.scenario import Scenario, load_scenario

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba not installed (the optional extra `fast`)")

TOL = 1e-9
N = 12


def _cases(n: int, seed: int = 3) -> LoadCases:
    rng = np.random.default_rng(seed)
    return LoadCases(d_m=rng.uniform(0.0, 0.15, n), alpha_rad=rng.uniform(-math.pi, math.pi, n),
                     ml_kg=rng.uniform(0.0, 6.0, n))


def _params(n: int, seed: int = 4) -> CaseParams:
    """Every per-case field: true robot, supply, encoder, load placement, delay, speed."""
    rng = np.random.default_rng(seed)
    return CaseParams(
        plant_robot={"m1_kg": rng.uniform(3.0, 4.5, n), "M1_nm_per_v": rng.uniform(0.5, 0.75, n),
                     "mu": rng.uniform(0.0, 0.05, n)},
        supply_v=rng.uniform(18.0, 26.0, n),
        encoder_cpr=rng.choice(np.array([4096, 16384, 65536], dtype=np.int64), n),
        load_step_s=np.where(rng.uniform(size=n) < 0.5, math.nan, rng.uniform(0.0, 0.4, n)),
        feedback_delay_ticks=rng.integers(0, 4, n).astype(np.int64),
    )


def _estimator(sc: Scenario, kind: str) -> Scenario:
    return dataclasses.replace(sc, estimator=dataclasses.replace(sc.estimator, kind=kind))


def _assert_agree(a, b) -> None:  # type: ignore[no-untyped-def]
    """numpy result a, numba result b: the agreement stated in the module docstring."""
    assert (a.engine, b.engine) == ("numpy", "numba")
    ta, tb = a.trace, b.trace
    for name in ("enc_r", "enc_l", "saturated"):
        np.testing.assert_array_equal(getattr(ta, name), getattr(tb, name), err_msg=name)
    for name in ("x_m", "y_m", "theta_rad", "v_mps", "w_radps", "x_ref_m", "y_ref_m", "u_r_v", "u_l_v"):
        np.testing.assert_allclose(getattr(tb, name), getattr(ta, name), rtol=0, atol=TOL, err_msg=name)
    np.testing.assert_array_equal(a.diverged, b.diverged)
    np.testing.assert_array_equal(a.time_saturated_s, b.time_saturated_s)
    for name in ("rms_position_error_m", "max_position_error_m", "settling_time_s", "max_abs_voltage_v",
                 "mean_abs_du_v", "diverged_at_s"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=TOL, atol=0, err_msg=name)


@pytest.mark.parametrize("estimator", ["pll", "count-difference"])
@pytest.mark.parametrize("controller", ["eso-smc", "baseline"])
@pytest.mark.parametrize(("scenario", "duration_s"), [("paper-a", 0.6), ("paper-b", 0.6), ("figure8", 0.6)])
def test_engines_agree(scenario: str, duration_s: float, controller: str, estimator: str) -> None:
    sc = _estimator(load_scenario(scenario), estimator)
    cases, params = _cases(N), _params(N)
    runs = [run_batch(sc, cases, controller=controller, duration_s=duration_s, record=True, params=params,
                      engine=e) for e in ("numpy", "numba")]
    _assert_agree(*runs)
    tr = runs[1].trace
    assert tr is not None and np.ptp(tr.enc_r[-1]) > 0  # the lanes really differ


def test_engines_agree_with_a_disturbance_and_per_lane_trajectories() -> None:
    sc = load_scenario("disturbance")
    sc = dataclasses.replace(sc, disturbance=dataclasses.replace(sc.disturbance, start_s=0.2))
    rng = np.random.default_rng(5)
    params = CaseParams(trajectory={"v_mps": rng.uniform(0.2, 0.6, N), "w_radps": rng.uniform(0.2, 0.8, N)})
    runs = [run_batch(sc, _cases(N), duration_s=0.5, record=True, params=params, engine=e) for e in ("numpy", "numba")]
    _assert_agree(*runs)


def test_engines_agree_on_divergence() -> None:
    sc = load_scenario("paper-a")
    unstable = dataclasses.replace(sc.gains.eso, beta1_per_s=np.where(np.arange(N) % 3 == 0, 100000.0, 300.0))
    sc = dataclasses.replace(sc, gains=dataclasses.replace(sc.gains, eso=unstable))
    runs = [run_batch(sc, _cases(N), duration_s=0.4, record=True, engine=e) for e in ("numpy", "numba")]
    _assert_agree(*runs)
    assert runs[1].diverged.sum() == 4 and not runs[1].diverged[1]


def test_per_lane_gains_and_pll_bandwidth_are_per_lane_runs() -> None:
    """Gains and the PLL bandwidth as per-lane arrays (how studies.tune searches them): each
    lane equals a one-lane run with its own scalar values, bit for bit, in both engines."""
    sc = load_scenario("paper-a")
    bw = np.array([150.0, 300.0, 450.0])
    h2 = np.array([40.0, 80.0, 20.0])
    lanes = dataclasses.replace(
        sc, estimator=EstimatorParams(kind="pll", bandwidth_radps=bw),  # type: ignore[arg-type]
        gains=dataclasses.replace(sc.gains, smc=dataclasses.replace(sc.gains.smc, h2_per_s=h2)))  # type: ignore[arg-type]
    cases = LoadCases.from_lists([0.05] * 3, [0.5] * 3, [2.0] * 3)
    for engine in ("numpy", "numba"):
        both = run_batch(lanes, cases, duration_s=0.4, record=True, engine=engine)
        assert both.trace is not None
        for i in range(3):
            one_sc = dataclasses.replace(
                sc, estimator=EstimatorParams(kind="pll", bandwidth_radps=float(bw[i])),
                gains=dataclasses.replace(sc.gains, smc=dataclasses.replace(sc.gains.smc, h2_per_s=float(h2[i]))))
            one = run_batch(one_sc, LoadCases.from_lists([0.05], [0.5], [2.0]), duration_s=0.4, record=True,
                            engine=engine)
            assert one.trace is not None
            np.testing.assert_array_equal(both.trace.u_r_v[:, i], one.trace.u_r_v[:, 0])
            np.testing.assert_array_equal(both.trace.enc_l[:, i], one.trace.enc_l[:, 0])
        assert not np.array_equal(both.trace.u_r_v[:, 0], both.trace.u_r_v[:, 1])


def test_per_lane_pll_bandwidth_is_checked() -> None:
    sc = load_scenario("paper-a")
    bad = dataclasses.replace(sc, estimator=EstimatorParams(kind="pll", bandwidth_radps=np.array([300.0, 5000.0])))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="bandwidth_radps"):
        run_batch(bad, LoadCases.from_lists([0.05] * 2, [0.0] * 2, [1.0] * 2), duration_s=0.01)


def test_numba_lanes_do_not_depend_on_their_neighbours() -> None:
    sc = load_scenario("paper-a")
    cases, params = _cases(N), _params(N)
    full = run_batch(sc, cases, duration_s=0.3, params=params, engine="numba")
    idx = np.array([2, 7, 11])
    sub_cases = LoadCases(d_m=cases.d_m[idx], alpha_rad=cases.alpha_rad[idx], ml_kg=cases.ml_kg[idx])
    sub_params = CaseParams(
        plant_robot={k: v[idx] for k, v in (params.plant_robot or {}).items()},
        supply_v=params.supply_v[idx] if params.supply_v is not None else None,
        encoder_cpr=params.encoder_cpr[idx] if params.encoder_cpr is not None else None,
        load_step_s=params.load_step_s[idx] if params.load_step_s is not None else None,
        feedback_delay_ticks=params.feedback_delay_ticks[idx] if params.feedback_delay_ticks is not None else None,
    )
    part = run_batch(sc, sub_cases, duration_s=0.3, params=sub_params, engine="numba")
    for name in ("rms_position_error_m", "max_abs_voltage_v", "mean_abs_du_v", "time_saturated_s"):
        np.testing.assert_array_equal(getattr(full, name)[idx], getattr(part, name), err_msg=name)


def test_engine_selection() -> None:
    assert resolve_engine("auto") == "numba"
    assert resolve_engine("numpy") == "numpy"
    sc = load_scenario("paper-a")
    assert run_batch(sc, _cases(2), duration_s=0.01).engine == "numba"
    assert run_batch(sc, _cases(2), duration_s=0.01, engine="numpy").engine == "numpy"
    with pytest.raises(ConfigError) as exc:
        run_batch(sc, _cases(2), duration_s=0.01, engine="jax")
    assert exc.value.field == "engine"


def test_compile_time_is_reported() -> None:
    from sim.batch_numba import warm_up

    s = warm_up()
    assert s > 0.0 and warm_up() == s  # once per process
