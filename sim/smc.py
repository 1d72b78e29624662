"""Integral sliding-mode dynamics controller (17), one channel (docs/ALGORITHM.md step 5)."""

from __future__ import annotations

from sim.fal import fal, sgn
from sim.params import SmcGains


class SmcChannel:
    """s = eps + h1 * integral(fal(eps)); u = (Vdot_p - x2hat + h1 fal(eps) + h2 s + h3 sgn(s)) / b0.

    Anti-windup (not in the paper): the integral does not advance while the previous
    output saturated, and is clamped to +/- integral_limit.
    """

    __slots__ = ("b0", "delta", "dt_s", "h1", "h2", "h3", "integral", "limit", "s", "sigma")

    def __init__(self, gains: SmcGains, *, b0: float, dt_s: float) -> None:
        self.h1 = gains.h1
        self.h2 = gains.h2_per_s
        self.h3 = gains.h3
        self.sigma = gains.sigma
        self.delta = gains.delta
        self.limit = gains.integral_limit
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
        return (xdot_p - x2hat + self.h1 * f + self.h2 * s + self.h3 * sgn(s)) / self.b0
