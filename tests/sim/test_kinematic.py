"""S(q) satisfies the nonholonomic constraint; Lyapunov function (16) under ideal tracking."""

from __future__ import annotations

import itertools
import math

from hypothesis import given
from hypothesis import strategies as st

from sim.kinematic import kinematic_law, lyapunov_v2, tracking_errors, wrap_pi
from sim.params import KinematicGains

angles = st.floats(-10.0, 10.0)


@given(th=angles, al=st.floats(-math.pi, math.pi), d=st.floats(0.0, 1.0), v=st.floats(-2, 2), w=st.floats(-5, 5))
def test_s_of_q_satisfies_constraint(th: float, al: float, d: float, v: float, w: float) -> None:
    """A(q) S(q) V = 0 with A = [sin th, -cos th, d cos alpha], S from paper eq. (1)."""
    phi = th + al
    qdot = (v * math.cos(th) - d * w * math.sin(phi), v * math.sin(th) + d * w * math.cos(phi), w)
    a = (math.sin(th), -math.cos(th), d * math.cos(al))
    assert abs(sum(ai * qi for ai, qi in zip(a, qdot, strict=True))) < 1e-12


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
