"""The paper's parameters as firmware FloatParams (shared by the firmware_model tests)."""

from __future__ import annotations

import math

from firmware_model.config import FloatParams

PAPER = FloatParams(
    r_m=0.12, b_m=0.166, encoder_cpr=65536, supply_v=24.0, inner_hz=1000, outer_hz=100,
    d_m=0.05, alpha_rad=math.radians(30.0), k1_per_s=1.5, k2_per_m2=5.0, k3_per_m=5.0,
    beta1_per_s=300.0, beta2_per_s2=1000.0, eso_sigma=0.25, eso_delta=0.01, h1=25.0,
    h2_per_s=25.0, h3=0.1, smc_sigma=0.25, smc_delta=0.05, integral_limit=0.5,
    b0_v=0.64 / (0.12 * 4.6), b0_w=0.64 * 0.166 / (0.12 * (2 * 0.5 * 0.166**2 + 0.08)),
)
