"""Wheel-speed estimation from encoder counts (docs/ALGORITHM.md step 1), one per wheel.

Two estimators, chosen by the scenario's `[estimator] kind`:

- "count-difference": om = dc / T, the one-tick count difference. One count of
  quantisation is a velocity step of 2 pi / (CPR T) rad/s.
- "pll": a tracking loop on the unwrapped wheel angle in the style of ODrive's encoder
  PLL. It predicts the angle with its velocity state, compares the prediction with the
  count and corrects both with a PI law (kp = 2 bw, ki = bw^2 = kp^2 / 4: a critically
  damped loop of bandwidth bw). The angle state is kept relative to the latest count
  (q = estimate - (count + 1/2), in counts), so it stays small however far the wheel
  turns and the uint24 wrap never enters it: only the wrap-safe count difference does.

Forward Euler at T = 1/inner_hz with a = kp T, b = ki T^2: the error dynamics have the
characteristic polynomial z^2 - (2 - a - b) z + (1 - a), stable iff 0 < a < 2, b > 0 and
2 a + b < 4 (bw T < 2 (sqrt 2 - 1) ~ 0.83 for ki = kp^2/4). The configuration keeps
kp T = 2 bw T <= 1 (ODrive's guard, both poles real and inside 0.75), i.e.
bw <= inner_hz / 2 rad/s.
"""

from __future__ import annotations

import math

from common.errors import ConfigError

ESTIMATOR_KINDS: tuple[str, ...] = ("pll", "count-difference")


def pll_max_bandwidth_radps(inner_hz: int) -> float:
    """Largest PLL bandwidth the forward-Euler guard kp T = 2 bw T <= 1 allows [rad/s]."""
    return inner_hz / 2.0


def check_pll_bandwidth(bandwidth_radps: float, inner_hz: int, field: str = "estimator.bandwidth_radps") -> None:
    """ConfigError unless 0 < bw <= inner_hz / 2 (the forward-Euler guard kp T <= 1)."""
    hi = pll_max_bandwidth_radps(inner_hz)
    bw = bandwidth_radps
    if isinstance(bw, bool) or not isinstance(bw, (int, float)) or not math.isfinite(bw) or not 0.0 < bw <= hi:
        raise ConfigError(
            field, bw,
            f"a number in (0, {hi:g}] rad/s at rates.inner_hz = {inner_hz} "
            "(forward-Euler limit kp T = 2 bw T <= 1)",
        )


class PllChannel:
    """One wheel's PLL. q [counts] angle estimate minus the count's centre; om [counts/tick].

    Per tick with the wrap-safe count difference dc (docs/ALGORITHM.md step 1):
      tick 0 (no difference yet): om = 0.
      tick 1: q := 0, om := dc   (seeded with the first difference, as the ESO is seeded)
      later:  q := q - dc + om   (predict one tick ahead, re-reference to the new count)
              e := -q            (phase error: count centre minus prediction)
              q := q + a e;  om := om + b e      (a = kp T, b = ki T^2)
    """

    __slots__ = ("a", "b", "om_counts_per_tick", "q_counts", "ticks")

    def __init__(self, *, bandwidth_radps: float, dt_s: float) -> None:
        kp = 2.0 * bandwidth_radps
        ki = kp * kp / 4.0
        self.a = kp * dt_s
        self.b = ki * dt_s * dt_s
        self.q_counts = 0.0
        self.om_counts_per_tick = 0.0
        self.ticks = 0  # 0, 1, then 2 for every later tick

    def reset(self) -> None:
        """At the centre of the current count, at rest, not yet seeded."""
        self.q_counts = 0.0
        self.om_counts_per_tick = 0.0
        self.ticks = 0

    def update(self, dc: int) -> float:
        """Advance by one tick's count difference; return the speed [counts/tick]."""
        if self.ticks < 2:
            if self.ticks == 1:
                self.q_counts = 0.0
                self.om_counts_per_tick = float(dc)
            self.ticks += 1
            return self.om_counts_per_tick
        q = self.q_counts - dc + self.om_counts_per_tick
        e = -q
        self.q_counts = q + self.a * e
        self.om_counts_per_tick = self.om_counts_per_tick + self.b * e
        return self.om_counts_per_tick


class CountDifference:
    """om = dc: the one-tick count difference [counts/tick]."""

    __slots__ = ()

    def reset(self) -> None:
        """No state."""

    def update(self, dc: int) -> float:
        return float(dc)


WheelEstimator = PllChannel | CountDifference


def make_wheel_estimator(kind: str, *, bandwidth_radps: float, inner_hz: int) -> WheelEstimator:
    """One wheel's estimator by kind; the PLL's bandwidth is checked against the guard."""
    if kind == "count-difference":
        return CountDifference()
    if kind == "pll":
        check_pll_bandwidth(bandwidth_radps, inner_hz)
        return PllChannel(bandwidth_radps=bandwidth_radps, dt_s=1.0 / inner_hz)
    raise ConfigError("estimator.kind", kind, f"one of {', '.join(ESTIMATOR_KINDS)}")
