/* The controller's per-tick sequence (see fm_controller.h and docs/ALGORITHM.md).
 * Each expression mirrors firmware_model/controller.py; where the model's Python int is
 * wider than a C int32 (differences, sums of products, 1 - cos), the C forms it in int64
 * before the operation, so the two compute the same integer on every input. */
#include "fm_controller.h"

#include "fm_qfal.h"
#include "fm_qtrig.h"

#define ONE_Q30 ((int64_t)1 << 30)

/* GCC: the PLL, ESO and SMC updates each run twice per tick from fm_step; inlined there,
 * the channel (and so every signal id) is a constant and no call saves and restores
 * registers. The code and its results are the same as out of line. */
#if defined(__GNUC__)
#define FM_CHANNEL_INLINE __attribute__((always_inline)) inline
#else
#define FM_CHANNEL_INLINE inline
#endif

/* PLL on the unwrapped wheel angle, one wheel, forward Euler (docs/ALGORITHM.md step 1).
 * dc: this tick's wrap-safe count difference (int24 range); chan 0 (r) or 1 (l) offsets the
 * signal ids. Tick 0: nothing (om = 0). Tick 1: q := 0, om := dc (seed). Later:
 * q := q - dc + om (predict, re-reference to the new count; dc in Q.16 is an int64
 * product, never a shift of a negative value); e := -q (never negates INT32_MIN);
 * q += a e; om += b e, a and b Q1.30, products rounded half up to Q.16; q and om
 * saturated (counted). */
static FM_CHANNEL_INLINE void fm_pll_update(fm_pll_t *ch, const fm_config_t *cfg, fm_diag_t *d, uint8_t chan, int32_t dc)
{
    int32_t q;
    int32_t e;
    if (ch->ticks < 2u) {
        if (ch->ticks == 1u) {
            ch->q = 0;
            ch->om = q32_sat(d, (uint8_t)(FM_SIG_PLL_OM_R + chan), (int64_t)dc * 65536);
        }
        ch->ticks++;
        return;
    }
    q = q32_sat(d, (uint8_t)(FM_SIG_PLL_Q_R + chan), (int64_t)ch->q - (int64_t)dc * 65536 + ch->om);
    e = q32_sat_neg(q);
    ch->q = q32_sat(d, (uint8_t)(FM_SIG_PLL_Q_R + chan), q + q_mul_rnd(cfg->pll_a_q30, e, 30));
    ch->om = q32_sat(d, (uint8_t)(FM_SIG_PLL_OM_R + chan), ch->om + q_mul_rnd(cfg->pll_b_q30, e, 30));
}

/* ESO (8)-(9), forward Euler, one channel, from old values. x1 Q7.24, u_prev Q10.21
 * (|u_prev| <= 2 supply < 2^31), b0 Q7.24; chan 0 (v) or 1 (w) offsets the signal ids.
 * e1 = x1hat - x1; x1hat += T (x2hat - beta1 e1 + b0 u_prev); x2hat += -(beta2 T) fal(e1).
 * Products rounded half up; e1, the sum, x1hat, x2hat saturated (counted). */
static FM_CHANNEL_INLINE void fm_eso_update(fm_eso_t *ch, const fm_config_t *cfg, fm_diag_t *d, uint8_t chan,
                          int32_t x1, int32_t u_prev, int32_t b0)
{
    int32_t e1 = q32_sat(d, (uint8_t)(FM_SIG_E1_V + chan), (int64_t)ch->x1hat - x1);
    int64_t acc64 = (int64_t)ch->x2hat - q_mul_rnd(cfg->beta1_q16, e1, 20) + q_mul_rnd(b0, u_prev, 25);
    int32_t acc = q32_sat(d, (uint8_t)(FM_SIG_ESO_ACC_V + chan), acc64);
    int32_t f = q29_fal_q24(e1, cfg->eso_delta_q24, cfg->eso_dinv);
    ch->x1hat = q32_sat(d, (uint8_t)(FM_SIG_X1HAT_V + chan), ch->x1hat + q_mul_rnd(cfg->t_q31, acc, 27));
    ch->x2hat = q32_sat(d, (uint8_t)(FM_SIG_X2HAT_V + chan), ch->x2hat - q_mul_rnd(cfg->beta2t_q21, f, 30));
    ch->e1 = e1;
    ch->acc = acc;
    ch->fal = f;
}

/* Integral sliding-mode law (17), one channel; result in ch->u (int64 Q.21 volts).
 * eps = xp - x1; unless saturated_prev: I += T fal(eps) (an int64 local: the sum can leave
 * int32 before the clamp); I clamped to +/- integral_limit; s = eps + h1 I;
 * u = (vdot - x2hat + h1 fal(eps) + h2 s + sw) / b0 as a product with 1/b0, sw = h3 sgn(s) or,
 * with a boundary layer (bl_q24 > 0), (h3 / phi) clamp(s, -phi, phi). */
static FM_CHANNEL_INLINE void fm_smc_update(fm_smc_t *ch, const fm_config_t *cfg, fm_diag_t *d, uint8_t chan, int32_t xp,
                          int32_t x1, int32_t vdot, int32_t x2hat, bool saturated_prev, int32_t inv_b0)
{
    int32_t eps = q32_sat(d, (uint8_t)(FM_SIG_EPS_V + chan), (int64_t)xp - x1);
    int32_t f = q29_fal_q24(eps, cfg->smc_delta_q24, cfg->smc_dinv);
    int64_t integ64 = ch->integ;
    int32_t integ;
    int32_t s;
    int64_t sw;
    int64_t acc64;
    int32_t acc;
    if (!saturated_prev) {
        integ64 += q_mul_rnd(cfg->t_q31, f, 33); /* Q.31 * Q.29 -> Q.27 */
    }
    integ = q32_clamp(integ64, cfg->ilim_q27);
    s = q32_sat(d, (uint8_t)(FM_SIG_S_V + chan), eps + q_mul_rnd(cfg->h1_q21, integ, 24));
    if (cfg->bl_q24 > 0) { /* boundary layer: (h3 / phi) clamp(s, -phi, phi), Q.21 * Q.24 -> Q.20 */
        sw = q_mul_rnd(cfg->h3bl_q21, q32_clamp32(s, cfg->bl_q24), 25);
    } else {
        sw = (int64_t)cfg->h3_q20 * q_sgn(s);
    }
    acc64 = (int64_t)vdot - x2hat + q_mul_rnd(cfg->h1_q21, f, 30) + q_mul_rnd(cfg->h2_q21, s, 25) + sw;
    acc = q32_sat(d, (uint8_t)(FM_SIG_SMC_ACC_V + chan), acc64);
    ch->u = q_mul_rnd(inv_b0, acc, 23); /* Q.24 * Q.20 -> Q.21 */
    ch->integ = integ;
    ch->eps = eps;
    ch->fal = f;
    ch->s = s;
    ch->acc = acc;
}

void fm_eso_reset(fm_eso_t *ch)
{
    ch->x1hat = 0;
    ch->x2hat = 0;
    ch->e1 = 0;
    ch->acc = 0;
    ch->fal = 0;
}

void fm_smc_reset(fm_smc_t *ch)
{
    ch->integ = 0;
    ch->eps = 0;
    ch->fal = 0;
    ch->s = 0;
    ch->acc = 0;
    ch->u = 0;
}

void fm_pll_reset(fm_pll_t *ch)
{
    ch->q = 0;
    ch->om = 0;
    ch->ticks = 0u;
}

void fm_diag_reset(fm_diag_t *d)
{
    uint32_t i;
    for (i = 0u; i < (uint32_t)FM_SIG_COUNT; i++) {
        d->counts[i] = 0u;
    }
    d->tick_events = 0u;
    d->total = 0u;
}

/* A normalised scale: mant in [2^30, 2^31), at most one shift, lsh <= max_lsh, rsh <= 62
 * (need_rsh: the fal's linear branch rounds by rsh - 1, so rsh >= 1 and lsh = 0). */
static bool fm_scale_ok(fm_scale_t k, uint8_t max_lsh, bool need_rsh)
{
    if (k.mant < ((int32_t)1 << 30) || (k.lsh != 0u && k.rsh != 0u) || k.lsh > max_lsh || k.rsh > 62u) {
        return false;
    }
    return !need_rsh || k.rsh >= 1u;
}

/* 1 / b0 is stored apart from b0: their product must be 2^48 to within 1/32. */
static bool fm_inverse_ok(int32_t b0_q24, int32_t inv_q24)
{
    int64_t p = (int64_t)b0_q24 * inv_q24;
    int64_t one = (int64_t)1 << 48;
    return inv_q24 >= 1 && p >= one - (one >> 5) && p <= one + (one >> 5);
}

fm_cfg_err_t fm_config_check(const fm_config_t *cfg)
{
    const int32_t vel_hi = 10 * ((int32_t)1 << 24); /* 10 in Q7.24 */
    uint64_t p;
    uint64_t t;
    if (cfg->inner_per_outer < 1u || cfg->inner_per_outer > 65535u) {
        return FM_CFG_INNER_PER_OUTER;
    }
    if (cfg->outer_hz < 1) {
        return FM_CFG_OUTER_HZ;
    }
    if (!fm_scale_ok(cfg->kv, 7u, false)) {
        return FM_CFG_KV;
    }
    if (!fm_scale_ok(cfg->kw, 7u, false)) {
        return FM_CFG_KW;
    }
    if (!fm_scale_ok(cfg->kds, 7u, false)) {
        return FM_CFG_KDS;
    }
    if (!fm_scale_ok(cfg->kdth, 7u, false)) {
        return FM_CFG_KDTH;
    }
    if (cfg->d_q30 < 0 || cfg->d_q30 > ((int32_t)1 << 30)) {
        return FM_CFG_D_Q30;
    }
    if (cfg->k1_q21 < 0) {
        return FM_CFG_K1_Q21;
    }
    if (cfg->k2_q21 < 0) {
        return FM_CFG_K2_Q21;
    }
    if (cfg->k3_q21 < 0) {
        return FM_CFG_K3_Q21;
    }
    /* T = 1 / inner_hz rounded half up in Q0.31: t = floor((2^32 + P) / 2P) with P = N
     * outer_hz in [2, 2^31], so t in [1, 2^30]; checked by products (no 64-bit division
     * from libgcc on the board), which the bounds keep below 2^63. */
    p = (uint64_t)cfg->inner_per_outer * (uint64_t)cfg->outer_hz;
    if (p < 2u || p > ((uint64_t)1 << 31) || cfg->t_q31 < 1 || cfg->t_q31 > ((int32_t)1 << 30)) {
        return FM_CFG_T_Q31;
    }
    t = (uint64_t)cfg->t_q31;
    if (t * 2u * p > ((uint64_t)1 << 32) + p || (t + 1u) * 2u * p <= ((uint64_t)1 << 32) + p) {
        return FM_CFG_T_Q31;
    }
    if (cfg->beta1_q16 < 0) {
        return FM_CFG_BETA1_Q16;
    }
    if (cfg->beta2t_q21 < 0) {
        return FM_CFG_BETA2T_Q21;
    }
    if (cfg->b0v_q24 < 1) {
        return FM_CFG_B0V_Q24;
    }
    if (cfg->b0w_q24 < 1) {
        return FM_CFG_B0W_Q24;
    }
    if (cfg->eso_delta_q24 < 1 || cfg->eso_delta_q24 > vel_hi) {
        return FM_CFG_ESO_DELTA_Q24;
    }
    if (!fm_scale_ok(cfg->eso_dinv, 0u, true)) {
        return FM_CFG_ESO_DINV;
    }
    if (cfg->h1_q21 < 0) {
        return FM_CFG_H1_Q21;
    }
    if (cfg->h2_q21 < 0) {
        return FM_CFG_H2_Q21;
    }
    if (cfg->h3_q20 < 0) {
        return FM_CFG_H3_Q20;
    }
    if (cfg->smc_delta_q24 < 1 || cfg->smc_delta_q24 > vel_hi) {
        return FM_CFG_SMC_DELTA_Q24;
    }
    if (!fm_scale_ok(cfg->smc_dinv, 0u, true)) {
        return FM_CFG_SMC_DINV;
    }
    if (cfg->ilim_q27 < 0) {
        return FM_CFG_ILIM_Q27;
    }
    if (!fm_inverse_ok(cfg->b0v_q24, cfg->inv_b0v_q24)) {
        return FM_CFG_INV_B0V_Q24;
    }
    if (!fm_inverse_ok(cfg->b0w_q24, cfg->inv_b0w_q24)) {
        return FM_CFG_INV_B0W_Q24;
    }
    if (cfg->supply_q21 < 0 || cfg->supply_q21 > 511 * ((int32_t)1 << 21)) {
        return FM_CFG_SUPPLY_Q21;
    }
    if (cfg->pll_a_q30 < (cfg->est_pll ? 1 : 0) || cfg->pll_a_q30 > ((int32_t)1 << 30)) {
        return FM_CFG_PLL_A_Q30;
    }
    if (cfg->pll_b_q30 < (cfg->est_pll ? 1 : 0) || cfg->pll_b_q30 > ((int32_t)1 << 30)) {
        return FM_CFG_PLL_B_Q30;
    }
    if (!fm_scale_ok(cfg->kv_est, 7u, false)) {
        return FM_CFG_KV_EST;
    }
    if (!fm_scale_ok(cfg->kw_est, 7u, false)) {
        return FM_CFG_KW_EST;
    }
    if (cfg->bl_q24 < 0 || cfg->bl_q24 > vel_hi) {
        return FM_CFG_BL_Q24;
    }
    if (cfg->h3bl_q21 < 0) {
        return FM_CFG_H3BL_Q21;
    }
    return FM_CFG_OK;
}

fm_cfg_err_t fm_init(fm_state_t *st, const fm_config_t *cfg)
{
    fm_cfg_err_t err = fm_config_check(cfg);
    st->cfg = cfg;
    st->cfg_err = (uint8_t)err;
    fm_reset(st, 0, 0, 0, 0, 0u, 0u);
    return err;
}

/* Heading rounded to BAM32: (th_frac + 2^15) >> 16, low 32 bits (th_frac may be any int64
 * here: the shift is a floor, the mask is modular). */
static uint32_t fm_bam_of_frac(int64_t th_frac)
{
    return u32_low((th_frac + ((int64_t)1 << 15)) >> 16);
}

void fm_reset(fm_state_t *st, int32_t x0, int32_t y0, int64_t th0_frac48, int32_t th0_turns,
              uint32_t enc_r0, uint32_t enc_l0)
{
    const fm_config_t *cfg = st->cfg;
    uint32_t ang;
    fm_diag_reset(&st->diag);
    fm_eso_reset(&st->eso_v);
    fm_eso_reset(&st->eso_w);
    fm_smc_reset(&st->smc_v);
    fm_smc_reset(&st->smc_w);
    fm_pll_reset(&st->pll_r);
    fm_pll_reset(&st->pll_l);
    st->om_sum = 0;
    st->om_diff = 0;
    st->prev_r = enc_r0 & FM_MASK24;
    st->prev_l = enc_l0 & FM_MASK24;
    st->th_frac = (int64_t)((uint64_t)th0_frac48 & FM_MASK48);
    st->turns = th0_turns;
    st->th_bam = fm_bam_of_frac(st->th_frac);
    ang = st->th_bam + cfg->alpha_bam;
    /* x0 << 12 as a product: x0 may be negative, and a negative left shift is undefined. */
    st->x_o = (int64_t)x0 * 4096 - q_mul_rnd(cfg->d_q30, q30_cos(ang), 28);
    st->y_o = (int64_t)y0 * 4096 - q_mul_rnd(cfg->d_q30, q30_sin(ang), 28);
    st->x_com = x0;
    st->y_com = y0;
    st->dc_r = 0;
    st->dc_l = 0;
    st->ds = 0;
    st->dth = 0;
    st->v_meas = 0;
    st->w_meas = 0;
    st->x_r = 0;
    st->y_r = 0;
    st->th_r_bam = 0u;
    st->v_r = 0;
    st->w_r = 0;
    st->dx_ref = 0;
    st->dy_ref = 0;
    st->e_x = 0;
    st->e_y = 0;
    st->e_th = 0;
    st->ex_t = 0;
    st->ey_t = 0;
    st->k2_vr = 0;
    st->k3_vr = 0;
    st->v_p = 0;
    st->w_p = 0;
    st->vdot_v = 0;
    st->vdot_w = 0;
    st->vp_valid = false;
    st->u_r = 0;
    st->u_l = 0;
    st->saturated = false;
    st->started = false;
    st->eso_started = false;
    st->outer_count = 0u;
}

void fm_set_reference(fm_state_t *st, int32_t x_r, int32_t y_r, uint32_t th_r, int32_t v_r, int32_t w_r)
{
    st->x_r = x_r;
    st->y_r = y_r;
    st->th_r_bam = th_r;
    st->v_r = v_r;
    st->w_r = w_r;
}

void fm_update_com_pose(fm_state_t *st)
{
    const fm_config_t *cfg = st->cfg;
    fm_diag_t *d = &st->diag;
    uint32_t th = fm_bam_of_frac(st->th_frac);
    uint32_t ang = th + cfg->alpha_bam;
    int64_t xc = st->x_o + q_mul_rnd(cfg->d_q30, q30_cos(ang), 28);
    int64_t yc = st->y_o + q_mul_rnd(cfg->d_q30, q30_sin(ang), 28);
    st->th_bam = th;
    st->x_com = q32_sat(d, FM_SIG_X_COM, q_rshift_rnd(xc, 12));
    st->y_com = q32_sat(d, FM_SIG_Y_COM, q_rshift_rnd(yc, 12));
}

/* Kinematic controller (15) on an outer tick. e_x, e_y Q7.24 [m] from Q1.30 * Q11.20
 * sums (int64, round half up, saturated); e_th = theta_r - theta as a signed BAM32 in
 * [-pi, pi); 1 - cos e_th reaches 2^31 (cos = -1), so it is an int64; Vdot_p =
 * (V_p,new - V_p,old) outer_hz in Q11.20 (int64 difference), 0 on the first outer tick. */
static void fm_outer(fm_state_t *st)
{
    const fm_config_t *cfg = st->cfg;
    fm_diag_t *d = &st->diag;
    uint32_t th;
    int64_t c;
    int64_t s;
    int32_t dx;
    int32_t dy;
    int32_t e_x;
    int32_t e_y;
    int32_t e_th;
    int32_t ce;
    int32_t se;
    int32_t ex_t;
    int32_t ey_t;
    int32_t v_p;
    int32_t w_p;
    int32_t k2_vr;
    int32_t k3_vr;
    fm_update_com_pose(st);
    th = st->th_bam;
    c = q30_cos(th);
    s = q30_sin(th);
    dx = q32_sat(d, FM_SIG_DX_REF, (int64_t)st->x_r - st->x_com);
    dy = q32_sat(d, FM_SIG_DY_REF, (int64_t)st->y_r - st->y_com);
    e_x = q32_sat(d, FM_SIG_E_X, q_rshift_rnd(c * dx + s * dy, 26));
    e_y = q32_sat(d, FM_SIG_E_Y, q_rshift_rnd(c * dy - s * dx, 26));
    e_th = s32_from_u32(st->th_r_bam - th);
    ce = q30_cos((uint32_t)e_th);
    se = q30_sin((uint32_t)e_th);
    ex_t = q32_sat(d, FM_SIG_EX_T, e_x + q_rshift_rnd((int64_t)cfg->d_q30 * (ONE_Q30 - ce), 36));
    ey_t = q32_sat(d, FM_SIG_EY_T, e_y - q_mul_rnd(cfg->d_q30, se, 36));
    v_p = q32_sat(d, FM_SIG_V_P, q_mul_rnd(cfg->k1_q21, ex_t, 21) + q_mul_rnd(st->v_r, ce, 30));
    k2_vr = q32_sat(d, FM_SIG_K2_VR, q_mul_rnd(cfg->k2_q21, st->v_r, 21));
    k3_vr = q32_sat(d, FM_SIG_K3_VR, q_mul_rnd(cfg->k3_q21, st->v_r, 21));
    w_p = q32_sat(d, FM_SIG_W_P, st->w_r + q_mul_rnd(k2_vr, ey_t, 24) + q_mul_rnd(k3_vr, se, 30));
    if (st->vp_valid) {
        int64_t hz = cfg->outer_hz;
        st->vdot_v = q32_sat(d, FM_SIG_VDOT_V, q_rshift_rnd(((int64_t)v_p - st->v_p) * hz, 4));
        st->vdot_w = q32_sat(d, FM_SIG_VDOT_W, q_rshift_rnd(((int64_t)w_p - st->w_p) * hz, 4));
    } else {
        st->vdot_v = 0;
        st->vdot_w = 0;
        st->vp_valid = true;
    }
    st->v_p = v_p;
    st->w_p = w_p;
    st->dx_ref = dx;
    st->dy_ref = dy;
    st->e_x = e_x;
    st->e_y = e_y;
    st->e_th = e_th;
    st->ex_t = ex_t;
    st->ey_t = ey_t;
    st->k2_vr = k2_vr;
    st->k3_vr = k3_vr;
}

/* enc - prev modulo 2^24, read as a signed int24 in [-2^23, 2^23). */
static int32_t fm_count_diff(uint32_t enc, uint32_t prev)
{
    int32_t dc = (int32_t)((enc - prev) & FM_MASK24);
    return dc >= FM_HALF24 ? dc - FM_MOD24 : dc;
}

fm_status_t fm_step(fm_state_t *st, uint32_t enc_r, uint32_t enc_l)
{
    const fm_config_t *cfg = st->cfg;
    fm_diag_t *d = &st->diag;
    bool bad = ((enc_r >> 24) | (enc_l >> 24)) != 0u;
    int32_t dc_r = 0;
    int32_t dc_l = 0;
    int32_t dsum;
    int32_t ddiff;
    int32_t v;
    int32_t w;
    int64_t ur;
    int64_t ul;
    int32_t lim;
    bool sat;
    bool sat_prev;
    d->tick_events = 0u;
    if (st->cfg_err != 0u) { /* a configuration fm_config_check refused: motors off */
        st->u_r = 0;
        st->u_l = 0;
        st->saturated = false;
        return FM_BAD_CONFIG;
    }
    enc_r &= FM_MASK24;
    enc_l &= FM_MASK24;
    /* 1. wrap-safe count differences, then the wheel-speed estimate */
    if (st->started) {
        dc_r = fm_count_diff(enc_r, st->prev_r);
        dc_l = fm_count_diff(enc_l, st->prev_l);
    }
    st->prev_r = enc_r;
    st->prev_l = enc_l;
    dsum = dc_r + dc_l;   /* |.| <= 2^24: no overflow */
    ddiff = dc_r - dc_l;
    if (cfg->est_pll) {
        int32_t osum;
        int32_t odiff;
        fm_pll_update(&st->pll_r, cfg, d, 0u, dc_r);
        fm_pll_update(&st->pll_l, cfg, d, 1u, dc_l);
        osum = q32_sat(d, FM_SIG_OM_SUM, (int64_t)st->pll_r.om + st->pll_l.om);
        odiff = q32_sat(d, FM_SIG_OM_DIFF, (int64_t)st->pll_r.om - st->pll_l.om);
        st->om_sum = osum;
        st->om_diff = odiff;
        v = q32_sat(d, FM_SIG_V_MEAS, q_scale_apply(osum, cfg->kv_est));
        w = q32_sat(d, FM_SIG_W_MEAS, q_scale_apply(odiff, cfg->kw_est));
    } else {
        v = q32_sat(d, FM_SIG_V_MEAS, q_scale_apply(dsum, cfg->kv));
        w = q32_sat(d, FM_SIG_W_MEAS, q_scale_apply(ddiff, cfg->kw));
    }
    st->dc_r = dc_r;
    st->dc_l = dc_l;
    st->v_meas = v;
    st->w_meas = w;
    /* 2. odometry, midpoint rule (nothing moves when both differences are zero) */
    if (dc_r != 0 || dc_l != 0) {
        int32_t ds = q32_sat(d, FM_SIG_DS, q_scale_apply(dsum, cfg->kds)); /* m */
        int64_t dth = q_scale_apply(ddiff, cfg->kdth);                     /* 2^-48 turn */
        uint32_t mid = fm_bam_of_frac(st->th_frac + (dth >> 1));
        int64_t f;
        st->x_o += q_mul_rnd(ds, q30_cos(mid), 30);
        st->y_o += q_mul_rnd(ds, q30_sin(mid), 30);
        f = st->th_frac + dth;
        st->turns = q32_sat(d, FM_SIG_TURNS, (int64_t)st->turns + (f >> 48)); /* floor: carry -1 below 0 */
        st->th_frac = (int64_t)((uint64_t)f & FM_MASK48);
        st->ds = ds;
        st->dth = dth;
    } else {
        st->ds = 0;
        st->dth = 0;
    }
    /* 3. outer loop on k mod N == 0 */
    if (st->outer_count == 0u) {
        fm_outer(st);
        st->outer_count = cfg->inner_per_outer - 1u;
    } else {
        st->outer_count--;
    }
    if (!st->started) { /* k = 0: no velocity yet, output zero, skip 4-6 */
        st->started = true;
        st->u_r = 0;
        st->u_l = 0;
        st->saturated = false;
        if (bad) {
            return FM_BAD_INPUT;
        }
        return d->tick_events != 0u ? FM_OVERFLOW : FM_OK;
    }
    /* 4. ESO (|u_r|, |u_l| <= supply < 2^30, so the sums fit int32) */
    if (st->eso_started) {
        int32_t u1_prev = st->u_r + st->u_l;
        int32_t u2_prev = st->u_r - st->u_l;
        fm_eso_update(&st->eso_v, cfg, d, 0u, v, u1_prev, cfg->b0v_q24);
        fm_eso_update(&st->eso_w, cfg, d, 1u, w, u2_prev, cfg->b0w_q24);
    } else { /* k = 1 */
        st->eso_v.x1hat = v;
        st->eso_v.x2hat = 0;
        st->eso_w.x1hat = w;
        st->eso_w.x2hat = 0;
        st->eso_started = true;
    }
    /* 5. SMC */
    sat_prev = st->saturated;
    fm_smc_update(&st->smc_v, cfg, d, 0u, st->v_p, v, st->vdot_v, st->eso_v.x2hat, sat_prev, cfg->inv_b0v_q24);
    fm_smc_update(&st->smc_w, cfg, d, 1u, st->w_p, w, st->vdot_w, st->eso_w.x2hat, sat_prev, cfg->inv_b0w_q24);
    /* 6. wheel voltages, supply saturation (u1 +/- u2: |u| <= 2^39, int64) */
    lim = cfg->supply_q21;
    ur = q_rshift_rnd(st->smc_v.u + st->smc_w.u, 1);
    ul = q_rshift_rnd(st->smc_v.u - st->smc_w.u, 1);
    sat = ur > lim || ur < -(int64_t)lim || ul > lim || ul < -(int64_t)lim;
    st->u_r = q32_clamp(ur, lim);
    st->u_l = q32_clamp(ul, lim);
    st->saturated = sat;
    if (bad) {
        return FM_BAD_INPUT;
    }
    if (d->tick_events != 0u) {
        return FM_OVERFLOW;
    }
    return sat ? FM_SUPPLY_LIMIT : FM_OK;
}

fm_status_t fm_tick(fm_state_t *st, uint32_t enc_r, uint32_t enc_l, const fm_ref_t *ref)
{
    if (fm_outer_due(st)) {
        fm_set_reference(st, ref->x_r, ref->y_r, ref->th_r, ref->v_r, ref->w_r);
    }
    return fm_step(st, enc_r, enc_l);
}

uint32_t fm_sizeof_state(void)
{
    return (uint32_t)sizeof(fm_state_t);
}

uint32_t fm_sizeof_config(void)
{
    return (uint32_t)sizeof(fm_config_t);
}
