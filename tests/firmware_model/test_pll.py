"""The fixed-point wheel-speed estimator (firmware_model.controller.pll_update) against the
float one (sim.velocity.PllChannel) on the same count sequences.

Stated bound, derived: the integer step is the float step plus two roundings per tick
(q += round(a e), om += round(b e), each within 1/2 LSB of Q15.16; the Q1.30 gains add
< 1e-9 counts). The difference (dq, dom) then obeys the estimator's own error recursion
  dq' = (1 - a)(dq + dom) + r1,  dom' = dom - b (dq + dom) + r2,  |r1|, |r2| <= 1/2 LSB,
so it can never exceed 1/2 LSB times the l1 norm of that recursion's impulse responses
(`_rounding_bound_lsb`: 3.8 LSB for speed and 3.2 for the angle at bw T = 0.3, 5.5 and
9.2 at bw T = 0.2, larger as bw T falls). Over 40,000 ticks of a drifting, wobbling wheel (1024..65536 CPR, 500..2000 Hz)
the measured differences stay inside it (max 2.9 LSB speed, 4.4 LSB angle at bw T = 0.2).
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from firmware_model import qformats as qf
from firmware_model.config import PAPER_PARAMS, quantize_config
from firmware_model.controller import FmController, PllChannel, pll_update
from firmware_model.errors import FixedConfigError
from firmware_model.qmath import Diag
from firmware_model.signals import N_SIGNALS
from sim.velocity import PllChannel as FloatPll

LSB = 1.0 / (1 << qf.FRAC_PLL)


def _rounding_bound_lsb(a: float, b: float, n: int = 20_000) -> tuple[float, float]:
    """(speed, angle) worst-case |fixed - float| in LSB: 1/2 LSB x l1 norm of the impulse
    responses from r1 and r2 into dom and dq."""
    tot_om = tot_q = 0.0
    for r1, r2 in ((1.0, 0.0), (0.0, 1.0)):
        dq, dom = r1, r2
        for _ in range(n):
            tot_q += 0.5 * abs(dq)
            tot_om += 0.5 * abs(dom)
            s = dq + dom
            dq, dom = (1.0 - a) * s, dom - b * s
    return tot_om, tot_q


def _counts(k: int, hz: int, cpr: int) -> int:
    t = k / hz
    phi = 3.0 * t + 2.0 * math.sin(2.0 * math.pi * 0.7 * t) + 0.3 * math.sin(2.0 * math.pi * 9.0 * t)
    return math.floor(phi * cpr / (2.0 * math.pi))


@pytest.mark.parametrize(
    ("bw", "hz", "cpr"),
    [(300.0, 1000, 4096), (300.0, 1000, 65536), (100.0, 500, 1024), (250.0, 500, 16384), (1000.0, 2000, 65536)],
)
def test_fixed_pll_matches_float_within_the_rounding_bound(bw: float, hz: int, cpr: int) -> None:
    cfg = quantize_config(dataclasses.replace(PAPER_PARAMS, pll_bandwidth_radps=bw, inner_hz=hz, encoder_cpr=cpr))
    fx = PllChannel()
    fl = FloatPll(bandwidth_radps=bw, dt_s=1.0 / hz)
    d = Diag(N_SIGNALS)
    prev = 0
    worst_om = worst_q = 0.0
    for k in range(40_000):
        c = _counts(k, hz, cpr)
        dc = c - prev if k else 0
        prev = c
        fl.update(dc)
        pll_update(fx, cfg, d, 0, dc)
        worst_om = max(worst_om, abs(fx.om * LSB - fl.om_counts_per_tick))
        worst_q = max(worst_q, abs(fx.q * LSB - fl.q_counts))
    assert d.total == 0
    bound_om, bound_q = _rounding_bound_lsb(fl.a, fl.b)
    assert bound_om < 20 and bound_q < 40  # the bound itself is small: the loop is well damped
    assert worst_om <= bound_om * LSB and worst_q <= bound_q * LSB, (worst_om / LSB, worst_q / LSB)


def _run_fm(offset: int, n: int = 3000, speed_counts_per_tick: int = 97) -> list[tuple[int, int, int, int]]:
    fm = FmController(quantize_config(PAPER_PARAMS))
    start = offset & qf.MASK24
    fm.reset(x0_q20=0, y0_q20=0, th0_frac48=0, th0_turns=0, enc_r0=start, enc_l0=start)
    out = []
    for k in range(n):
        # right wheel forwards, left backwards, both with a slow wobble, from `offset`
        r = (offset + k * speed_counts_per_tick + (k * k) // 5000) & qf.MASK24
        l = (offset - k * speed_counts_per_tick // 2) & qf.MASK24
        fm.step(r, l)
        out.append((fm.pll_r.q, fm.pll_r.om, fm.pll_l.om, fm.v_meas))
    return out


def test_fixed_pll_unwraps_the_24_bit_count_and_is_bit_reproducible() -> None:
    """Counts that cross 2^24 (right wheel up, left wheel down through 0) give the same
    words as counts that never wrap; two runs give the same words."""
    near_wrap = (1 << 24) - 100_000  # right crosses 2^24 after ~1000 ticks
    a = _run_fm(near_wrap)
    b = _run_fm(5_000_000)
    assert a == b
    assert a == _run_fm(near_wrap)
    c = _run_fm(50_000)  # left wheel goes below 0 after ~1000 ticks
    assert c == b
    assert abs(a[-1][1] * LSB - (97 + 2 * 3000 / 5000)) < 0.05  # right speed [counts/tick]


def test_count_difference_config_leaves_the_pll_idle() -> None:
    cfg = quantize_config(dataclasses.replace(PAPER_PARAMS, estimator="count-difference"))
    assert not cfg.est_pll
    fm = FmController(cfg)
    fm.step(0, 0)
    fm.step(100, 60)
    kv = cfg.kv
    assert (fm.pll_r.om, fm.pll_l.om, fm.om_sum) == (0, 0, 0)
    assert fm.v_meas == (160 * kv.mant + (1 << (kv.rsh - 1))) >> kv.rsh


@pytest.mark.parametrize(("bw", "hz"), [(501.0, 1000), (0.0, 1000), (-3.0, 1000), (math.inf, 1000), (251.0, 500)])
def test_quantizer_guards_the_bandwidth(bw: float, hz: int) -> None:
    with pytest.raises(FixedConfigError) as exc:
        quantize_config(dataclasses.replace(PAPER_PARAMS, pll_bandwidth_radps=bw, inner_hz=hz))
    assert exc.value.field == "estimator.bandwidth_radps"
    assert f"(0, {hz / 2:g}] rad/s" in str(exc.value)
    # unused by the count difference: accepted there
    quantize_config(dataclasses.replace(PAPER_PARAMS, pll_bandwidth_radps=bw, inner_hz=hz, estimator="count-difference"))


def test_quantizer_rejects_an_unknown_estimator() -> None:
    with pytest.raises(FixedConfigError) as exc:
        quantize_config(dataclasses.replace(PAPER_PARAMS, estimator="kalman"))
    assert exc.value.field == "estimator.kind"
