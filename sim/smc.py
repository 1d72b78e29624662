"""Integral sliding-mode dynamics controller (17), one channel (docs/ALGORITHM.md step 5)."""

from __future__ import annotations

from sim.fal import fal, sgn
from sim.params import SmcGains


class SmcChannel:
    """s = eps + h1 * integral(fal(eps)); u = (Vdot_p - x2hat + h1 fal(eps) + h2 s + h3 sw(s)) / b0.

    Not in the paper: the integral does not advance while the previous output saturated
    and is clamped to +/- integral_limit (anti-windup); sw(s) is sgn(s) (the paper) or,
    with a boundary layer phi > 0, sat(s / phi) as (h3 / phi) clamp(s, -phi, phi).
    """

    __slots__ = ("b0", "delta", "dt_s", "h1", "h2", "h3", "h3_per_phi", "integral", "limit", "phi", "s", "sigma")

    def __init__(self, gains: SmcGains, *, b0: float, dt_s: float) -> None:
        self.h1 = gains.h1
        self.h2 = gains.h2_per_s
        self.h3 = gains.h3
        self.sigma = gains.sigma
        self.delta = gains.delta
        self.limit = gains.integral_limit
        self.phi = gains.boundary_layer
        self.h3_per_phi = gains.h3_per_boundary
        self.b0 = b0
        self.dt_s = dt_s
        self.integral = 0.0
        self.s = 0.0

    def reset(self) -> None:
        self.integral = 0.0
        self.s = 0.0

    def update(self, eps: float, xdot_p: float, x2hat: float, saturated_prev: bool) -> float:
        """Return the channel input u_i (u1 = u_r + u_l or u2 = u_r - u_l) [V]."""
        f = fal(eps, self.sigma, self.delta)
        if not saturated_prev:
            self.integral += self.dt_s * f
        if self.integral > self.limit:
            self.integral = self.limit
        elif self.integral < -self.limit:
            self.integral = -self.limit
        s = eps + self.h1 * self.integral
        self.s = s
        return (xdot_p - x2hat + self.h1 * f + self.h2 * s + self.switching(s)) / self.b0

    def switching(self, s: float) -> float:
        """h3 sgn(s), or (h3 / phi) clamp(s, -phi, phi) inside a boundary layer phi > 0."""
        phi = self.phi
        if phi > 0.0:
            return self.h3_per_phi * (phi if s > phi else -phi if s < -phi else s)
        return self.h3 * sgn(s)
