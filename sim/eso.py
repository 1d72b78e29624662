"""Nonlinear extended state observer (8)-(9), forward Euler, one channel (docs/ALGORITHM.md step 4)."""

from __future__ import annotations

from sim.fal import fal
from sim.params import EsoGains


class EsoChannel:
    """x1hat tracks the measured velocity, x2hat the lumped disturbance f0 of (5)."""

    __slots__ = ("b0", "beta1", "beta2", "delta", "dt_s", "sigma", "started", "x1hat", "x2hat")

    def __init__(self, gains: EsoGains, *, b0: float, dt_s: float) -> None:
        self.beta1 = gains.beta1_per_s
        self.beta2 = gains.beta2_per_s2
        self.sigma = gains.sigma
        self.delta = gains.delta
        self.b0 = b0
        self.dt_s = dt_s
        self.x1hat = 0.0
        self.x2hat = 0.0
        self.started = False

    def reset(self) -> None:
        self.x1hat = 0.0
        self.x2hat = 0.0
        self.started = False

    def update(self, x1: float, u_prev: float) -> None:
        """One tick with the measured x1 and the input applied over the last period.

        The first call only initialises x1hat := x1 (x2hat := 0), so the observer does not
        start with a velocity error it would mistake for a disturbance.
        """
        if not self.started:
            self.x1hat = x1
            self.x2hat = 0.0
            self.started = True
            return
        e1 = self.x1hat - x1
        x2_old = self.x2hat
        self.x1hat += self.dt_s * (x2_old - self.beta1 * e1 + self.b0 * u_prev)
        self.x2hat = x2_old + self.dt_s * (-self.beta2 * fal(e1, self.sigma, self.delta))
