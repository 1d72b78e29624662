"""The plant and the reference robot move along the nonholonomic constraint A(q) S(q) = 0;
Lyapunov function (16) under ideal tracking."""

from __future__ import annotations

import dataclasses
import itertools
import math

from hypothesis import given, settings
from hypothesis import strategies as st

from sim.kinematic import kinematic_law, lyapunov_v2, tracking_errors, wrap_pi
from sim.params import KinematicGains
from sim.plant import Plant
from sim.reference import build_reference
from sim.scenario import load_scenario

angles = st.floats(-10.0, 10.0)


@settings(max_examples=200, deadline=None)
@given(th=angles, al=st.floats(-math.pi, math.pi), d=st.floats(0.0, 0.5), v=st.floats(-2, 2), w=st.floats(-5, 5))
def test_plant_pose_rate_satisfies_the_constraint(th: float, al: float, d: float, v: float, w: float) -> None:
    """The plant's own pose integration (sim.plant.Plant.advance, qdot = S(q) V) over a short
    step satisfies A(q) qdot = 0, A = [sin th, -cos th, d cos alpha] (paper eq. (1)); a sign
    or a sin/cos swap in the plant's S(q) breaks it by O(|qdot|)."""
    sc = load_scenario("paper-a")
    sc = dataclasses.replace(sc, load=dataclasses.replace(sc.load, d_m=d, alpha_rad=al), load_step_s=None)
    p = Plant(sc)
    p.th, p.v, p.w = th, v, w
    dt = 1e-6
    x0, y0, th0 = p.x, p.y, p.th
    p.advance(0.0, 0.0, dt)
    qdot = ((p.x - x0) / dt, (p.y - y0) / dt, (p.th - th0) / dt)
    a = (math.sin(th0), -math.cos(th0), d * math.cos(al))
    residual = abs(sum(ai * qi for ai, qi in zip(a, qdot, strict=True)))
    # O(dt) terms of the integration only (the body velocities change by accel x dt)
    assert residual <= 1e-3 * (1.0 + abs(v) + abs(w)), (residual, qdot)
    # and its COM velocity is S(q) V itself
    assert math.hypot(qdot[0] - (v * math.cos(th0) - d * w * math.sin(th0 + al)),
                      qdot[1] - (v * math.sin(th0) + d * w * math.cos(th0 + al))) <= 1e-3 * (1.0 + abs(v) + abs(w))


def test_reference_robot_moves_along_the_constraint() -> None:
    """The reference robot (sim.reference.build_reference, the same S(q) with the load's
    d and alpha) satisfies A(q_r) qdot_r = 0 between consecutive samples."""
    sc = load_scenario("paper-a")
    ref = build_reference(sc, 400)
    d, al, dt = sc.load.d_m, sc.load.alpha_rad, sc.rates.inner_dt_s
    assert d > 0 and al != 0
    worst = 0.0
    for k in range(1, 400):
        th = ref.theta_rad[k]
        qd = ((ref.x_m[k + 1] - ref.x_m[k - 1]) / (2 * dt), (ref.y_m[k + 1] - ref.y_m[k - 1]) / (2 * dt),
              (ref.theta_rad[k + 1] - ref.theta_rad[k - 1]) / (2 * dt))
        worst = max(worst, abs(math.sin(th) * qd[0] - math.cos(th) * qd[1] + d * math.cos(al) * qd[2]))
    assert worst < 1e-5, worst


@given(a=st.floats(-100.0, 100.0))
def test_wrap_pi_range(a: float) -> None:
    w = wrap_pi(a)
    assert -math.pi < w <= math.pi
    assert abs(math.sin(w) - math.sin(a)) < 1e-9 and abs(math.cos(w) - math.cos(a)) < 1e-9


def _qdot(q: tuple[float, float, float], v: float, w: float, d: float) -> tuple[float, float, float]:
    th = q[2]
    return v * math.cos(th) - d * w * math.sin(th), v * math.sin(th) + d * w * math.cos(th), w


def test_lyapunov_v2_does_not_increase_under_ideal_velocity_tracking() -> None:
    """alpha = 0 (error system (14) exact), robot velocity = V_p of (15) at every instant."""
    gains = KinematicGains()
    d, v_r, w_r = 0.05, 0.4, 0.6
    q = [3.0, 0.8, math.radians(15.0)]
    qr = [3.0, 1.0, 0.0]
    h = 1e-3

    def deriv(state: list[float]) -> list[float]:
        rob, ref = state[:3], state[3:]
        vp, wp = kinematic_law(tracking_errors((rob[0], rob[1], rob[2]), (ref[0], ref[1], ref[2]), d), v_r, w_r, gains)
        return [*_qdot((rob[0], rob[1], rob[2]), vp, wp, d), *_qdot((ref[0], ref[1], ref[2]), v_r, w_r, d)]

    state = q + qr
    values = []
    for _ in range(8000):
        values.append(lyapunov_v2(tracking_errors(tuple(state[:3]), tuple(state[3:]), d), gains))  # type: ignore[arg-type]
        k1 = deriv(state)
        k2 = deriv([s + 0.5 * h * k for s, k in zip(state, k1, strict=True)])
        k3 = deriv([s + 0.5 * h * k for s, k in zip(state, k2, strict=True)])
        k4 = deriv([s + h * k for s, k in zip(state, k3, strict=True)])
        state = [s + h / 6 * (a + 2 * b + 2 * c + e) for s, a, b, c, e in zip(state, k1, k2, k3, k4, strict=True)]
    increases = [b - a for a, b in itertools.pairwise(values)]
    assert max(increases) <= 1e-12 * values[0]
    assert values[-1] < 1e-3 * values[0]  # and it actually converges
