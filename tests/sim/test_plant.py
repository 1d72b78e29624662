"""Plant: motor + friction steady state, encoder model, f0_true, load placement."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sim.params import nominal_b0
from sim.plant import Plant
from sim.scenario import InitialState, load_scenario


def _still(name: str = "unloaded"):  # type: ignore[no-untyped-def]
    sc = load_scenario(name)
    return dataclasses.replace(sc, initial=InitialState(x_m=0.0, y_m=0.0, theta_rad=0.0, v_mps=0.0, w_radps=0.0))


def test_steady_wheel_speed_matches_motor_and_friction() -> None:
    """Equal voltages: M1 u = M2 omega + r f_wheel at steady state (unloaded: f_r = f_l)."""
    sc = _still()
    p = Plant(sc)
    u = 6.0
    for _ in range(3000):
        p.advance(u, u, 1e-3)
    rb = sc.robot
    f = rb.mu * rb.m1_kg * rb.g_mps2 / 2 + rb.mu * rb.mw_kg * rb.g_mps2
    om = (rb.M1_nm_per_v * u - rb.r_m * f) / rb.M2_nms_per_rad
    assert p.state.v_mps == pytest.approx(om * rb.r_m, rel=1e-6)
    assert abs(p.state.w_radps) < 1e-9
    assert p.state.y_m == pytest.approx(0.0, abs=1e-9)


def test_offset_load_turns_the_robot_under_equal_voltages() -> None:
    """d sin(alpha) couples v into w (S^T B row 2) and the friction split is uneven."""
    p = Plant(_still("paper-a"))
    for _ in range(1000):
        p.advance(6.0, 6.0, 1e-3)
    assert abs(p.state.w_radps) > 1e-3


def test_encoder_counts_follow_wheel_angles() -> None:
    sc = _still()
    p = Plant(sc)
    p.advance(5.0, -5.0, 0.2)
    st = p.state
    cpr = sc.drive.encoder_cpr
    assert p.encoder_counts() == (
        math.floor(st.phi_r_rad * cpr / (2 * math.pi)) % (1 << 24),
        math.floor(st.phi_l_rad * cpr / (2 * math.pi)) % (1 << 24),
    )
    assert st.phi_r_rad > 0 > st.phi_l_rad


def test_f0_true_is_vdot_minus_b0_u() -> None:
    sc = load_scenario("paper-a")
    p = Plant(sc)
    p.advance(7.0, 5.0, 0.05)
    f1, f2 = p.f0_true()
    v0, w0 = p.state.v_mps, p.state.w_radps
    h = 1e-6
    p.advance(7.0, 5.0, h)
    b01, b02 = nominal_b0(sc.robot)
    assert (p.state.v_mps - v0) / h - b01 * 12.0 == pytest.approx(f1, rel=1e-4)
    assert (p.state.w_radps - w0) / h - b02 * 2.0 == pytest.approx(f2, rel=1e-4)


def test_load_is_placed_at_the_load_step_time() -> None:
    sc = load_scenario("load-step")
    p = Plant(sc)
    assert not p.loaded
    m_unloaded = p.m
    for _ in range(int(sc.load_step_s * 1000) - 1):  # type: ignore[operator]
        p.advance(5.0, 5.0, 1e-3)
    assert not p.loaded
    st = p.state
    p.advance(5.0, 5.0, 1e-3)
    p.advance(5.0, 5.0, 1e-3)
    assert p.loaded and p.m == pytest.approx(m_unloaded + sc.load.ml_kg)
    assert abs(p.state.v_mps - st.v_mps) < 0.01  # velocity continuous across placement
