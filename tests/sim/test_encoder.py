"""Encoder counts: uint24 wrap and wrap-safe signed differences."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from sim.controller_api import ENCODER_MODULUS
from sim.encoder import count_delta, counts_from_angle


def test_counts_floor_and_wrap() -> None:
    cpr = 65536
    assert counts_from_angle(0.0, cpr) == 0
    assert counts_from_angle(2 * math.pi, cpr) == cpr
    assert counts_from_angle(-1e-9, cpr) == ENCODER_MODULUS - 1  # floor, then wrap
    assert counts_from_angle(2 * math.pi * 256, cpr) == 0  # 256 rev * 65536 = 2^24


@given(a=st.integers(0, ENCODER_MODULUS - 1), d=st.integers(-(1 << 23), (1 << 23) - 1))
def test_count_delta_is_wrap_safe(a: int, d: int) -> None:
    b = (a + d) % ENCODER_MODULUS
    assert count_delta(b, a) == d
