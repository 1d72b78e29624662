"""S(q) satisfies the nonholonomic constraint; Lyapunov function (16) under ideal tracking."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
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


# --- error system (14) and V2 (16) with the load offset: exact only for alpha = 0 ---------

D_M = 0.05
Pose = tuple[float, float, float]


def _qdot_offset(q: Pose, v: float, w: float, alpha: float) -> Pose:
    """The COM point's motion, S(q) V with phi = theta + alpha (paper eq. (1))."""
    th = q[2]
    phi = th + alpha
    return v * math.cos(th) - D_M * w * math.sin(phi), v * math.sin(th) + D_M * w * math.cos(phi), w


def _along(f: Callable[[Pose, Pose], Any], q: Pose, qr: Pose, dq: Pose, dqr: Pose) -> Any:
    """Central difference of f(q, q_r) along (dq, dq_r): the time derivative, O(h^2)."""
    h = 1e-6

    def at(s: float) -> Any:
        return np.asarray(f(_step(q, dq, s), _step(qr, dqr, s)), dtype=float)

    return (at(h) - at(-h)) / (2 * h)


def _step(q: Pose, dq: Pose, s: float) -> Pose:
    return q[0] + s * dq[0], q[1] + s * dq[1], q[2] + s * dq[2]


def _states(n: int, seed: int) -> list[tuple[Pose, Pose, float, float, float, float]]:
    """Random robot/reference poses near each other and velocities (v, w, v_r, w_r)."""
    import random

    rng = random.Random(seed)
    out = []
    for _ in range(n):
        q = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi))
        qr = (q[0] + rng.uniform(-0.3, 0.3), q[1] + rng.uniform(-0.3, 0.3), q[2] + rng.uniform(-1.5, 1.5))
        out.append((q, qr, rng.uniform(-1, 1), rng.uniform(-2, 2), rng.uniform(0.1, 1), rng.uniform(-2, 2)))
    return out


def _residual_14(alpha: float, n: int = 4000) -> float:
    """Largest |d/dt (ex~, ey~, e_th) - right side of (14)| over random states."""
    worst = 0.0
    for q, qr, v, w, v_r, w_r in _states(n, seed=1):
        e = tracking_errors(q, qr, D_M)
        fd = _along(lambda a, b: tracking_errors(a, b, D_M), q, qr, _qdot_offset(q, v, w, alpha), _qdot_offset(qr, v_r, w_r, alpha))
        rhs = (w * e[1] + v_r * math.cos(e[2]) - v, -w * e[0] + v_r * math.sin(e[2]), w_r - w)
        worst = max(worst, float(np.max(np.abs(fd - np.asarray(rhs)))))
    return worst


def _v2_increasing_states(alpha: float, n: int = 4000) -> int:
    """States where dV2/dt > 0 with the robot moving exactly at V_p of (15)."""
    gains = KinematicGains()
    count = 0
    for q, qr, _v, _w, v_r, w_r in _states(n, seed=2):
        vp, wp = kinematic_law(tracking_errors(q, qr, D_M), v_r, w_r, gains)
        dv = _along(lambda a, b: lyapunov_v2(tracking_errors(a, b, D_M), gains), q, qr,
                    _qdot_offset(q, vp, wp, alpha), _qdot_offset(qr, v_r, w_r, alpha))
        count += int(dv > 1e-7)
    return count


def test_error_system_14_is_exact_only_for_alpha_zero() -> None:
    """Same-kinematics reference robot: (14) holds to finite-difference accuracy at alpha = 0;
    at alpha = 30 deg terms in d w sin(alpha), d w cos(alpha) remain (README's model section)."""
    assert _residual_14(0.0) < 1e-6
    assert _residual_14(math.radians(30.0)) > 0.05


def test_v2_is_a_strict_lyapunov_function_only_for_alpha_zero() -> None:
    """dV2/dt <= 0 in every random state at alpha = 0; at 30 and -60 deg states with
    dV2/dt > 0 exist, so (16) proves nothing there (the closed loop still converges in
    simulation: tests/sim/test_closed_loop.py)."""
    assert _v2_increasing_states(0.0) == 0
    assert _v2_increasing_states(math.radians(30.0)) > 0
    assert _v2_increasing_states(math.radians(-60.0)) > 0
