"""sim.smc: the integral sliding-mode channel, its anti-windup clamp above all.

The shipped scenarios never reach the clamp (the integral peaks at 0.011-0.024 against
0.5), so these tests drive it there: one channel fed a persistent error, and a closed loop
on a drive all but stalled (tests/data/stalled-drive.toml says why that one reaches it).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.closed_loop import simulate
from sim.controller_api import RefSample
from sim.controllers import EsoSmcController
from sim.fal import fal, sgn
from sim.params import SmcGains
from sim.scenario import Scenario, load_scenario
from sim.smc import SmcChannel

STALLED = Path(__file__).resolve().parents[1] / "data" / "stalled-drive.toml"
DT_S = 1e-3


@pytest.mark.parametrize("eps", [0.3, -0.3])
def test_integral_stops_at_its_limit_and_the_output_uses_the_clamped_value(eps: float) -> None:
    g = SmcGains()
    ch = SmcChannel(g, b0=5.0, dt_s=DT_S)
    f = fal(eps, g.sigma, g.delta)
    n_to_limit = int(g.integral_limit / (DT_S * abs(f))) + 1
    for _ in range(n_to_limit - 1):
        ch.update(eps, 0.0, 0.0, False)
    assert abs(ch.integral) < g.integral_limit  # still integrating freely
    for _ in range(n_to_limit):  # twice the time it needs to reach the limit
        u = ch.update(eps, 0.1, 0.2, False)
        assert abs(ch.integral) <= g.integral_limit
    clamped = g.integral_limit if eps > 0 else -g.integral_limit
    assert ch.integral == clamped
    s = eps + g.h1 * clamped
    assert ch.s == s
    assert u == (0.1 - 0.2 + g.h1 * f + g.h2_per_s * s + g.h3 * sgn(s)) / 5.0


def test_integral_does_not_advance_while_the_previous_output_saturated() -> None:
    ch = SmcChannel(SmcGains(), b0=5.0, dt_s=DT_S)
    ch.update(0.3, 0.0, 0.0, False)
    before = ch.integral
    ch.update(0.3, 0.0, 0.0, True)
    assert ch.integral == before > 0.0


class _Recording(EsoSmcController):
    """The float controller, recording (integral_v, integral_w, saturated) after each tick."""

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        self.rows: list[tuple[float, float, bool]] = []

    def step(self, enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        u = super().step(enc_r, enc_l, ref)
        self.rows.append((self.smc_v.integral, self.smc_w.integral, self.saturated_prev))
        return u


def test_stalled_drive_holds_both_integrals_at_the_clamp() -> None:
    """Closed loop: the plant's motor gives 1 % of its nominal torque, so the speed error
    persists; both integrals rise to +limit, stay there (about 170 ticks with the output
    inside the supply, then frozen by the saturation) and never pass it."""
    sc = load_scenario(STALLED)
    lim = sc.gains.smc.integral_limit
    ctl = _Recording(sc)
    res = simulate(sc, ctl)
    assert len(ctl.rows) == res.t_s.size == 1000
    for ch in (0, 1):
        seq = [row[ch] for row in ctl.rows]
        assert max(abs(i) for i in seq) == lim
        first = next(k for k, i in enumerate(seq) if i == lim)
        assert 400 < first < 800
        assert all(i == lim for i in seq[first:])  # reached, then held to the end
        unsaturated_at_clamp = sum(1 for row in ctl.rows[first:] if not row[2])
        assert unsaturated_at_clamp >= 100  # the clamp, not only the saturation freeze, holds it
    assert res.saturated[-1]  # and the supply does saturate later: 511 V is not enough


@pytest.mark.parametrize(("s", "expected"), [(0.0, 0.0), (0.001, 0.05), (-0.001, -0.05), (0.002, 0.1),
                                             (0.5, 0.1), (-0.5, -0.1)])
def test_boundary_layer_is_h3_sat_s_over_phi(s: float, expected: float) -> None:
    """phi = 2 mm/s: the switching term is linear inside the layer and h3 sgn(s) outside."""
    ch = SmcChannel(SmcGains(h3=0.1, boundary_layer=0.002), b0=5.0, dt_s=DT_S)
    assert ch.switching(s) == pytest.approx(expected, rel=1e-12)


def test_without_a_boundary_layer_the_switching_term_is_the_papers_sgn() -> None:
    ch = SmcChannel(SmcGains(h3=0.1), b0=5.0, dt_s=DT_S)
    assert [ch.switching(s) for s in (-1e-9, 0.0, 1e-9)] == [-0.1 * sgn(1.0), 0.0, 0.1]
