"""Integer square root and fourth root against exact / double references."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model.qsqrt import isqrt_u64, q29_root4_q24

U64_EDGES = [0, 1, 2, 3, 4, 15, 16, 17, (1 << 32) - 1, 1 << 32, (1 << 62) - 1, 1 << 62, (1 << 64) - 1]
ROOT4_EDGES = [0, 1, 2, 15, 16, 17, 255, 256, 1 << 20, 1 << 24, (1 << 30) - 1, 1 << 30, (1 << 31) - 1]


# The stated bound (firmware_model/qsqrt.py, docs/FIXED_POINT.md): 0.7486 LSB measured over
# all 2^31 inputs (the C, bit-exact with the model, against long-double sqrt(sqrt(m))).
ROOT4_MAX_ERR_LSB = 0.75


def root4_exact_lsb(m: int) -> float:
    """(m 2^-24)^(1/4) 2^29 = (m 2^92)^(1/4), exact to 2^-20 LSB (integer fourth root)."""
    return math.isqrt(math.isqrt(m << (92 + 80))) / 2**20


def root4_error_lsb(m: int) -> float:
    """|q29_root4_q24(m) - (m 2^-24)^(1/4) 2^29| in LSB of Q2.29."""
    return abs(q29_root4_q24(m) - root4_exact_lsb(m))


@pytest.mark.parametrize("x", U64_EDGES + [k * k + d for k in (1 << 31, (1 << 32) - 1) for d in (-1, 0, 1)])
def test_isqrt_edges_exact(x: int) -> None:
    if 0 <= x < 1 << 64:
        assert isqrt_u64(x) == math.isqrt(x)


@given(st.integers(0, (1 << 64) - 1))
def test_isqrt_exact(x: int) -> None:
    assert isqrt_u64(x) == math.isqrt(x)


@pytest.mark.parametrize("m", ROOT4_EDGES)
def test_root4_edges_within_bound(m: int) -> None:
    assert root4_error_lsb(m) <= ROOT4_MAX_ERR_LSB


def test_root4_zero_and_exact_powers() -> None:
    assert q29_root4_q24(0) == 0
    for k in range(0, 31, 4):  # m = 2^k: the node u = 1 of an octave, exact
        assert q29_root4_q24(1 << k) == 1 << (23 + k // 4)
    assert q29_root4_q24((1 << 31) - 1) == 1805811301  # the C contract's bound (fm_qsqrt.h)


@given(st.integers(0, (1 << 31) - 1))
def test_root4_within_bound(m: int) -> None:
    assert root4_error_lsb(m) <= ROOT4_MAX_ERR_LSB


def test_root4_dense_and_random_sweep_within_bound() -> None:
    """Every octave's start, the interval ends and midpoints, and 100,000 random inputs."""
    rng = random.Random(20261225)
    ms = list(range(0, 5000))
    for e in range(12, 31):  # around each power of two (octave and power-of-16 changes)
        ms += [(1 << e) + d for d in range(-300, 300)]
    for c in range(1, 32):  # every interval of every octave: both ends and the middle
        for k in range(64):
            base = ((64 + k) << 25) >> c
            ms += [base, base + 1, base - 1, base + ((1 << 25) >> (c + 1))]
    ms += [rng.randint(0, (1 << 31) - 1) for _ in range(100_000)]
    worst = max(root4_error_lsb(m) for m in ms if 0 <= m < 1 << 31)
    assert worst <= ROOT4_MAX_ERR_LSB
    assert worst > 0.7  # the sweep reaches the worst cases (interpolation and rounding together)


def test_root4_is_monotonic_on_dense_sweeps() -> None:
    starts = [0, 1 << 16, (1 << 24) - 30000, (1 << 27) - 30000, (1 << 28) - 30000, 1 << 30, (1 << 31) - 60000]
    for s0 in starts:
        prev = q29_root4_q24(s0)
        for m in range(s0 + 1, min(s0 + 60000, 1 << 31)):
            r = q29_root4_q24(m)
            assert r >= prev, m
            prev = r


def test_root4_is_monotonic_across_every_interval_end() -> None:
    for c in range(1, 32):
        for k in range(65):
            end = ((64 + k) << 25) >> c
            lo, hi = max(end - 64, 0), min(end + 64, 1 << 31)
            vals = [q29_root4_q24(m) for m in range(lo, hi)]
            assert vals == sorted(vals), end
