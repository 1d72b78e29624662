"""fal: odd, continuous at +/- delta, equal to the paper's formula."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.fal import fal, sgn

PARAMS = [(0.25, 0.01), (0.25, 0.05), (0.5, 0.2), (0.75, 1.0)]


@given(e=st.floats(-1e3, 1e3), p=st.sampled_from(PARAMS))
def test_fal_is_odd(e: float, p: tuple[float, float]) -> None:
    sigma, delta = p
    assert fal(-e, sigma, delta) == -fal(e, sigma, delta)


@pytest.mark.parametrize(("sigma", "delta"), PARAMS)
def test_fal_continuous_at_delta(sigma: float, delta: float) -> None:
    for edge in (delta, -delta):
        inside = fal(edge, sigma, delta)
        outside = fal(math.nextafter(edge, math.copysign(math.inf, edge)), sigma, delta)
        assert inside == pytest.approx(math.copysign(delta**sigma, edge), rel=1e-12)
        assert abs(outside - inside) < 1e-12


@given(e=st.floats(-100.0, 100.0), p=st.sampled_from(PARAMS))
def test_fal_matches_formula(e: float, p: tuple[float, float]) -> None:
    sigma, delta = p
    expected = e / delta ** (1 - sigma) if abs(e) <= delta else abs(e) ** sigma * sgn(e)
    assert fal(e, sigma, delta) == pytest.approx(expected, rel=1e-14, abs=1e-300)


def test_sgn_of_zero_is_zero() -> None:
    assert (sgn(0.0), sgn(-0.0), sgn(3.0), sgn(-1e-300)) == (0.0, 0.0, 1.0, -1.0)
