"""fal(e, 0.25, delta) in Q7.24 -> Q2.29 against the double formula; continuity at delta."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model.config import make_scale
from firmware_model.qfal import q29_fal_q24
from firmware_model.qmath import INT32_MAX, INT32_MIN

MAX_ERR_LSB = 1.0


def _consts(delta: float) -> tuple[int, int, int]:
    """Threshold and delta^(sigma-1) as firmware_model.config builds them (from the quantised delta)."""
    d = round(delta * 2**24)
    sc = make_scale("delta", (d / 2**24) ** -0.75 * 2**5, max_lsh=0)
    return d, sc.mant, sc.rsh


def fal_ref(e_q24: int, delta_q24: int) -> float:
    """The double fal with the quantised threshold, in LSB of Q2.29."""
    e = e_q24 / 2**24
    dl = delta_q24 / 2**24
    if abs(e) <= dl:
        return e * dl**-0.75 * 2**29
    return (abs(e) ** 0.25) * (1 if e > 0 else -1) * 2**29


DELTAS = (0.01, 0.05, 1e-4, 1.0, 7.5)


@pytest.mark.parametrize("delta", DELTAS)
@pytest.mark.parametrize(
    "e",
    [0, 1, -1, 2, 1000, -1000, 167772, 167773, -167772, -167773, 838861, -838861, INT32_MAX, INT32_MIN, INT32_MIN + 1],
)
def test_fal_edges(delta: float, e: int) -> None:
    d, mant, rsh = _consts(delta)
    assert abs(q29_fal_q24(e, d, mant, rsh) - fal_ref(e, d)) <= MAX_ERR_LSB + 1e-9


@pytest.mark.parametrize("delta", DELTAS)
@given(e=st.integers(INT32_MIN + 1, INT32_MAX))
def test_fal_accuracy_whole_domain(delta: float, e: int) -> None:
    d, mant, rsh = _consts(delta)
    assert abs(q29_fal_q24(e, d, mant, rsh) - fal_ref(e, d)) <= MAX_ERR_LSB + 1e-9


@pytest.mark.parametrize("delta", DELTAS)
def test_fal_continuous_across_delta_to_2_lsb(delta: float) -> None:
    d, mant, rsh = _consts(delta)
    for sign in (1, -1):
        inside = q29_fal_q24(sign * d, d, mant, rsh)
        outside = q29_fal_q24(sign * (d + 1), d, mant, rsh)
        # the jump is what is left after the function's own increment over one input LSB
        expected = fal_ref(sign * (d + 1), d) - fal_ref(sign * d, d)
        assert abs((outside - inside) - expected) <= 2, (inside, outside, expected)


@pytest.mark.parametrize("delta", DELTAS)
@given(e=st.integers(0, INT32_MAX))
def test_fal_is_odd(delta: float, e: int) -> None:
    d, mant, rsh = _consts(delta)
    a = q29_fal_q24(e, d, mant, rsh)
    b = q29_fal_q24(-e, d, mant, rsh)
    assert abs(a + b) <= 1  # the linear branch rounds half up, so -x may differ by 1 LSB


def test_fal_int32_min_is_not_negated() -> None:
    d, mant, rsh = _consts(0.01)
    assert q29_fal_q24(INT32_MIN, d, mant, rsh) == -q29_fal_q24(INT32_MAX, d, mant, rsh)


# --- the shipped constants, from quantize_config, against an independent computation -------


@pytest.mark.parametrize(("which", "delta_paper"), [("eso", 0.01), ("smc", 0.05)])
def test_config_fal_constants_match_an_independent_computation(which: str, delta_paper: float) -> None:
    """The delta threshold and delta^(sigma - 1) that `quantize_config` ships (not rebuilt
    here the way config.py builds them): the threshold is the paper's delta (Table 1:
    0.01 for the ESO, 0.05 for the SMC) rounded to Q7.24; the scale is that threshold to the
    power -0.75 times 2^(29 - 24), computed in 50-digit decimal arithmetic. A scale off by
    any factor (e.g. 0.8) fails both this and the fal it feeds."""
    from decimal import Decimal, getcontext

    from firmware_model.config import PAPER_PARAMS, quantize_config

    cfg = quantize_config(PAPER_PARAMS)
    d_q24 = getattr(cfg, f"{which}_delta_q24")
    sc = getattr(cfg, f"{which}_dinv")
    assert d_q24 == int(Decimal(delta_paper) * 2**24 + Decimal("0.5"))
    getcontext().prec = 50
    exact = (Decimal(d_q24) / Decimal(2**24)) ** Decimal("-0.75") * 32
    shipped = Decimal(sc.mant) * Decimal(2) ** (sc.lsh - sc.rsh)
    assert abs(shipped / exact - 1) <= Decimal(2) ** -30, (shipped, exact)
    # and the fal built from them at the threshold equals delta^0.25 (both branches meet)
    for e in (d_q24, -d_q24, d_q24 // 3):
        got = q29_fal_q24(e, d_q24, sc.mant, sc.rsh)
        want = float(Decimal(e) / Decimal(2**24) * exact / 32 * Decimal(2**29))
        assert abs(got - want) <= MAX_ERR_LSB + 1e-9, (e, got, want)
