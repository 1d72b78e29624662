"""Build-time quantizer: float parameters -> the integer configuration of the firmware.

Floats are allowed here (this runs on the host when the firmware image is built, like a
generated `fm_config.h`); nothing in here runs per tick. Standard library only: the
caller passes plain floats (firmware.fixed_controller fills them from a sim scenario, b0 from
sim.params.nominal_b0), so firmware_model never imports sim or numpy.

Every gain and constant has a fixed Q format (firmware_model.qformats); a value that does
not fit is rejected with FixedConfigError naming the scenario field, its value and the
range its format can hold. Geometry scales whose magnitude depends on the wheel, the
encoder and the rate (counts -> m/s, m, turns) and delta^(sigma - 1) are stored as
normalised mantissas with a shift (`Scale`), so they keep 31 significant bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_model import qformats as qf
from firmware_model.config_check import CONFIG_CHECK_FIELDS, check_config, describe_config_error
from firmware_model.errors import FixedConfigError
from firmware_model.fixed_config import FixedConfig, Scale

_INT32_MAX = (1 << 31) - 1


@dataclass(frozen=True, kw_only=True)
class FloatParams:
    """Everything the controller needs, in SI floats (field names: the scenario's paths)."""

    r_m: float  # robot.r_m
    b_m: float  # robot.b_m (half track)
    encoder_cpr: int  # drive.encoder_cpr
    supply_v: float  # drive.supply_v
    inner_hz: int  # rates.inner_hz
    outer_hz: int  # rates.outer_hz
    d_m: float  # load.d_m
    alpha_rad: float  # load.alpha_rad
    k1_per_s: float
    k2_per_m2: float
    k3_per_m: float
    beta1_per_s: float
    beta2_per_s2: float
    eso_sigma: float
    eso_delta: float
    h1: float
    h2_per_s: float
    h3: float
    smc_sigma: float
    smc_delta: float
    integral_limit: float
    b0_v: float  # nominal b01 [(m/s^2)/V] (sim.params.nominal_b0)
    b0_w: float  # nominal b02 [(rad/s^2)/V]
    estimator: str = "pll"  # estimator.kind: "pll" or "count-difference"
    pll_bandwidth_radps: float = 300.0  # estimator.bandwidth_radps
    smc_boundary: float = 0.0  # gains.smc.boundary_layer (0: the paper's h3 sgn(s))



# The paper's Section 4 / Table 1 values with the project's choices (docs/ALGORITHM.md), for
# the step benchmark and the firmware tests, which run without sim (stdlib only).
PAPER_PARAMS = FloatParams(
    r_m=0.12, b_m=0.166, encoder_cpr=65536, supply_v=24.0, inner_hz=1000, outer_hz=100,
    d_m=0.05, alpha_rad=math.radians(30.0), k1_per_s=1.5, k2_per_m2=5.0, k3_per_m=5.0,
    beta1_per_s=300.0, beta2_per_s2=1000.0, eso_sigma=0.25, eso_delta=0.01, h1=25.0,
    h2_per_s=25.0, h3=0.1, smc_sigma=0.25, smc_delta=0.05, integral_limit=0.5,
    b0_v=0.64 / (0.12 * 4.6), b0_w=0.64 * 0.166 / (0.12 * (2 * 0.5 * 0.166**2 + 0.08)),
)

# Scenario field path of each FloatParams field, for error messages.
FIELD_PATH: dict[str, str] = {
    "r_m": "robot.r_m",
    "b_m": "robot.b_m",
    "encoder_cpr": "drive.encoder_cpr",
    "supply_v": "drive.supply_v",
    "inner_hz": "rates.inner_hz",
    "outer_hz": "rates.outer_hz",
    "d_m": "load.d_m",
    "alpha_rad": "load.alpha_rad",
    "k1_per_s": "gains.kinematic.k1_per_s",
    "k2_per_m2": "gains.kinematic.k2_per_m2",
    "k3_per_m": "gains.kinematic.k3_per_m",
    "beta1_per_s": "gains.eso.beta1_per_s",
    "beta2_per_s2": "gains.eso.beta2_per_s2",
    "eso_sigma": "gains.eso.sigma",
    "eso_delta": "gains.eso.delta",
    "h1": "gains.smc.h1",
    "h2_per_s": "gains.smc.h2_per_s",
    "h3": "gains.smc.h3",
    "smc_sigma": "gains.smc.sigma",
    "smc_delta": "gains.smc.delta",
    "integral_limit": "gains.smc.integral_limit",
    "b0_v": "nominal_b0[0] (from robot.*)",
    "b0_w": "nominal_b0[1] (from robot.*)",
    "estimator": "estimator.kind",
    "pll_bandwidth_radps": "estimator.bandwidth_radps",
    "smc_boundary": "gains.smc.boundary_layer",
}

ESTIMATOR_KINDS: tuple[str, ...] = ("pll", "count-difference")


def _reject(name: str, value: object, allowed: str) -> FixedConfigError:
    return FixedConfigError(FIELD_PATH.get(name, name), value, allowed)


def q_from_float(
    name: str, value: float, frac: int, *, lo: float, hi: float, what: str = "", source: float | None = None
) -> int:
    """round(value 2^frac) (half up), rejecting values outside [lo, hi] or the int32 word.

    `value` may be derived from the field `name` (e.g. beta2 T); then `source` is the
    field's own value, reported in the error, and `what` names the derived quantity."""
    fmt_hi = _INT32_MAX / (1 << frac)
    allowed_hi = min(hi, fmt_hi)
    label = f"{what} = {value:.6g}" if what else name
    if not math.isfinite(value) or value < lo or value > allowed_hi:
        shown = value if source is None else source
        raise _reject(
            name, shown, f"{label} in [{lo:g}, {allowed_hi:.12g}] (Q{31 - frac}.{frac} and the model's support)"
        )
    q = math.floor(value * (1 << frac) + 0.5)
    q = min(q, _INT32_MAX)
    # A non-zero value that its format cannot hold to 1 % (e.g. a gain below a few LSB,
    # which would round to 0) would silently change the controller: reject it too.
    if value != 0.0 and abs(math.ldexp(q, -frac) - value) > 0.01 * abs(value):
        shown = value if source is None else source
        smallest = math.ldexp(50.0, -frac)
        raise _reject(
            name, shown, f"{label} = 0 or |{label}| >= {smallest:.3g} (Q{31 - frac}.{frac} holds it to 1 %)"
        )
    return q


def make_scale(name: str, value: float, *, max_lsh: int = 7, what: str = "", source: object = None) -> Scale:
    """Normalise value > 0 into mant 2^(lsh - rsh) with mant in [2^30, 2^31)."""
    label = f"{what} = {value:.6g}" if what else name
    shown = value if source is None else source
    if not math.isfinite(value) or value <= 0.0:
        raise _reject(name, shown, f"{label} > 0")
    e = 30 - math.frexp(value)[1] + 1  # value 2^e in [2^30, 2^31)
    mant = math.floor(math.ldexp(value, e) + 0.5)
    if mant >= 1 << 31:  # rounding carried out of the range
        e -= 1
        mant = math.floor(math.ldexp(value, e) + 0.5)
    if e > 62 or -e > max_lsh:
        raise _reject(name, shown, f"{label} between 2^-31 and 2^{max_lsh + 31} in its scaled units")
    return Scale(mant=mant, lsh=max(0, -e), rsh=max(0, e))


def quantize_config(p: FloatParams) -> FixedConfig:
    """Quantise the float parameters; raises FixedConfigError naming the offending field."""
    for name in ("eso_sigma", "smc_sigma"):
        if getattr(p, name) != 0.25:
            raise _reject(name, getattr(p, name), "0.25 (the fixed-point fal implements sigma = 0.25 only)")
    if p.inner_hz < 2:
        raise _reject("inner_hz", p.inner_hz, "an integer >= 2 (T = 1/inner_hz is Q0.31)")
    if p.outer_hz < 1 or p.inner_hz % p.outer_hz:
        raise _reject("outer_hz", p.outer_hz, f"a positive divisor of inner_hz = {p.inner_hz}")
    if p.r_m <= 0 or p.b_m <= 0 or p.encoder_cpr < 1:
        bad = "r_m" if p.r_m <= 0 else "b_m" if p.b_m <= 0 else "encoder_cpr"
        raise _reject(bad, getattr(p, bad), "> 0")
    t = 1.0 / p.inner_hz
    rad_per_count = 2.0 * math.pi / p.encoder_cpr
    # velocity from counts per tick: v = r rad_per_count inner_hz (dc_r + dc_l) / 2
    kv = p.r_m * rad_per_count * p.inner_hz / 2.0
    kw = p.r_m * rad_per_count * p.inner_hz / (2.0 * p.b_m)
    kds = p.r_m * rad_per_count / 2.0
    kdth_turn = p.r_m / (2.0 * p.b_m * p.encoder_cpr)
    for name, v in (("b0_v", p.b0_v), ("b0_w", p.b0_w)):
        if not math.isfinite(v) or v <= 0:
            raise _reject(name, v, "> 0")
        # 1/b0 is the tighter bound on b0 (Q7.24): report it before b0's own resolution.
        q_from_float(name, 1.0 / v, qf.FRAC_B0, lo=0.0, hi=1e9, what=f"1/{name}", source=v)
    # delta^(sigma-1) from the *quantised* delta, so both fal branches meet exactly at the
    # threshold the integer code compares against (continuity to the LSB); the threshold
    # itself moves by <= 2^-25 from the float's delta.
    eso_delta_q24 = q_from_float("eso_delta", p.eso_delta, qf.FRAC_VEL, lo=1e-4, hi=10.0)
    smc_delta_q24 = q_from_float("smc_delta", p.smc_delta, qf.FRAC_VEL, lo=1e-4, hi=10.0)
    eso_dinv = math.ldexp(eso_delta_q24, -qf.FRAC_VEL) ** (p.eso_sigma - 1.0)
    smc_dinv = math.ldexp(smc_delta_q24, -qf.FRAC_VEL) ** (p.smc_sigma - 1.0)
    if not math.isfinite(p.alpha_rad):  # % 1.0 of inf is NaN: would fail in floor() unnamed
        raise _reject("alpha_rad", p.alpha_rad, "a finite angle [rad]")
    alpha_turn = (p.alpha_rad / (2.0 * math.pi)) % 1.0
    if p.estimator not in ESTIMATOR_KINDS:
        raise _reject("estimator", p.estimator, f"one of {', '.join(ESTIMATOR_KINDS)}")
    est_pll = p.estimator == "pll"
    bw = p.pll_bandwidth_radps
    bw_hi = p.inner_hz / 2.0
    if est_pll and not (math.isfinite(bw) and 0.0 < bw <= bw_hi):
        raise _reject(
            "pll_bandwidth_radps", bw,
            f"a number in (0, {bw_hi:g}] rad/s at rates.inner_hz = {p.inner_hz} (forward-Euler limit kp T = 2 bw T <= 1)",
        )
    # a = kp T, b = ki T^2 with kp = 2 bw, ki = kp^2 / 4, as sim.velocity computes them
    pll_a = 2.0 * bw * t if est_pll else 0.0
    pll_b = (2.0 * bw) * (2.0 * bw) / 4.0 * t * t if est_pll else 0.0
    # h3 on its own first, so an unfit h3 is named as h3 and not through h3 / phi
    h3_q20 = q_from_float("h3", p.h3, qf.FRAC_ACC, lo=0.0, hi=1e9)
    # h3 / phi from the *quantised* phi, so the clamp's edge meets h3 exactly (to the LSB)
    bl_q24 = q_from_float("smc_boundary", p.smc_boundary, qf.FRAC_VEL, lo=0.0, hi=10.0)
    h3bl = p.h3 / math.ldexp(bl_q24, -qf.FRAC_VEL) if bl_q24 > 0 else 0.0
    h3bl_q21 = q_from_float(
        "smc_boundary", h3bl, qf.FRAC_GAIN, lo=0.0, hi=1e9, what="h3 / boundary_layer", source=p.smc_boundary
    )
    if p.inner_hz // p.outer_hz > 65535:
        raise _reject("outer_hz", p.outer_hz, f"at least inner_hz / 65535 = {p.inner_hz / 65535:.6g} (fm_config_t.inner_per_outer <= 65535)")
    out = FixedConfig(
        inner_per_outer=p.inner_hz // p.outer_hz,
        outer_hz=p.outer_hz,
        kv=make_scale("r_m", kv * (1 << qf.FRAC_VEL), what="v per count (r 2pi/CPR inner_hz/2)", source=p.r_m),
        kw=make_scale("b_m", kw * (1 << qf.FRAC_VEL), what="w per count (r 2pi/CPR inner_hz/(2b))", source=p.b_m),
        kds=make_scale("r_m", kds * (1 << qf.FRAC_POS_ACC), what="ds per count (r pi/CPR)", source=p.r_m),
        kdth=make_scale("b_m", kdth_turn * (1 << qf.FRAC_TURN_ACC), what="dtheta per count (r/(2b CPR))", source=p.b_m),
        d_q30=q_from_float("d_m", p.d_m, qf.FRAC_D, lo=0.0, hi=1.0),
        alpha_bam=math.floor(alpha_turn * (1 << 32) + 0.5) & 0xFFFFFFFF,
        k1_q21=q_from_float("k1_per_s", p.k1_per_s, qf.FRAC_GAIN, lo=0.0, hi=1e9),
        k2_q21=q_from_float("k2_per_m2", p.k2_per_m2, qf.FRAC_GAIN, lo=0.0, hi=1e9),
        k3_q21=q_from_float("k3_per_m", p.k3_per_m, qf.FRAC_GAIN, lo=0.0, hi=1e9),
        t_q31=q_from_float("inner_hz", t, qf.FRAC_T, lo=0.0, hi=1.0, what="T = 1/inner_hz", source=p.inner_hz),
        beta1_q16=q_from_float("beta1_per_s", p.beta1_per_s, qf.FRAC_BETA1, lo=0.0, hi=1e9),
        beta2t_q21=q_from_float(
            "beta2_per_s2", p.beta2_per_s2 * t, qf.FRAC_GAIN, lo=0.0, hi=1e9, what="beta2 T = beta2/inner_hz",
            source=p.beta2_per_s2,
        ),
        b0v_q24=q_from_float("b0_v", p.b0_v, qf.FRAC_B0, lo=0.0, hi=1e9),
        b0w_q24=q_from_float("b0_w", p.b0_w, qf.FRAC_B0, lo=0.0, hi=1e9),
        eso_delta_q24=eso_delta_q24,
        eso_dinv=make_scale(
            "eso_delta", eso_dinv * (1 << (qf.FRAC_FAL - qf.FRAC_VEL)), max_lsh=0, what="delta^(sigma-1)",
            source=p.eso_delta,
        ),
        h1_q21=q_from_float("h1", p.h1, qf.FRAC_GAIN, lo=0.0, hi=1e9),
        h2_q21=q_from_float("h2_per_s", p.h2_per_s, qf.FRAC_GAIN, lo=0.0, hi=1e9),
        h3_q20=h3_q20,
        smc_delta_q24=smc_delta_q24,
        smc_dinv=make_scale(
            "smc_delta", smc_dinv * (1 << (qf.FRAC_FAL - qf.FRAC_VEL)), max_lsh=0, what="delta^(sigma-1)",
            source=p.smc_delta,
        ),
        ilim_q27=q_from_float("integral_limit", p.integral_limit, qf.FRAC_INT, lo=0.0, hi=1e9),
        inv_b0v_q24=q_from_float("b0_v", 1.0 / p.b0_v, qf.FRAC_B0, lo=0.0, hi=1e9, what="1/b0_v", source=p.b0_v),
        inv_b0w_q24=q_from_float("b0_w", 1.0 / p.b0_w, qf.FRAC_B0, lo=0.0, hi=1e9, what="1/b0_w", source=p.b0_w),
        supply_q21=q_from_float("supply_v", p.supply_v, qf.FRAC_VOLT, lo=0.0, hi=511.0),
        est_pll=est_pll,
        pll_a_q30=q_from_float(
            "pll_bandwidth_radps", pll_a, qf.FRAC_PLL_GAIN, lo=0.0, hi=1.0, what="a = 2 bw T", source=bw
        ),
        pll_b_q30=q_from_float(
            "pll_bandwidth_radps", pll_b, qf.FRAC_PLL_GAIN, lo=0.0, hi=1.0, what="b = (bw T)^2", source=bw
        ),
        kv_est=make_scale(
            "r_m", kv * (1 << qf.FRAC_VEL) / (1 << qf.FRAC_PLL), what="v per count/tick (r 2pi/CPR inner_hz/2)",
            source=p.r_m,
        ),
        kw_est=make_scale(
            "b_m", kw * (1 << qf.FRAC_VEL) / (1 << qf.FRAC_PLL), what="w per count/tick (r 2pi/CPR inner_hz/(2b))",
            source=p.b_m,
        ),
        bl_q24=bl_q24,
        h3bl_q21=h3bl_q21,
    )
    # the C refuses what fm_config_check refuses: say so here, at build time, by field
    code = check_config(out)
    if code:
        raise _reject(CONFIG_CHECK_FIELDS[code], getattr(out, CONFIG_CHECK_FIELDS[code]), describe_config_error(code))
    return out
