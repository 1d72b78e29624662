"""Backstepping kinematic controller (15) and its Lyapunov function (16) (pure functions)."""

from __future__ import annotations

import math

from sim.params import KinematicGains


def wrap_pi(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def tracking_errors(
    pose: tuple[float, float, float], ref_pose: tuple[float, float, float], d_m: float
) -> tuple[float, float, float]:
    """(ex~, ey~, e_th): q_e = T_e (q_r - q), then the paper's shifted errors."""
    x, y, th = pose
    xr, yr, thr = ref_pose
    c = math.cos(th)
    s = math.sin(th)
    dx = xr - x
    dy = yr - y
    e_x = c * dx + s * dy
    e_y = -s * dx + c * dy
    e_th = wrap_pi(thr - th)
    return e_x + d_m * (1.0 - math.cos(e_th)), e_y - d_m * math.sin(e_th), e_th


def kinematic_law(
    errors: tuple[float, float, float], v_r: float, w_r: float, gains: KinematicGains
) -> tuple[float, float]:
    """(15): v_p = k1 ex~ + v_r cos e_th; w_p = w_r + k2 v_r ey~ + k3 v_r sin e_th."""
    ex, ey, eth = errors
    v_p = gains.k1_per_s * ex + v_r * math.cos(eth)
    w_p = w_r + gains.k2_per_m2 * v_r * ey + gains.k3_per_m * v_r * math.sin(eth)
    return v_p, w_p


def lyapunov_v2(errors: tuple[float, float, float], gains: KinematicGains) -> float:
    """(16): V2 = (ex~^2 + ey~^2)/2 + (1 - cos e_th)/k2."""
    ex, ey, eth = errors
    return 0.5 * (ex * ex + ey * ey) + (1.0 - math.cos(eth)) / gains.k2_per_m2
