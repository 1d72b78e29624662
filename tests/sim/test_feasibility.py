"""sim.feasibility: derived figures, verdicts and warnings against hand calculations and runs."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.feasibility import analyse, demanded_voltages, recommended_inner_hz, run_warnings
from sim.params import DriveParams, MotorDatasheet, Rates, motor_to_m1_m2
from sim.scenario import load_scenario

BOX = str(Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "examples" / "box-12v.toml")  # the newcomer's robot


def test_paper_motor_from_its_datasheet() -> None:
    m1, m2 = motor_to_m1_m2(MotorDatasheet(torque_constant_nm_per_a=0.05, back_emf_v_per_radps=0.05,
                                           winding_resistance_ohm=2.34375, gear_ratio=30.0))
    assert m1 == pytest.approx(0.64) and m2 == pytest.approx(0.96)
    m1e, m2e = motor_to_m1_m2(MotorDatasheet(torque_constant_nm_per_a=0.05, back_emf_v_per_radps=0.05,
                                             winding_resistance_ohm=2.34375, gear_ratio=30.0, gear_efficiency=0.5))
    assert (m1e, m2e) == pytest.approx((0.32, 0.48))


def test_box_12v_loads_the_datasheet_motor() -> None:
    sc = load_scenario(BOX)
    assert sc.motor is not None
    assert (sc.robot.M1_nm_per_v, sc.robot.M2_nms_per_rad) == pytest.approx((0.64, 0.96))


def test_paper_a_figures() -> None:
    f = analyse(load_scenario("paper-a"))
    assert f.b0 == pytest.approx((1.159, 8.23), rel=1e-3)
    assert f.top_wheel_speed_radps == pytest.approx(0.64 * 24 / 0.96)
    # circle v = 0.4, w = 0.6: outer wheel (0.4 + 0.166 * 0.6) / 0.12
    assert f.demanded_wheel_speed_radps == pytest.approx((0.4 + 0.166 * 0.6) / 0.12)
    assert f.feasible and f.warnings == ()
    assert f.recommended_inner_hz == 1000


def test_inverse_dynamics_voltage_drives_the_plant_along_the_reference() -> None:
    """Open loop on the demanded voltages, started on the reference, stays near it."""
    from sim.plant import Plant

    sc = load_scenario("figure8")
    tr = sc.trajectory
    sc = replace(sc, duration_s=4.0, initial=replace(sc.initial, x_m=tr.x0_m, y_m=tr.y0_m,
                 theta_rad=tr.theta0_rad, v_mps=0.0, w_radps=0.0))
    t, u_r, u_l = demanded_voltages(sc, dt_s=0.001)
    from sim.reference import velocity_profile
    v0, w0 = velocity_profile(tr)(0.0)
    sc = replace(sc, initial=replace(sc.initial, v_mps=v0, w_radps=w0))
    p = Plant(sc)
    errs = []
    vel = velocity_profile(tr)
    for k in range(len(t) - 1):
        p.advance(float(u_r[k]), float(u_l[k]), float(t[k + 1] - t[k]))
        v_ref, _ = vel(float(t[k + 1]))
        errs.append(abs(p.v - v_ref))
    assert max(errs) < 0.01  # m/s; friction's tanh vs sign and Euler-in-time differences only


def test_low_supply_is_infeasible() -> None:
    sc = load_scenario(BOX)
    f = analyse(replace(sc, drive=replace(sc.drive, supply_v=6.0)))
    assert not f.feasible
    assert any(w.startswith("infeasible trajectory") for w in f.warnings)


def test_coarse_encoder_at_1khz_warns_and_recommends_200hz() -> None:
    sc = load_scenario(BOX)
    f = analyse(sc)
    assert f.recommended_inner_hz == 200
    assert any(w.startswith("poor encoder/rate pairing") for w in f.warnings)
    ok = replace(sc, rates=Rates(inner_hz=200))
    assert recommended_inner_hz(ok) == 200
    assert not any("pairing" in w for w in analyse(ok).warnings)
    fine = replace(sc, drive=DriveParams(supply_v=12.0, encoder_cpr=65536))
    assert recommended_inner_hz(fine) == 1000


def test_saturation_warning_counts_only_the_metrics_window() -> None:
    sc = replace(load_scenario(BOX), duration_s=8.0)
    res = simulate(sc, make_controller("eso-smc", sc))
    w_all = run_warnings(sc, t_s=res.t_s, saturated=res.saturated, window_start_s=0.0)
    w_late = run_warnings(sc, t_s=res.t_s, saturated=res.saturated, window_start_s=5.0)
    sat_all = [w for w in w_all if w.startswith("at the voltage limit")]
    assert sat_all and "t >= 0 s" in sat_all[0]
    total = float(np.count_nonzero(res.saturated) * sc.rates.inner_dt_s)
    assert f"{total:.2f} s" in sat_all[0]
    late = [w for w in w_late if w.startswith("at the voltage limit")]
    late_s = float(np.count_nonzero(res.saturated[res.t_s >= 5.0 - 1e-12]) * sc.rates.inner_dt_s)
    assert (late == []) == (late_s <= 0.01 * 3.0)
    assert math.isfinite(late_s)
