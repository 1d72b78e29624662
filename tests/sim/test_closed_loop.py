"""Closed loop: convergence on every shipped scenario, paper targets, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.errors import ConfigError
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.metrics import compute_metrics
from sim.params import EstimatorParams
from sim.scenario import list_scenarios, load_scenario


@pytest.mark.parametrize("name", list_scenarios())
def test_eso_smc_converges_on_every_shipped_scenario(name: str) -> None:
    sc = load_scenario(name)
    res = simulate(sc, make_controller("eso-smc", sc), duration_s=min(sc.duration_s, 12.0))
    err = res.position_error_m
    # starts well off the reference, but for the figure-eight and a route (a robot starts
    # its route at rest on the route's first point)
    assert err[0] > 0.05 or name == "figure8" or sc.trajectory.route is not None
    tail = res.t_s >= res.t_s[-1] - 1.0
    assert err[tail].max() < 5e-3
    if name == "warehouse-blocked":  # held back at the supply by its push, and only then
        pushes = [(e.t_s, e.t_s + e.duration_s) for e in sc.events if e.kind == "push"]
        t_sat = res.t_s[res.saturated]
        assert t_sat.size > 1000
        assert all(any(a <= t <= b + 0.5 for a, b in pushes) for t in t_sat)
    else:
        assert not res.saturated.any()


@pytest.mark.parametrize("name", ["paper-a", "paper-b"])
def test_paper_targets(name: str) -> None:
    """Issue 2: position RMS after 5 s < 1 mm, settling (< 1 cm) within 4 s."""
    sc = load_scenario(name)
    m = compute_metrics(simulate(sc, make_controller("eso-smc", sc)))
    assert m.rms_position_error_m < 1e-3
    assert m.settling_time_s is not None and m.settling_time_s < 4.0
    assert m.max_abs_voltage_v < sc.drive.supply_v


def test_baseline_converges_on_the_paper_circle() -> None:
    sc = load_scenario("paper-a")
    m = compute_metrics(simulate(sc, make_controller("baseline", sc), duration_s=10.0))
    assert m.rms_position_error_m < 2e-3 and m.rms_f0_error_v_mps2 is None


# (preset, estimator, position ratio floor, velocity ratio floor or None): baseline / eso-smc
# RMS over 8-20 s, the floors about half of what was measured (in the comments)
ESO_HELPS = [
    ("paper", "pll", 5.0, None),  # 11.3x; velocity 0.84x: sgn(s)'s ~27 Hz limit cycle, no claim
    ("paper", "count-difference", 5.0, 2.0),  # 11.2x, 4.3x
    ("quiet", "pll", 5.0, 5.0),  # 9.8x, 13.7x: without the limit cycle the velocity error is lower too
    ("quiet", "count-difference", 2.5, 1.5),  # 5.0x, 2.1x
]


@pytest.mark.parametrize(("preset", "estimator", "pos_ratio", "vel_ratio"), ESO_HELPS)
def test_eso_helps_under_a_time_varying_disturbance(preset: str, estimator: str, pos_ratio: float,
                                                    vel_ratio: float | None) -> None:
    sc = dataclasses.replace(load_scenario("disturbance", gains_preset=preset), estimator=EstimatorParams(kind=estimator))
    e = compute_metrics(simulate(sc, make_controller("eso-smc", sc)), window_s=(8.0, 20.0))
    b = compute_metrics(simulate(sc, make_controller("baseline", sc)), window_s=(8.0, 20.0))
    assert b.rms_position_error_m > pos_ratio * e.rms_position_error_m
    if vel_ratio is not None:
        assert b.rms_velocity_error > vel_ratio * e.rms_velocity_error


def test_eso_smc_converges_at_4096_counts_per_rev() -> None:
    """A 1024-line quadrature encoder: the PLL keeps tracking and chatter within the
    issue's targets (measured 0.31 mm RMS, 0.68 V mean |du|; count difference 11.7 mm, 8.9 V)."""
    sc0 = load_scenario("paper-a")
    sc = dataclasses.replace(sc0, drive=dataclasses.replace(sc0.drive, encoder_cpr=4096))
    res = simulate(sc, make_controller("eso-smc", sc))
    m = compute_metrics(res)
    assert m.rms_position_error_m < 0.5e-3
    assert m.mean_abs_du_v < 1.0
    assert not res.saturated.any()


def test_eso_estimates_true_f0() -> None:
    sc = load_scenario("paper-a")
    m = compute_metrics(simulate(sc, make_controller("eso-smc", sc), duration_s=8.0))
    assert m.rms_f0_error_v_mps2 is not None and m.rms_f0_error_v_mps2 < 0.1 * m.rms_f0_v_mps2


def test_runs_are_bit_identical_and_first_output_is_zero() -> None:
    sc = load_scenario("load-step")
    a = simulate(sc, make_controller("eso-smc", sc), duration_s=1.0)
    b = simulate(sc, make_controller("eso-smc", sc), duration_s=1.0)
    for x, y in zip(a.io_sequences(), b.io_sequences(), strict=True):
        assert np.array_equal(x, y)
    assert a.u_r_v[0] == 0.0 and a.u_l_v[0] == 0.0
    assert a.enc_r.min() >= 0 and a.enc_r.max() < 1 << 24


def test_unknown_controller() -> None:
    with pytest.raises(ConfigError, match="eso-smc, baseline"):
        make_controller("pid", load_scenario("paper-a"))
