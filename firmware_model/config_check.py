"""fm_config_check's mirror: the integer configuration's ranges, checked at start-up.

Runtime code (C: fm_config_check in firmware/src/fm_controller.c, called by fm_init and
by a parameter commit): integer only, no floats, so the board and the model give the same
verdict for the same words. The quantizer (firmware_model.config) calls it on what it
builds, so a scenario the C would refuse is refused at build time, by field.
"""

from __future__ import annotations

from firmware_model.fixed_config import FixedConfig, Scale

# fm_config_check (C: fm_cfg_err_t): (code, fm_config_t field, the range it must be in),
# checked in this order; the first field outside its range is the verdict. The ranges are
# where the integer code is defined and what quantize_config can produce.
_SCALE = "a scale mant 2^(lsh - rsh): mant in [2^30, 2^31), lsh <= 7, rsh <= 62, not both non-zero"
_DINV = "a scale mant 2^-rsh: mant in [2^30, 2^31), lsh = 0, rsh in [1, 62]"
_VEL_HI = 10 << 24  # 10 in Q7.24
CONFIG_CHECKS: tuple[tuple[int, str, str], ...] = (
    (1, "inner_per_outer", "[1, 65535]"),
    (2, "outer_hz", ">= 1"),
    (3, "kv", _SCALE),
    (4, "kw", _SCALE),
    (5, "kds", _SCALE),
    (6, "kdth", _SCALE),
    (7, "d_q30", "[0, 2^30] (d in [0, 1] m)"),
    (8, "k1_q21", ">= 0"),
    (9, "k2_q21", ">= 0"),
    (10, "k3_q21", ">= 0"),
    (11, "t_q31", "round(2^31 / P) with P = inner_per_outer outer_hz = inner_hz in [2, 2^31] (T = 1/inner_hz, Q0.31)"),
    (12, "beta1_q16", ">= 0"),
    (13, "beta2t_q21", ">= 0"),
    (14, "b0v_q24", ">= 1"),
    (15, "b0w_q24", ">= 1"),
    (16, "eso_delta_q24", "[1, 10 2^24] (delta in (0, 10])"),
    (17, "eso_dinv", _DINV),
    (18, "h1_q21", ">= 0"),
    (19, "h2_q21", ">= 0"),
    (20, "h3_q20", ">= 0"),
    (21, "smc_delta_q24", "[1, 10 2^24] (delta in (0, 10])"),
    (22, "smc_dinv", _DINV),
    (23, "ilim_q27", ">= 0"),
    (24, "inv_b0v_q24", ">= 1, with b0v_q24 inv_b0v_q24 within 2^48 (1 +- 1/32)"),
    (25, "inv_b0w_q24", ">= 1, with b0w_q24 inv_b0w_q24 within 2^48 (1 +- 1/32)"),
    (26, "supply_q21", "[0, 511 2^21] (supply in [0, 511] V)"),
    (27, "pll_a_q30", "[0, 2^30], >= 1 with est_pll"),
    (28, "pll_b_q30", "[0, 2^30], >= 1 with est_pll"),
    (29, "kv_est", _SCALE),
    (30, "kw_est", _SCALE),
    (31, "bl_q24", "[0, 10 2^24] (boundary layer in [0, 10])"),
    (32, "h3bl_q21", ">= 0"),
)
CONFIG_CHECK_FIELDS: dict[int, str] = {code: name for code, name, _ in CONFIG_CHECKS}


def _scale_ok(k: Scale, max_lsh: int, need_rsh: bool) -> bool:
    if not (1 << 30 <= k.mant < 1 << 31) or (k.lsh and k.rsh) or not (0 <= k.lsh <= max_lsh) or not 0 <= k.rsh <= 62:
        return False
    return not need_rsh or k.rsh >= 1


def _inverse_ok(b0_q24: int, inv_q24: int) -> bool:
    one = 1 << 48
    return inv_q24 >= 1 and one - (one >> 5) <= b0_q24 * inv_q24 <= one + (one >> 5)


def check_config(c: FixedConfig) -> int:
    """fm_config_check of firmware/src/fm_controller.c: 0, or the CONFIG_CHECKS code of the
    first field outside its range (the C computes the same integer from the same words)."""
    p = c.inner_per_outer * c.outer_hz
    pll_lo = 1 if c.est_pll else 0
    ok = (
        1 <= c.inner_per_outer <= 65535,
        c.outer_hz >= 1,
        _scale_ok(c.kv, 7, False),
        _scale_ok(c.kw, 7, False),
        _scale_ok(c.kds, 7, False),
        _scale_ok(c.kdth, 7, False),
        0 <= c.d_q30 <= 1 << 30,
        c.k1_q21 >= 0,
        c.k2_q21 >= 0,
        c.k3_q21 >= 0,
        2 <= p <= 1 << 31 and 1 <= c.t_q31 <= 1 << 30 and c.t_q31 == ((1 << 32) + p) // (2 * p),
        c.beta1_q16 >= 0,
        c.beta2t_q21 >= 0,
        c.b0v_q24 >= 1,
        c.b0w_q24 >= 1,
        1 <= c.eso_delta_q24 <= _VEL_HI,
        _scale_ok(c.eso_dinv, 0, True),
        c.h1_q21 >= 0,
        c.h2_q21 >= 0,
        c.h3_q20 >= 0,
        1 <= c.smc_delta_q24 <= _VEL_HI,
        _scale_ok(c.smc_dinv, 0, True),
        c.ilim_q27 >= 0,
        _inverse_ok(c.b0v_q24, c.inv_b0v_q24),
        _inverse_ok(c.b0w_q24, c.inv_b0w_q24),
        0 <= c.supply_q21 <= 511 << 21,
        pll_lo <= c.pll_a_q30 <= 1 << 30,
        pll_lo <= c.pll_b_q30 <= 1 << 30,
        _scale_ok(c.kv_est, 7, False),
        _scale_ok(c.kw_est, 7, False),
        0 <= c.bl_q24 <= _VEL_HI,
        c.h3bl_q21 >= 0,
    )
    for (code, _, _), good in zip(CONFIG_CHECKS, ok, strict=True):
        if not good:
            return code
    return 0


def describe_config_error(code: int) -> str:
    """The field and its range behind a fm_config_check code (for error messages)."""
    for c, name, allowed in CONFIG_CHECKS:
        if c == code:
            return f"fm_config_t.{name}: {allowed}"
    return f"unknown fm_config_check code {code}"
