"""Rounding and saturation of firmware_model.qmath against apytypes (bit-exact oracle)."""

from __future__ import annotations

import apytypes as apy
import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model.qmath import (
    INT32_MAX,
    INT32_MIN,
    Diag,
    q32_clamp,
    q32_sat,
    q32_sat_abs,
    q32_sat_add,
    q32_sat_neg,
    q32_sat_sub,
    q_mul_rnd,
    q_rshift_rnd,
    q_scale_apply,
    q_sgn,
    s32_from_u32,
)

I32 = st.integers(INT32_MIN, INT32_MAX)
I64 = st.integers(-(1 << 62), (1 << 62) - 1)
EDGES32 = [INT32_MIN, INT32_MIN + 1, -2, -1, 0, 1, 2, INT32_MAX - 1, INT32_MAX]


def _apy_round(x: int, n: int, frac: int = 40) -> int:
    """x 2^-frac rounded to frac - n fraction bits, ties towards +inf (apytypes TIES_POS)."""
    a = apy.APyFixed(x & ((1 << 104) - 1), bits=104, frac_bits=frac)
    r = a.cast(int_bits=104 - frac, frac_bits=frac - n, quantization=apy.QuantizationMode.TIES_POS)
    return _signed(r.to_bits(), r.bits)


def _apy_sat32(x: int) -> int:
    a = apy.APyFixed(x & ((1 << 80) - 1), bits=80, frac_bits=0)
    r = a.cast(int_bits=32, frac_bits=0, overflow=apy.OverflowMode.SAT)
    return _signed(r.to_bits(), 32)


def _signed(bits: int, width: int) -> int:
    return bits - (1 << width) if bits >> (width - 1) else bits


@given(I64, st.integers(1, 40))
def test_rshift_rnd_matches_apytypes_ties_pos(x: int, n: int) -> None:
    assert q_rshift_rnd(x, n) == _apy_round(x, n)


@pytest.mark.parametrize("x", [-5, -3, -1, 1, 3, 5, -(1 << 40) - 1, (1 << 40) + 1])
def test_rshift_rnd_ties_go_up(x: int) -> None:
    # x / 2 with x odd is an exact tie: half up means towards +inf for both signs
    assert q_rshift_rnd(x, 1) == (x + 1) // 2
    assert q_rshift_rnd(x, 1) == _apy_round(x, 1)


@given(I32, I32, st.integers(1, 62))
def test_mul_rnd_matches_apytypes(a: int, b: int, n: int) -> None:
    fa = apy.APyFixed(a & 0xFFFFFFFF, bits=32, frac_bits=16)
    fb = apy.APyFixed(b & 0xFFFFFFFF, bits=32, frac_bits=16)
    p = (fa * fb).cast(int_bits=64, frac_bits=32 - n, quantization=apy.QuantizationMode.TIES_POS)
    assert q_mul_rnd(a, b, n) == _signed(p.to_bits(), p.bits)


@given(st.integers(-(1 << 70), 1 << 70))
def test_sat32_matches_apytypes(x: int) -> None:
    d = Diag(1)
    assert q32_sat(d, 0, x) == _apy_sat32(x)
    assert d.counts[0] == int(x > INT32_MAX or x < INT32_MIN)


@pytest.mark.parametrize("a", EDGES32)
@pytest.mark.parametrize("b", EDGES32)
def test_sat_add_sub_at_int32_boundaries(a: int, b: int) -> None:
    d = Diag(2)
    assert q32_sat_add(d, 0, a, b) == _apy_sat32(a + b)
    assert q32_sat_sub(d, 1, a, b) == _apy_sat32(a - b)
    assert d.counts[0] == int(not INT32_MIN <= a + b <= INT32_MAX)
    assert d.counts[1] == int(not INT32_MIN <= a - b <= INT32_MAX)
    assert d.total == d.counts[0] + d.counts[1]


@pytest.mark.parametrize("x", EDGES32)
def test_neg_abs_never_produce_out_of_range(x: int) -> None:
    assert q32_sat_neg(x) == _apy_sat32(-x)
    assert q32_sat_abs(x) == _apy_sat32(abs(x))
    assert INT32_MIN <= q32_sat_neg(x) <= INT32_MAX


def test_clamp_and_sgn() -> None:
    assert q32_clamp(10, 3) == 3
    assert q32_clamp(-10, 3) == -3
    assert q32_clamp(2, 3) == 2
    assert [q_sgn(v) for v in (-7, 0, 9)] == [-1, 0, 1]


@given(st.integers(-(1 << 24), 1 << 24), st.integers(1 << 30, (1 << 31) - 1), st.integers(0, 62))
def test_scale_apply_rounds_half_up(x: int, mant: int, rsh: int) -> None:
    got = q_scale_apply(x, mant, 0, rsh)
    if rsh == 0:
        assert got == x * mant
    else:
        assert got == _apy_round(x * mant, rsh, frac=62)


def test_scale_apply_left_shift() -> None:
    assert q_scale_apply(-3, 1 << 30, 5, 0) == -3 << 35


@given(st.integers(-(1 << 40), 1 << 40))
def test_s32_from_u32(x: int) -> None:
    v = s32_from_u32(x)
    assert INT32_MIN <= v <= INT32_MAX
    assert (v - x) % (1 << 32) == 0
