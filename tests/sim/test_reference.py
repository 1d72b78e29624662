"""The reference robot: same kinematics S(q_r), paper circle, figure-eight, line."""

from __future__ import annotations

import math

import numpy as np

from sim.reference import build_reference
from sim.scenario import load_scenario


def test_circle_reference_robot_com_stays_on_a_circle() -> None:
    sc = load_scenario("paper-a")
    ref = build_reference(sc, 20000)
    assert (ref.x_m[0], ref.y_m[0], ref.theta_rad[0]) == (3.0, 1.0, 0.0)
    # P_o runs a circle of radius v/w; the COM point is rigidly offset, so it does too
    d, al = sc.load.d_m, sc.load.alpha_rad
    px = ref.x_m - d * np.cos(ref.theta_rad + al)
    py = ref.y_m - d * np.sin(ref.theta_rad + al)
    radius = 0.4 / 0.6
    cx, cy = px[0], py[0] + radius
    assert np.max(np.abs(np.hypot(px - cx, py - cy) - radius)) < 1e-9
    assert abs(ref.theta_rad[-1] - 0.6 * 20.0) < 1e-9


def test_figure8_closes_after_one_period() -> None:
    sc = load_scenario("figure8")
    n = int(sc.trajectory.period_s * sc.rates.inner_hz)
    ref = build_reference(sc, n)
    assert abs(ref.x_m[-1] - ref.x_m[0]) < 1e-6 and abs(ref.y_m[-1] - ref.y_m[0]) < 1e-6
    assert abs(ref.theta_rad[-1] - ref.theta_rad[0]) < 1e-6
    assert np.all(ref.v_mps > 0.2) and np.ptp(ref.w_radps) > 1.0  # smooth, always moving, turns both ways
    span = np.ptp(ref.x_m), np.ptp(ref.y_m)
    assert 2.0 < max(span) < 2.6


def test_line_reference_is_straight() -> None:
    sc = load_scenario("line")
    ref = build_reference(sc, 5000)
    assert np.max(np.abs(ref.y_m)) < 1e-12 and math.isclose(ref.x_m[-1], 0.4 * 5.0, rel_tol=1e-12)
