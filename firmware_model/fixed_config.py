"""The integer configuration's types (C: `fm_scale_t`, `fm_config_t`), apart from the
quantizer that fills them (firmware_model.config, build time) so that the runtime's check
(firmware_model.config_check) and the quantizer both use them without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True, slots=True)
class Scale:
    """value ~= mant 2^(lsh - rsh), mant in [2^30, 2^31) (C: fm_scale_t)."""

    mant: int
    lsh: int
    rsh: int


@dataclass(frozen=True, kw_only=True, slots=True)
class FixedConfig:
    """The integer configuration (C: `const fm_config_t`). Suffixes give the Q format."""

    inner_per_outer: int  # N = inner_hz / outer_hz
    outer_hz: int
    kv: Scale  # (dc_r + dc_l) -> v, Q7.24
    kw: Scale  # (dc_r - dc_l) -> w, Q7.24
    kds: Scale  # (dc_r + dc_l) -> ds, Q-1.32 m
    kdth: Scale  # (dc_r - dc_l) -> dth, 2^-48 turn
    d_q30: int
    alpha_bam: int  # uint32 binary angle
    k1_q21: int
    k2_q21: int
    k3_q21: int
    t_q31: int
    beta1_q16: int
    beta2t_q21: int  # beta2 * T [1/s]
    b0v_q24: int
    b0w_q24: int
    eso_delta_q24: int
    eso_dinv: Scale  # delta^(sigma-1) with the Q7.24 -> Q2.29 shift folded in
    h1_q21: int
    h2_q21: int
    h3_q20: int
    smc_delta_q24: int
    smc_dinv: Scale
    ilim_q27: int
    inv_b0v_q24: int
    inv_b0w_q24: int
    supply_q21: int
    # wheel-speed estimator (docs/ALGORITHM.md step 1): PLL on (true) or count difference
    est_pll: bool
    pll_a_q30: int  # a = kp T = 2 bw T (<= 1)
    pll_b_q30: int  # b = ki T^2 = (bw T)^2
    kv_est: Scale  # (om_r + om_l) Q15.16 counts/tick -> v, Q7.24
    kw_est: Scale  # (om_r - om_l) Q15.16 counts/tick -> w, Q7.24
    # switching term (docs/ALGORITHM.md step 5): bl_q24 = 0 is h3 sgn(s); otherwise
    # (h3 / phi) clamp(s, -phi, phi) with phi = bl_q24 Q7.24 and h3 / phi = h3bl_q21 Q10.21
    bl_q24: int
    h3bl_q21: int
