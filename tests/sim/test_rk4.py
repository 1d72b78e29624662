"""sim.rk4.rotate: the RK4 stage headings' (cos, sin) by rotation, against libm."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.rk4 import ROT_MAX_RAD, rotate


def _ulps(a: float, b: float) -> float:
    return abs(a - b) / math.ulp(max(abs(b), 1e-300))


def test_rotation_agrees_with_libm_within_a_few_ulps() -> None:
    rng = np.random.default_rng(1)
    worst = 0.0
    for th, a in zip(rng.uniform(-40.0, 40.0, 20_000), rng.uniform(-ROT_MAX_RAD, ROT_MAX_RAD, 20_000), strict=True):
        th, a = float(th), float(a)
        c, s = rotate(math.cos(th), math.sin(th), a, th + a)
        # the rotation turns by a exactly; libm gets th + a rounded: take that rounding
        # (TwoSum, exact) out of libm's figure to first order, then allow a few ulps
        t = th + a
        bb = t - th
        err = (th - (t - bb)) + (a - bb)
        assert abs(c - (math.cos(t) - math.sin(t) * err)) < 3e-16
        assert abs(s - (math.sin(t) + math.cos(t) * err)) < 3e-16
        worst = max(worst, abs(c * c + s * s - 1.0))
    assert worst < 1e-15  # still a unit vector to rounding


def test_tiny_and_zero_angles() -> None:
    c0, s0 = math.cos(1.2), math.sin(1.2)
    assert rotate(c0, s0, 0.0, 1.2) == (c0, s0)  # no rotation, the same bits
    c, s = rotate(c0, s0, 1e-12, 1.2 + 1e-12)
    assert _ulps(c, math.cos(1.2 + 1e-12)) <= 2 and _ulps(s, math.sin(1.2 + 1e-12)) <= 2


@pytest.mark.parametrize("a", [ROT_MAX_RAD * 1.0001, -0.5, 3.0, math.nan])
def test_large_or_nan_angles_go_to_libm(a: float) -> None:
    th = 0.7
    c, s = rotate(math.cos(th), math.sin(th), a, th + a)
    if math.isfinite(a):
        assert (c, s) == (math.cos(th + a), math.sin(th + a))
    else:
        assert math.isnan(c) and math.isnan(s)  # a diverged lane stays visibly diverged


def test_infinite_angle_behaves_as_libm() -> None:
    with pytest.raises(ValueError, match="math domain error"):  # as math.cos(inf) itself
        rotate(1.0, 0.0, math.inf, math.inf)
