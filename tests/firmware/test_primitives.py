"""Each C primitive against its firmware_model twin: curated edges plus hypothesis breadth.

The static inline helpers of fm_qmath.h are reached through the host-only fmx_* exports
(firmware/port/host/fm_host_exports.c); isqrt, the fourth root, fal and sin/cos directly.
"""

from __future__ import annotations

import ctypes

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware import cbind
from firmware_model.config import PAPER_PARAMS, quantize_config
from firmware_model.qfal import q29_fal_q24
from firmware_model.qmath import (
    INT32_MAX,
    INT32_MIN,
    INT64_MAX,
    INT64_MIN,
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
from firmware_model.qsqrt import isqrt_u64, q29_root4_q24
from firmware_model.qtrig import q30_cos, q30_sin
from firmware_model.signals import N_SIGNALS

I32 = st.integers(INT32_MIN, INT32_MAX)
U32 = st.integers(0, 0xFFFFFFFF)
U64 = st.integers(0, (1 << 64) - 1)
EDGES32 = [INT32_MIN, INT32_MIN + 1, -(1 << 30), -2, -1, 0, 1, 2, 1 << 30, INT32_MAX - 1, INT32_MAX]
EDGES_U32 = [0, 1, 2, 3, (1 << 30) - 1, 1 << 30, (1 << 30) + 1, 1 << 31, (1 << 31) + 1, 0xC0000000, 0xFFFFFFFF]
EDGES_U64 = [0, 1, 2, 3, 4, 15, 16, (1 << 32) - 1, 1 << 32, (1 << 62) - 1, 1 << 62, (1 << 63) + 7, (1 << 64) - 1]


@pytest.fixture(scope="module")
def x(lib: ctypes.CDLL) -> ctypes.CDLL:
    i32, u32, i64, u8 = ctypes.c_int32, ctypes.c_uint32, ctypes.c_int64, ctypes.c_uint8
    pd = ctypes.POINTER(cbind.FmDiagT)
    sigs = {
        "fmx_q32_sat": ((pd, u8, i64), i32),
        "fmx_q32_clamp": ((i64, i32), i32),
        "fmx_q_rshift_rnd": ((i64, ctypes.c_uint), i64),
        "fmx_q_mul_rnd": ((i32, i32, ctypes.c_uint), i64),
        "fmx_q32_sat_add": ((pd, u8, i32, i32), i32),
        "fmx_q32_sat_sub": ((pd, u8, i32, i32), i32),
        "fmx_q32_sat_neg": ((i32,), i32),
        "fmx_q32_sat_abs": ((i32,), i32),
        "fmx_q_sgn": ((i32,), i32),
        "fmx_q_scale_apply": ((i32, i32, u8, u8), i64),
        "fmx_s32_from_u32": ((u32,), i32),
    }
    for name, (args, res) in sigs.items():
        f = getattr(lib, name)
        f.argtypes = args
        f.restype = res
    return lib


def _sat_pair(x: ctypes.CDLL, fn: str, *args: int) -> None:
    """The C and the model give the same value and count the same saturation."""
    d = Diag(N_SIGNALS)
    cd = cbind.FmDiagT()
    model = {"fmx_q32_sat": q32_sat, "fmx_q32_sat_add": q32_sat_add, "fmx_q32_sat_sub": q32_sat_sub}[fn]
    want = model(d, 7, *args)
    got = getattr(x, fn)(ctypes.byref(cd), 7, *args)
    assert got == want
    assert (cd.counts[7], cd.tick_events, cd.total) == (d.counts[7], d.tick_events, d.total)


@pytest.mark.parametrize("v", [INT64_MIN, INT32_MIN - 1, *EDGES32, INT32_MAX + 1, INT64_MAX])
def test_q32_sat_edges(x: ctypes.CDLL, v: int) -> None:
    _sat_pair(x, "fmx_q32_sat", v)


@given(a=I32, b=I32)
def test_sat_add_sub(x: ctypes.CDLL, a: int, b: int) -> None:
    _sat_pair(x, "fmx_q32_sat_add", a, b)
    _sat_pair(x, "fmx_q32_sat_sub", a, b)


@pytest.mark.parametrize("a", EDGES32)
@pytest.mark.parametrize("b", EDGES32)
def test_sat_add_sub_edges(x: ctypes.CDLL, a: int, b: int) -> None:
    _sat_pair(x, "fmx_q32_sat_add", a, b)
    _sat_pair(x, "fmx_q32_sat_sub", a, b)


@given(a=I32, b=I32, n=st.integers(1, 62))
def test_q_mul_rnd(x: ctypes.CDLL, a: int, b: int, n: int) -> None:
    assert x.fmx_q_mul_rnd(a, b, n) == q_mul_rnd(a, b, n)


@pytest.mark.parametrize("a", EDGES32)
@pytest.mark.parametrize("n", [1, 2, 20, 30, 31, 36, 62])
def test_q_mul_rnd_edges(x: ctypes.CDLL, a: int, n: int) -> None:
    for b in EDGES32:
        assert x.fmx_q_mul_rnd(a, b, n) == q_mul_rnd(a, b, n)


@given(v=st.integers(INT64_MIN, INT64_MAX - (1 << 61)), n=st.integers(1, 62))
def test_q_rshift_rnd(x: ctypes.CDLL, v: int, n: int) -> None:
    assert x.fmx_q_rshift_rnd(v, n) == q_rshift_rnd(v, n)


@given(v=st.integers(INT64_MIN, INT64_MAX), lim=st.integers(0, INT32_MAX))
def test_q32_clamp(x: ctypes.CDLL, v: int, lim: int) -> None:
    assert x.fmx_q32_clamp(v, lim) == q32_clamp(v, lim)


@pytest.mark.parametrize("v", EDGES32)
def test_neg_abs_sgn_edges(x: ctypes.CDLL, v: int) -> None:
    assert x.fmx_q32_sat_neg(v) == q32_sat_neg(v)
    assert x.fmx_q32_sat_abs(v) == q32_sat_abs(v)
    assert x.fmx_q_sgn(v) == q_sgn(v)


@given(v=U32)
def test_s32_from_u32(x: ctypes.CDLL, v: int) -> None:
    assert x.fmx_s32_from_u32(v) == s32_from_u32(v)


@pytest.mark.parametrize("v", EDGES_U32)
def test_s32_from_u32_edges(x: ctypes.CDLL, v: int) -> None:
    assert x.fmx_s32_from_u32(v) == s32_from_u32(v)


@given(
    v=st.integers(-(1 << 24), 1 << 24),
    mant=st.integers(1 << 30, (1 << 31) - 1),
    shift=st.one_of(st.tuples(st.integers(0, 7), st.just(0)), st.tuples(st.just(0), st.integers(1, 62))),
)
def test_q_scale_apply(x: ctypes.CDLL, v: int, mant: int, shift: tuple[int, int]) -> None:
    """Includes negative x with a left shift (the model's C comment shifted a negative
    int64 left: undefined behaviour; the C multiplies by 2^lsh)."""
    lsh, rsh = shift
    assert x.fmx_q_scale_apply(v, mant, lsh, rsh) == q_scale_apply(v, mant, lsh, rsh)


@pytest.mark.parametrize("v", EDGES_U64)
def test_isqrt_edges(lib: ctypes.CDLL, v: int) -> None:
    assert lib.isqrt_u64(v) == isqrt_u64(v)


@given(v=U64)
@settings(max_examples=300)
def test_isqrt(lib: ctypes.CDLL, v: int) -> None:
    assert lib.isqrt_u64(v) == isqrt_u64(v)


@given(k=st.integers(1, (1 << 32) - 1))
def test_isqrt_perfect_squares_and_neighbours(lib: ctypes.CDLL, k: int) -> None:
    for v in (k * k - 1, k * k, k * k + 1):
        if v < 1 << 64:
            assert lib.isqrt_u64(v) == isqrt_u64(v)


@pytest.mark.parametrize("m", [0, 1, 2, 15, 16, 17, (1 << 24) - 1, 1 << 24, (1 << 28) - 1, 1 << 28, INT32_MAX])
def test_root4_edges(lib: ctypes.CDLL, m: int) -> None:
    assert lib.q29_root4_q24(m) == q29_root4_q24(m)


@given(m=st.integers(0, INT32_MAX))
@settings(max_examples=500)
def test_root4(lib: ctypes.CDLL, m: int) -> None:
    assert lib.q29_root4_q24(m) == q29_root4_q24(m)


@pytest.fixture(scope="module")
def dinv() -> tuple[int, cbind.FmScaleT, int, int]:
    cfg = quantize_config(PAPER_PARAMS)
    k = cfg.eso_dinv
    return cfg.eso_delta_q24, cbind.FmScaleT(k.mant, k.lsh, k.rsh), k.mant, k.rsh


@given(e=I32)
@settings(max_examples=400)
def test_fal(lib: ctypes.CDLL, dinv: tuple[int, cbind.FmScaleT, int, int], e: int) -> None:
    delta, k, mant, rsh = dinv
    assert lib.q29_fal_q24(e, delta, k) == q29_fal_q24(e, delta, mant, rsh)


def test_fal_edges(lib: ctypes.CDLL, dinv: tuple[int, cbind.FmScaleT, int, int]) -> None:
    delta, k, mant, rsh = dinv
    for e in [*EDGES32, delta - 1, delta, delta + 1, -delta - 1, -delta, -delta + 1]:
        assert lib.q29_fal_q24(e, delta, k) == q29_fal_q24(e, delta, mant, rsh), e


@given(a=U32)
@settings(max_examples=500)
def test_sin_cos(lib: ctypes.CDLL, a: int) -> None:
    assert lib.q30_sin(a) == q30_sin(a)
    assert lib.q30_cos(a) == q30_cos(a)


def test_sin_cos_every_node_and_quadrant_edge(lib: ctypes.CDLL) -> None:
    """Every table node (+/-1 BAM and the half-way tie) in all four quadrants."""
    for q in range(4):
        for i in range(0, 1025):
            base = (q << 30) + (i << 20)
            for a in (base - 1, base, base + 1, base + (1 << 19), base + (1 << 19) - 1):
                a &= 0xFFFFFFFF
                assert lib.q30_sin(a) == q30_sin(a), a
                assert lib.q30_cos(a) == q30_cos(a), a


@given(u=st.one_of(I32, st.integers(-(1 << 26), 1 << 26), st.sampled_from([1 << 17, -(1 << 17), 3 << 17])))
@settings(max_examples=400)
def test_volt_q21_to_mv_is_the_wire_rounding(x: ctypes.CDLL, u: int) -> None:
    """The C node's integer mV conversion equals hil's float mv_from_volts (incl. ties such
    as 2^17 = 62.5 mV and the +/-32767 saturation)."""
    from firmware_model.boundary import from_q
    from protocol.codec import mv_from_volts

    x.fmx_volt_q21_to_mv.argtypes = (ctypes.c_int32,)
    x.fmx_volt_q21_to_mv.restype = ctypes.c_int16
    assert x.fmx_volt_q21_to_mv(u) == mv_from_volts(from_q(u, 21))


@given(v=I32, mant=st.integers(1 << 30, (1 << 31) - 1), lsh=st.integers(0, 7))
def test_q_scale_apply_wide_input_saturates_alike(x: ctypes.CDLL, v: int, mant: int, lsh: int) -> None:
    """Any int32 x with a left shift: where x mant 2^lsh leaves int64 the C clamps to the
    int64 bound, and after the int32 saturation every caller applies it equals the model."""
    d = Diag(N_SIGNALS)
    got = x.fmx_q_scale_apply(v, mant, lsh, 0)
    want = q_scale_apply(v, mant, lsh, 0)
    if INT64_MIN <= want <= INT64_MAX:
        assert got == want
    assert q32_sat(d, 0, got) == q32_sat(d, 0, want)


def test_isqrt_high_word_near_every_perfect_square(lib: ctypes.CDLL) -> None:
    """The 32-bit Newton root of the high word (two steps and a multiply check) at its hard
    cases: y = k^2 - 1, k^2, k^2 + 1 for every root k of the normalised range."""
    import math

    for k in range(1 << 15, 1 << 16):
        for y in (k * k - 1, k * k, k * k + 1):
            if (1 << 30) <= y < (1 << 32):
                assert lib.isqrt_u64(y << 32) == math.isqrt(y << 32), y
