"""The controller's per-tick sequence (docs/ALGORITHM.md), integer-only: the C twin.

One `FmController` holds every state word in `__slots__` (C: `fm_state_t`), created once;
`reset()` starts it from a pose and the current counts; `step()` runs one inner tick and
returns a `Status`, never raises and builds no containers. Outputs and every intermediate
stay in slots so that telemetry and range instrumentation read them after the step.
Formats are in the docstrings (Qm.f, see firmware_model.qformats and docs/FIXED_POINT.md).
Rounding everywhere: half up (q_rshift_rnd / q_mul_rnd). Saturation: q32_sat, counted.
"""

from __future__ import annotations

from enum import IntEnum

from firmware_model.config import FixedConfig
from firmware_model.config_check import check_config
from firmware_model.qfal import q29_fal_q24
from firmware_model.qformats import HALF24, MASK24, MASK32, MASK48, MOD24
from firmware_model.qmath import (
    Diag,
    q32_clamp,
    q32_sat,
    q32_sat_neg,
    q_mul_rnd,
    q_rshift_rnd,
    q_scale_apply,
    q_sgn,
    s32_from_u32,
)
from firmware_model.qtrig import q30_cos, q30_sin
from firmware_model.signals import (
    N_SIGNALS,
    SIG_DS,
    SIG_DX_REF,
    SIG_DY_REF,
    SIG_E1,
    SIG_E_X,
    SIG_E_Y,
    SIG_EPS,
    SIG_ESO_ACC,
    SIG_EX_T,
    SIG_EY_T,
    SIG_K2_VR,
    SIG_K3_VR,
    SIG_OM_DIFF,
    SIG_OM_SUM,
    SIG_PLL_OM,
    SIG_PLL_Q,
    SIG_S,
    SIG_SMC_ACC,
    SIG_TURNS,
    SIG_V,
    SIG_V_P,
    SIG_VDOT_V,
    SIG_VDOT_W,
    SIG_W,
    SIG_W_P,
    SIG_X1HAT,
    SIG_X2HAT,
    SIG_X_COM,
    SIG_Y_COM,
)

ONE_Q30 = 1 << 30


class Status(IntEnum):
    """Result of one step (C: `fm_status_t`), most severe condition of the tick."""

    OK = 0
    SUPPLY_LIMIT = 1  # a wheel voltage was clamped to +/- supply (designed behaviour)
    OVERFLOW = 2  # some signal left its Q format and was saturated (see Diag.counts)
    BAD_INPUT = 3  # an encoder count was not a uint24; it was masked to 24 bits
    BAD_CONFIG = 4  # the configuration failed check_config (fm_config_check): 0 V out, no law run


# Module-level aliases (C: the enum constants): the step returns these without an
# attribute lookup on the enum class, which CPython may cache lazily (an allocation).
_OK = Status.OK
_SUPPLY_LIMIT = Status.SUPPLY_LIMIT
_OVERFLOW = Status.OVERFLOW
_BAD_INPUT = Status.BAD_INPUT
_BAD_CONFIG = Status.BAD_CONFIG


class EsoChannel:
    """ESO state of one channel (C: `fm_eso_t`). x1hat Q7.24, x2hat Q11.20; e1, acc, fal
    are the last tick's intermediates (Q7.24, Q11.20, Q2.29)."""

    __slots__ = ("acc", "e1", "fal", "x1hat", "x2hat")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """x1hat = x2hat = 0 (docs/ALGORITHM.md, Reset). C: `void fm_eso_reset(fm_eso_t *)`."""
        self.x1hat = 0
        self.x2hat = 0
        self.e1 = 0
        self.acc = 0
        self.fal = 0


class SmcChannel:
    """Sliding-mode state of one channel (C: `fm_smc_t`): integ Q4.27 (integral of fal);
    intermediates eps Q7.24, fal Q2.29, s Q7.24, acc Q11.20, u int64 Q.21 [V] (unclamped)."""

    __slots__ = ("acc", "eps", "fal", "integ", "s", "u")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """I = 0. C: `void fm_smc_reset(fm_smc_t *)`."""
        self.integ = 0
        self.eps = 0
        self.fal = 0
        self.s = 0
        self.acc = 0
        self.u = 0


class PllChannel:
    """One wheel's speed estimator state (C: `fm_pll_t`): q Q15.16 [counts], the angle
    estimate minus the centre of the latest count; om Q15.16 [counts/tick], the speed;
    ticks uint8 (0, 1, then 2: seeding)."""

    __slots__ = ("om", "q", "ticks")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """At the centre of the current count, at rest, not seeded. C: `void fm_pll_reset(fm_pll_t *)`."""
        self.q = 0
        self.om = 0
        self.ticks = 0


def pll_update(ch: PllChannel, cfg: FixedConfig, d: Diag, chan: int, dc: int) -> None:
    """PLL on the unwrapped wheel angle, one wheel, forward Euler (docs/ALGORITHM.md step 1).

    C: `static void fm_pll_update(fm_pll_t *ch, const fm_config_t *cfg, fm_diag_t *d,
    uint8_t chan, int32_t dc)`. dc: the wrap-safe count difference of this tick (int24 range); chan 0 (r)
    or 1 (l) offsets the signal ids. Tick 0: nothing (om = 0). Tick 1: q := 0, om := dc
    (seed). Later: q := q - dc + om (predict, re-reference to the new count, dc Q.16 =
    (int64_t)dc * 65536 in C); e := -q; q += a e; om += b e, with a = kp T, b = ki T^2 in
    Q1.30 (products rounded half up to Q.16). q and om saturated to int32 (counted);
    e = -q never negates INT32_MIN.
    """
    if ch.ticks < 2:
        if ch.ticks == 1:
            ch.q = 0
            ch.om = q32_sat(d, SIG_PLL_OM + chan, dc << 16)
        ch.ticks += 1
        return
    q = q32_sat(d, SIG_PLL_Q + chan, ch.q - (dc << 16) + ch.om)
    e = q32_sat_neg(q)
    ch.q = q32_sat(d, SIG_PLL_Q + chan, q + q_mul_rnd(cfg.pll_a_q30, e, 30))
    ch.om = q32_sat(d, SIG_PLL_OM + chan, ch.om + q_mul_rnd(cfg.pll_b_q30, e, 30))


def eso_update(ch: EsoChannel, cfg: FixedConfig, d: Diag, chan: int, x1: int, u_prev: int, b0: int) -> None:
    """ESO (8)-(9), forward Euler, one channel, from old values.

    C: `static void fm_eso_update(fm_eso_t *ch, const fm_config_t *cfg, fm_diag_t *d,
    uint8_t chan, int32_t x1, int32_t u_prev, int32_t b0)`. x1 Q7.24 measured velocity, u_prev Q10.21
    (u_r + u_l or u_r - u_l applied last tick), b0 Q7.24; chan 0 (v) or 1 (w) offsets the
    signal ids. e1 = x1hat - x1; x1hat += T (x2hat - beta1 e1 + b0 u_prev);
    x2hat += -(beta2 T) fal(e1). Products rounded half up; e1, the sum, x1hat, x2hat
    saturated to int32 (counted). C: `x1hat - x1` and the sum are int64 expressions
    before q32_sat (int32 - int32 can overflow).
    """
    e1 = q32_sat(d, SIG_E1 + chan, ch.x1hat - x1)
    acc = ch.x2hat - q_mul_rnd(cfg.beta1_q16, e1, 20) + q_mul_rnd(b0, u_prev, 25)  # Q.20
    acc = q32_sat(d, SIG_ESO_ACC + chan, acc)
    f = q29_fal_q24(e1, cfg.eso_delta_q24, cfg.eso_dinv.mant, cfg.eso_dinv.rsh)
    ch.x1hat = q32_sat(d, SIG_X1HAT + chan, ch.x1hat + q_mul_rnd(cfg.t_q31, acc, 27))
    ch.x2hat = q32_sat(d, SIG_X2HAT + chan, ch.x2hat - q_mul_rnd(cfg.beta2t_q21, f, 30))
    ch.e1 = e1
    ch.acc = acc
    ch.fal = f


def smc_update(
    ch: SmcChannel,
    cfg: FixedConfig,
    d: Diag,
    chan: int,
    xp: int,
    x1: int,
    vdot: int,
    x2hat: int,
    saturated_prev: bool,
    inv_b0: int,
) -> None:
    """Integral sliding-mode law (17), one channel; result in ch.u (int64 Q.21 volts).

    C: `static void fm_smc_update(fm_smc_t *ch, const fm_config_t *cfg, fm_diag_t *d,
    uint8_t chan, int32_t xp, int32_t x1, int32_t vdot, int32_t x2hat, bool saturated_prev,
    int32_t inv_b0)`.
    xp, x1 Q7.24; vdot, x2hat Q11.20; inv_b0 Q7.24 [V/(unit/s^2)].
    eps = xp - x1; unless saturated_prev: I += T fal(eps); I clamped to +/- integral_limit
    (anti-windup, q32_clamp); s = eps + h1 I;
    u = (vdot - x2hat + h1 fal(eps) + h2 s + sw) / b0, the division being a product
    with the precomputed 1/b0; sw = h3 sgn(s), or with a boundary layer (bl_q24 > 0)
    (h3 / phi) clamp(s, -phi, phi). Rounding half up; eps, s and the sum saturated (counted);
    u is left in int64 (clamped only as a wheel voltage). C: the integral's sum is an int64
    local before its clamp, `xp - x1` and the sum are int64 expressions.
    """
    eps = q32_sat(d, SIG_EPS + chan, xp - x1)
    f = q29_fal_q24(eps, cfg.smc_delta_q24, cfg.smc_dinv.mant, cfg.smc_dinv.rsh)
    integ = ch.integ
    if not saturated_prev:
        integ += q_mul_rnd(cfg.t_q31, f, 33)  # Q.31 * Q.29 -> Q.27
    integ = q32_clamp(integ, cfg.ilim_q27)
    s = q32_sat(d, SIG_S + chan, eps + q_mul_rnd(cfg.h1_q21, integ, 24))
    if cfg.bl_q24 > 0:  # boundary layer: (h3 / phi) clamp(s, -phi, phi), Q.21 * Q.24 -> Q.20
        sw = q_mul_rnd(cfg.h3bl_q21, q32_clamp(s, cfg.bl_q24), 25)
    else:
        sw = cfg.h3_q20 * q_sgn(s)
    acc = vdot - x2hat + q_mul_rnd(cfg.h1_q21, f, 30) + q_mul_rnd(cfg.h2_q21, s, 25) + sw
    acc = q32_sat(d, SIG_SMC_ACC + chan, acc)
    ch.u = q_mul_rnd(inv_b0, acc, 23)  # Q.24 * Q.20 -> Q.21
    ch.integ = integ
    ch.eps = eps
    ch.fal = f
    ch.s = s
    ch.acc = acc


class FmController:
    """The whole firmware state (C: `fm_state_t`) plus its config and diagnostics.

    Units/formats of the slots: counts int32; pll_r, pll_l the wheel-speed estimators,
    om_sum, om_diff their sum and difference Q15.16 [counts/tick]; v_meas, w_meas, v_p, w_p, v_r, w_r Q7.24;
    x_o, y_o int64 Q31.32 [m] (axle midpoint); th_frac signed int64 in [0, 2^48) turn fraction,
    turns int32 (heading = turns + th_frac 2^-48 turns); x_com, y_com, x_r, y_r Q11.20 [m];
    th_r_bam uint32 binary angle; vdot_* Q11.20; u_r, u_l Q10.21 [V].
    """

    __slots__ = (
        "cfg",
        "cfg_err",
        "dc_l",
        "dc_r",
        "diag",
        "ds",
        "dth",
        "dx_ref",
        "dy_ref",
        "e_th",
        "e_x",
        "e_y",
        "eso_started",
        "eso_v",
        "eso_w",
        "ex_t",
        "ey_t",
        "k2_vr",
        "k3_vr",
        "om_diff",
        "om_sum",
        "outer_count",
        "pll_l",
        "pll_r",
        "prev_l",
        "prev_r",
        "saturated",
        "smc_v",
        "smc_w",
        "started",
        "th_bam",
        "th_frac",
        "th_r_bam",
        "turns",
        "u_l",
        "u_r",
        "v_meas",
        "v_p",
        "v_r",
        "vdot_v",
        "vdot_w",
        "vp_valid",
        "w_meas",
        "w_p",
        "w_r",
        "x_com",
        "x_o",
        "x_r",
        "y_com",
        "y_o",
        "y_r",
    )

    def __init__(self, cfg: FixedConfig) -> None:
        self.cfg = cfg
        # C fm_init: the config's check (firmware_model.config.check_config); non-zero, and
        # every step puts out 0 V with BAD_CONFIG
        self.cfg_err = check_config(cfg)
        self.diag = Diag(N_SIGNALS)
        self.eso_v = EsoChannel()
        self.eso_w = EsoChannel()
        self.smc_v = SmcChannel()
        self.smc_w = SmcChannel()
        self.pll_r = PllChannel()
        self.pll_l = PllChannel()
        self.reset(x0_q20=0, y0_q20=0, th0_frac48=0, th0_turns=0, enc_r0=0, enc_l0=0)

    def reset(self, *, x0_q20: int, y0_q20: int, th0_frac48: int, th0_turns: int, enc_r0: int, enc_l0: int) -> None:
        """Start from COM pose (x0, y0 Q11.20; theta0 = th0_turns + th0_frac48 2^-48 turn)
        and the current counts (uint24). C: `void fm_reset(fm_state_t *, int32_t x0,
        int32_t y0, int64_t th0_frac48, int32_t th0_turns, uint32_t enc_r0, uint32_t enc_l0)`:
        th0_frac48 is taken modulo 2^48 and th_frac is a signed int64 (the floor shift
        `>> 48` of a negative sum in step() must give the turn carry -1, not 65535).
        Odometry starts at the axle midpoint x_o = x0 - d cos(theta0 + alpha), likewise y_o;
        `x0_q20 << 12` is `(int64_t)x0 * 4096` in C (x0 may be negative: a left shift of a
        negative value is undefined).
        """
        cfg = self.cfg
        self.diag.reset()
        self.eso_v.reset()
        self.eso_w.reset()
        self.smc_v.reset()
        self.smc_w.reset()
        self.pll_r.reset()
        self.pll_l.reset()
        self.om_sum = 0
        self.om_diff = 0
        self.prev_r = enc_r0 & MASK24
        self.prev_l = enc_l0 & MASK24
        self.th_frac = th0_frac48 & MASK48
        self.turns = th0_turns
        self.th_bam = ((self.th_frac + (1 << 15)) >> 16) & MASK32
        ang = self.th_bam + cfg.alpha_bam
        self.x_o = (x0_q20 << 12) - q_mul_rnd(cfg.d_q30, q30_cos(ang), 28)
        self.y_o = (y0_q20 << 12) - q_mul_rnd(cfg.d_q30, q30_sin(ang), 28)
        self.x_com = x0_q20
        self.y_com = y0_q20
        self.dc_r = 0
        self.dc_l = 0
        self.ds = 0
        self.dth = 0
        self.v_meas = 0
        self.w_meas = 0
        self.x_r = 0
        self.y_r = 0
        self.th_r_bam = 0
        self.v_r = 0
        self.w_r = 0
        self.dx_ref = 0
        self.dy_ref = 0
        self.e_x = 0
        self.e_y = 0
        self.e_th = 0
        self.ex_t = 0
        self.ey_t = 0
        self.k2_vr = 0
        self.k3_vr = 0
        self.v_p = 0
        self.w_p = 0
        self.vdot_v = 0
        self.vdot_w = 0
        self.vp_valid = False
        self.u_r = 0
        self.u_l = 0
        self.saturated = False
        self.started = False
        self.eso_started = False
        self.outer_count = 0

    def outer_due(self) -> bool:
        """True when the next step is an outer tick (k mod N == 0) and reads the reference.

        C: `static inline bool fm_outer_due(const fm_state_t *)`."""
        return self.outer_count == 0

    def set_reference(self, x_r_q20: int, y_r_q20: int, th_r_bam: int, v_r_q24: int, w_r_q24: int) -> None:
        """Latch the reference sample for the next outer tick.

        C: `void fm_set_reference(fm_state_t *, int32_t x_r, int32_t y_r, uint32_t th_r,
        int32_t v_r, int32_t w_r)`: x_r, y_r Q11.20 [m], th_r BAM32, v_r, w_r Q7.24.
        """
        self.x_r = x_r_q20
        self.y_r = y_r_q20
        self.th_r_bam = th_r_bam & MASK32
        self.v_r = v_r_q24
        self.w_r = w_r_q24

    def update_com_pose(self) -> None:
        """COM pose from the odometry: x = x_o + d cos(theta_o + alpha), y likewise.

        C: `void fm_update_com_pose(fm_state_t *)`. th_bam = heading rounded to BAM32;
        d Q1.30 * cos Q1.30 -> Q.32 (round half up), sum Q31.32 -> x_com Q11.20 (round half
        up, saturated).
        """
        cfg = self.cfg
        d = self.diag
        th = ((self.th_frac + (1 << 15)) >> 16) & MASK32
        self.th_bam = th
        ang = th + cfg.alpha_bam
        xc = self.x_o + q_mul_rnd(cfg.d_q30, q30_cos(ang), 28)
        yc = self.y_o + q_mul_rnd(cfg.d_q30, q30_sin(ang), 28)
        self.x_com = q32_sat(d, SIG_X_COM, q_rshift_rnd(xc, 12))
        self.y_com = q32_sat(d, SIG_Y_COM, q_rshift_rnd(yc, 12))

    def _outer(self) -> None:
        """Kinematic controller (15) on an outer tick. C: `static void fm_outer(fm_state_t *)`.

        e_x, e_y Q7.24 [m] from Q1.30 * Q11.20 sums (round half up, saturated);
        e_th = theta_r - theta as a signed BAM32 in [-pi, pi) (the contract's (-pi, pi]
        differs only at -pi == pi, where sin and cos agree); ex~, ey~, v_p, w_p Q7.24;
        Vdot_p = (V_p,new - V_p,old) outer_hz in Q11.20, 0 on the first outer tick.
        C widths: `ONE_Q30 - ce` reaches 2^31 when cos e_th = -1 (e_th within ~20,000 BAM of
        pi), so it is an int64 and the d (1 - cos) product is formed in int64; likewise
        `c*dx + s*dy`, `x_r - x_com` and `(v_p - v_p_old) * hz` are int64 expressions.
        """
        cfg = self.cfg
        d = self.diag
        self.update_com_pose()
        th = self.th_bam
        c = q30_cos(th)
        s = q30_sin(th)
        dx = q32_sat(d, SIG_DX_REF, self.x_r - self.x_com)
        dy = q32_sat(d, SIG_DY_REF, self.y_r - self.y_com)
        e_x = q32_sat(d, SIG_E_X, q_rshift_rnd(c * dx + s * dy, 26))
        e_y = q32_sat(d, SIG_E_Y, q_rshift_rnd(c * dy - s * dx, 26))
        e_th = s32_from_u32(self.th_r_bam - th)
        ce = q30_cos(e_th)
        se = q30_sin(e_th)
        ex_t = q32_sat(d, SIG_EX_T, e_x + q_mul_rnd(cfg.d_q30, ONE_Q30 - ce, 36))
        ey_t = q32_sat(d, SIG_EY_T, e_y - q_mul_rnd(cfg.d_q30, se, 36))
        v_r = self.v_r
        v_p = q32_sat(d, SIG_V_P, q_mul_rnd(cfg.k1_q21, ex_t, 21) + q_mul_rnd(v_r, ce, 30))
        k2_vr = q32_sat(d, SIG_K2_VR, q_mul_rnd(cfg.k2_q21, v_r, 21))
        k3_vr = q32_sat(d, SIG_K3_VR, q_mul_rnd(cfg.k3_q21, v_r, 21))
        w_p = q32_sat(d, SIG_W_P, self.w_r + q_mul_rnd(k2_vr, ey_t, 24) + q_mul_rnd(k3_vr, se, 30))
        if self.vp_valid:
            hz = cfg.outer_hz
            self.vdot_v = q32_sat(d, SIG_VDOT_V, q_rshift_rnd((v_p - self.v_p) * hz, 4))
            self.vdot_w = q32_sat(d, SIG_VDOT_W, q_rshift_rnd((w_p - self.w_p) * hz, 4))
        else:
            self.vdot_v = 0
            self.vdot_w = 0
            self.vp_valid = True
        self.v_p = v_p
        self.w_p = w_p
        self.dx_ref = dx
        self.dy_ref = dy
        self.e_x = e_x
        self.e_y = e_y
        self.e_th = e_th
        self.ex_t = ex_t
        self.ey_t = ey_t
        self.k2_vr = k2_vr
        self.k3_vr = k3_vr

    def step(self, enc_r: int, enc_l: int) -> Status:
        """One inner tick (docs/ALGORITHM.md steps 1-6); outputs in u_r, u_l (Q10.21 [V]).

        C: `fm_status_t fm_step(fm_state_t *st, uint32_t enc_r, uint32_t enc_l)`.
        Counts are uint24; a wider value is masked and reported as BAD_INPUT. Velocity from
        wrap-safe differences: dc = (enc - prev) mod 2^24 read as int24 (0 on the first
        tick), then each wheel's speed estimate: the PLL (pll_update) when cfg.est_pll, else
        the difference itself. Never raises; the status is the most severe condition of the tick.
        """
        cfg = self.cfg
        d = self.diag
        d.tick_events = 0
        if self.cfg_err:  # a configuration check_config refused: motors off
            self.u_r = 0
            self.u_l = 0
            self.saturated = False
            return _BAD_CONFIG
        bad = (enc_r >> 24) | (enc_l >> 24)  # non-zero for > 2^24 - 1 and for negatives
        enc_r &= MASK24
        enc_l &= MASK24
        # 1. wrap-safe count differences, then the wheel-speed estimate
        if self.started:
            dc_r = (enc_r - self.prev_r) & MASK24
            if dc_r >= HALF24:
                dc_r -= MOD24
            dc_l = (enc_l - self.prev_l) & MASK24
            if dc_l >= HALF24:
                dc_l -= MOD24
        else:
            dc_r = 0
            dc_l = 0
        self.prev_r = enc_r
        self.prev_l = enc_l
        dsum = dc_r + dc_l
        ddiff = dc_r - dc_l
        if cfg.est_pll:
            pll_update(self.pll_r, cfg, d, 0, dc_r)
            pll_update(self.pll_l, cfg, d, 1, dc_l)
            osum = q32_sat(d, SIG_OM_SUM, self.pll_r.om + self.pll_l.om)
            odiff = q32_sat(d, SIG_OM_DIFF, self.pll_r.om - self.pll_l.om)
            self.om_sum = osum
            self.om_diff = odiff
            kv = cfg.kv_est
            kw = cfg.kw_est
            v = q32_sat(d, SIG_V, q_scale_apply(osum, kv.mant, kv.lsh, kv.rsh))
            w = q32_sat(d, SIG_W, q_scale_apply(odiff, kw.mant, kw.lsh, kw.rsh))
        else:
            kv = cfg.kv
            kw = cfg.kw
            v = q32_sat(d, SIG_V, q_scale_apply(dsum, kv.mant, kv.lsh, kv.rsh))
            w = q32_sat(d, SIG_W, q_scale_apply(ddiff, kw.mant, kw.lsh, kw.rsh))
        self.dc_r = dc_r
        self.dc_l = dc_l
        self.v_meas = v
        self.w_meas = w
        # 2. odometry, midpoint rule (nothing moves when both differences are zero)
        if dc_r or dc_l:
            kds = cfg.kds
            kdth = cfg.kdth
            ds = q32_sat(d, SIG_DS, q_scale_apply(dsum, kds.mant, kds.lsh, kds.rsh))  # m
            dth = q_scale_apply(ddiff, kdth.mant, kdth.lsh, kdth.rsh)  # 2^-48 turn, int64
            mid = ((self.th_frac + (dth >> 1) + (1 << 15)) >> 16) & MASK32
            self.x_o += q_mul_rnd(ds, q30_cos(mid), 30)
            self.y_o += q_mul_rnd(ds, q30_sin(mid), 30)
            f = self.th_frac + dth
            self.turns = q32_sat(d, SIG_TURNS, self.turns + (f >> 48))  # C int32_t: saturate, never wrap
            self.th_frac = f & MASK48
            self.ds = ds
            self.dth = dth
        else:
            self.ds = 0
            self.dth = 0
        # 3. outer loop on k mod N == 0
        if self.outer_count == 0:
            self._outer()
            self.outer_count = cfg.inner_per_outer - 1
        else:
            self.outer_count -= 1
        if not self.started:  # k = 0: no velocity yet, output zero, skip 4-6
            self.started = True
            self.u_r = 0
            self.u_l = 0
            self.saturated = False
            if bad:
                return _BAD_INPUT
            if d.tick_events:
                return _OVERFLOW
            return _OK
        # 4. ESO
        if self.eso_started:
            u1_prev = self.u_r + self.u_l
            u2_prev = self.u_r - self.u_l
            eso_update(self.eso_v, cfg, d, 0, v, u1_prev, cfg.b0v_q24)
            eso_update(self.eso_w, cfg, d, 1, w, u2_prev, cfg.b0w_q24)
        else:  # k = 1
            self.eso_v.x1hat = v
            self.eso_v.x2hat = 0
            self.eso_w.x1hat = w
            self.eso_w.x2hat = 0
            self.eso_started = True
        # 5. SMC
        sat_prev = self.saturated
        smc_v = self.smc_v
        smc_w = self.smc_w
        smc_update(smc_v, cfg, d, 0, self.v_p, v, self.vdot_v, self.eso_v.x2hat, sat_prev, cfg.inv_b0v_q24)
        smc_update(smc_w, cfg, d, 1, self.w_p, w, self.vdot_w, self.eso_w.x2hat, sat_prev, cfg.inv_b0w_q24)
        # 6. wheel voltages, supply saturation
        lim = cfg.supply_q21
        ur = q_rshift_rnd(smc_v.u + smc_w.u, 1)
        ul = q_rshift_rnd(smc_v.u - smc_w.u, 1)
        sat = ur > lim or ur < -lim or ul > lim or ul < -lim
        self.u_r = q32_clamp(ur, lim)
        self.u_l = q32_clamp(ul, lim)
        self.saturated = sat
        if bad:
            return _BAD_INPUT
        if d.tick_events:
            return _OVERFLOW
        if sat:
            return _SUPPLY_LIMIT
        return _OK
