"""Wheel odometry of the axle midpoint and the COM-point pose (docs/ALGORITHM.md step 2)."""

from __future__ import annotations

import math


class Odometry:
    """Midpoint-rule dead reckoning of P_o from count differences; reports the offset point.

    The controller tracks the point at distance d, angle alpha from P_o (the paper's q);
    integrating P_o and offsetting is exact for any rigid point, so no error builds up
    from the offset.
    """

    __slots__ = ("alpha_rad", "b_m", "d_m", "m_per_count", "theta_rad", "x_m", "y_m")

    def __init__(self, *, r_m: float, b_m: float, d_m: float, alpha_rad: float, cpr: int) -> None:
        self.m_per_count = r_m * 2.0 * math.pi / cpr  # wheel rim travel per count [m]
        self.b_m = b_m
        self.d_m = d_m
        self.alpha_rad = alpha_rad
        self.x_m = 0.0  # axle midpoint P_o
        self.y_m = 0.0
        self.theta_rad = 0.0

    def reset(self, pose0: tuple[float, float, float]) -> None:
        """Start from the COM-point pose (x0, y0, theta0)."""
        x0, y0, th0 = pose0
        self.x_m = x0 - self.d_m * math.cos(th0 + self.alpha_rad)
        self.y_m = y0 - self.d_m * math.sin(th0 + self.alpha_rad)
        self.theta_rad = th0

    def update(self, dc_r: int, dc_l: int) -> None:
        """Advance by one tick's signed count differences (right, left)."""
        ds = self.m_per_count * (dc_r + dc_l) / 2.0
        dth = self.m_per_count * (dc_r - dc_l) / (2.0 * self.b_m)
        mid = self.theta_rad + dth / 2.0
        self.x_m += ds * math.cos(mid)
        self.y_m += ds * math.sin(mid)
        self.theta_rad += dth

    def com_pose(self) -> tuple[float, float, float]:
        """The tracked point q = P_o + d (cos(theta + alpha), sin(theta + alpha))."""
        th = self.theta_rad
        return (
            self.x_m + self.d_m * math.cos(th + self.alpha_rad),
            self.y_m + self.d_m * math.sin(th + self.alpha_rad),
            th,
        )
