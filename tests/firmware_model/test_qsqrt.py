"""Integer square root and fourth root against exact / double references."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model.qsqrt import isqrt_u64, q29_root4_q24

U64_EDGES = [0, 1, 2, 3, 4, 15, 16, 17, (1 << 32) - 1, 1 << 32, (1 << 62) - 1, 1 << 62, (1 << 64) - 1]
ROOT4_EDGES = [0, 1, 2, 15, 16, 17, 255, 256, 1 << 20, 1 << 24, (1 << 30) - 1, 1 << 30, (1 << 31) - 1]


def root4_error_lsb(m: int) -> float:
    """|q29_root4_q24(m) - (m 2^-24)^(1/4) 2^29| in LSB of Q2.29."""
    return abs(q29_root4_q24(m) - (m / 2**24) ** 0.25 * 2**29)


@pytest.mark.parametrize("x", U64_EDGES + [k * k + d for k in (1 << 31, (1 << 32) - 1) for d in (-1, 0, 1)])
def test_isqrt_edges_exact(x: int) -> None:
    if 0 <= x < 1 << 64:
        assert isqrt_u64(x) == math.isqrt(x)


@given(st.integers(0, (1 << 64) - 1))
def test_isqrt_exact(x: int) -> None:
    assert isqrt_u64(x) == math.isqrt(x)


@pytest.mark.parametrize("m", ROOT4_EDGES)
def test_root4_edges_within_one_lsb(m: int) -> None:
    assert root4_error_lsb(m) <= 1.0


@given(st.integers(0, (1 << 31) - 1))
def test_root4_within_one_lsb(m: int) -> None:
    assert root4_error_lsb(m) <= 1.0


def test_root4_is_monotonic_on_a_dense_sweep() -> None:
    prev = -1
    for m in list(range(0, 70000)) + list(range(1 << 30, (1 << 30) + 70000)):
        r = q29_root4_q24(m)
        assert r >= prev
        prev = r if m != 69999 else -1
