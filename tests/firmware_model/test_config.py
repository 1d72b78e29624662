"""The build-time quantizer: values, normalised scales, and rejection messages."""

from __future__ import annotations

import dataclasses
import math

import pytest

from firmware_model.config import PAPER_PARAMS as PAPER
from firmware_model.config import make_scale, quantize_config
from firmware_model.errors import FixedConfigError


def test_paper_values_quantise_exactly_where_representable() -> None:
    c = quantize_config(PAPER)
    assert c.inner_per_outer == 10
    assert c.k1_q21 == 3 << 20 and c.k2_q21 == 5 << 21 and c.h1_q21 == 25 << 21
    assert c.beta1_q16 == 300 << 16
    assert c.beta2t_q21 == 1 << 21  # beta2 T = 1000 / 1000
    assert c.supply_q21 == 24 << 21
    assert c.alpha_bam == round(2**32 / 12)
    assert c.t_q31 == round(2**31 / 1000)


@pytest.mark.parametrize("value", [1e-6, 0.3, 1.0, 12345.678, 2.0**40])
def test_scale_keeps_31_significant_bits(value: float) -> None:
    s = make_scale("x", value, max_lsh=31)
    assert 1 << 30 <= s.mant < 1 << 31
    assert s.lsh == 0 or s.rsh == 0
    approx = s.mant * 2.0 ** (s.lsh - s.rsh)
    assert abs(approx / value - 1.0) <= 2.0**-31


def test_geometry_scales_are_accurate() -> None:
    c = quantize_config(PAPER)
    kds = c.kds.mant * 2.0 ** (c.kds.lsh - c.kds.rsh) / 2**32
    assert abs(kds / (0.12 * math.pi / 65536) - 1.0) < 1e-9


@pytest.mark.parametrize(
    ("field", "value", "path"),
    [
        ("k1_per_s", 2000.0, "gains.kinematic.k1_per_s"),
        ("beta1_per_s", 40000.0, "gains.eso.beta1_per_s"),
        ("beta2_per_s2", 5e6, "gains.eso.beta2_per_s2"),
        ("supply_v", 600.0, "drive.supply_v"),
        ("integral_limit", 20.0, "gains.smc.integral_limit"),
        ("d_m", 1.5, "load.d_m"),
        ("eso_sigma", 0.5, "gains.eso.sigma"),
        ("smc_delta", 1e-5, "gains.smc.delta"),
        ("h1", float("nan"), "gains.smc.h1"),
        ("inner_hz", 1, "rates.inner_hz"),
        ("outer_hz", 300, "rates.outer_hz"),
        ("smc_boundary", 11.0, "gains.smc.boundary_layer"),
        ("smc_boundary", 5e-5, "gains.smc.boundary_layer"),  # h3 / phi = 2000 leaves Q10.21
    ],
)
def test_rejects_values_outside_their_format(field: str, value: float, path: str) -> None:
    bad = dataclasses.replace(PAPER, **{field: value})
    with pytest.raises(FixedConfigError) as ei:
        quantize_config(bad)
    err = ei.value
    assert isinstance(err, ValueError)
    assert err.field == path
    assert path in str(err) and repr(value) in str(err) and "allowed" in str(err)


def test_error_message_names_the_range() -> None:
    with pytest.raises(FixedConfigError, match=r"\[0, 1023\.99999952\] \(Q10\.21"):
        quantize_config(dataclasses.replace(PAPER, k2_per_m2=5000.0))


@pytest.mark.parametrize(
    ("field", "value", "path"),
    [
        ("k1_per_s", 1e-12, "gains.kinematic.k1_per_s"),  # rounds to 0 in Q10.21
        ("h3", 1e-7, "gains.smc.h3"),
        ("d_m", 1e-11, "load.d_m"),
    ],
)
def test_rejects_values_too_small_for_their_format(field: str, value: float, path: str) -> None:
    """A non-zero parameter that its format would round to (nearly) zero is an error, not a silent 0."""
    with pytest.raises(FixedConfigError) as ei:
        quantize_config(dataclasses.replace(PAPER, **{field: value}))
    assert ei.value.field == path and "holds it to 1 %" in str(ei.value)


def test_zero_stays_representable() -> None:
    c = quantize_config(dataclasses.replace(PAPER, d_m=0.0, h3=0.0))
    assert c.d_q30 == 0 and c.h3_q20 == 0


def test_boundary_layer_words() -> None:
    """phi = 0 is the paper's sgn (both words 0); phi > 0 gives phi in Q7.24 and h3 / phi in
    Q10.21 from the quantised phi."""
    c = quantize_config(PAPER)
    assert (c.bl_q24, c.h3bl_q21) == (0, 0)
    c = quantize_config(dataclasses.replace(PAPER, smc_boundary=0.01))
    assert c.bl_q24 == round(0.01 * 2**24)
    assert c.h3bl_q21 == round(0.1 / (c.bl_q24 / 2**24) * 2**21)
