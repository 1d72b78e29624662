"""sin/cos of binary angles against double math.sin/math.cos, incl. the -90 deg case."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model.qtrig import q30_cos, q30_sin

ONE = 1 << 30
MAX_ERR_LSB = 1.1  # measured 1.03 LSB worst case over a 2^32 / 99991 sweep (docs/FIXED_POINT.md)


def _rad(a: int) -> float:
    return (a & 0xFFFFFFFF) * 2.0 * math.pi / 2**32


def sin_err(a: int) -> float:
    return abs(q30_sin(a) - math.sin(_rad(a)) * ONE)


def cos_err(a: int) -> float:
    return abs(q30_cos(a) - math.cos(_rad(a)) * ONE)


@pytest.mark.parametrize(
    ("deg", "s", "c"),
    [(0, 0, ONE), (90, ONE, 0), (180, 0, -ONE), (270, -ONE, 0), (-90, -ONE, 0), (-180, 0, -ONE)],
)
def test_quadrant_points_exact(deg: int, s: int, c: int) -> None:
    a = (deg * (1 << 32) // 360) & 0xFFFFFFFF
    assert q30_sin(a) == s
    assert q30_cos(a) == c


def test_minus_90_deg_as_signed_int32_and_int32_min() -> None:
    # -90 deg as a signed BAM is -2^30; -180 deg is INT32_MIN, which is never negated
    assert q30_sin(-(1 << 30)) == -ONE
    assert q30_cos(-(1 << 30)) == 0
    assert q30_sin(-(1 << 31)) == 0
    assert q30_cos(-(1 << 31)) == -ONE


EDGE_ANGLES = [k * (1 << 20) + d for k in range(0, 4097, 256) for d in (-(1 << 19) - 1, -(1 << 19), -1, 0, 1, 1 << 19)]


@pytest.mark.parametrize("a", EDGE_ANGLES)
def test_node_and_midpoint_edges(a: int) -> None:
    assert sin_err(a) <= MAX_ERR_LSB
    assert cos_err(a) <= MAX_ERR_LSB


@given(st.integers(0, (1 << 32) - 1))
def test_sin_cos_accuracy(a: int) -> None:
    assert sin_err(a) <= MAX_ERR_LSB
    assert cos_err(a) <= MAX_ERR_LSB
    assert -ONE <= q30_sin(a) <= ONE


@given(st.integers(0, (1 << 32) - 1))
def test_odd_even_symmetry(a: int) -> None:
    assert q30_sin(-a) == -q30_sin(a) or abs(q30_sin(-a) + q30_sin(a)) <= 1
    assert abs(q30_cos(-a) - q30_cos(a)) <= 1
