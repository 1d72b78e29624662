/* The parameter set (see fm_params.h). */
#include "fm_params.h"

#define W_MAX INT32_MAX
#define W_MIN INT32_MIN
#define MANT_LO 1073741824     /* 2^30: a scale's smallest mantissa */
#define ONE_Q30 1073741824     /* 2^30 */
#define VEL_HI 167772160       /* 10 in Q7.24 */
#define SUPPLY_HI 1071644672   /* 511 V in Q10.21 */

/* Per word: the bounds a single word can be checked against on its own (the ranges of
 * fm_config_check that concern one word; the cross-field ones wait for the commit). */
static const int32_t param_lo[FM_PARAM_COUNT] = {
    1, 1,                                       /* inner_per_outer, outer_hz */
    MANT_LO, 0, 0, MANT_LO, 0, 0,               /* kv, kw */
    MANT_LO, 0, 0, MANT_LO, 0, 0,               /* kds, kdth */
    0, W_MIN, 0, 0, 0, 1,                       /* d, alpha, k1, k2, k3, t */
    0, 0, 1, 1, 1,                              /* beta1, beta2 T, b0v, b0w, eso delta */
    MANT_LO, 0, 1,                              /* eso dinv */
    0, 0, 0, 1,                                 /* h1, h2, h3, smc delta */
    MANT_LO, 0, 1,                              /* smc dinv */
    0, 1, 1, 0, 0, 0, 0,                        /* ilim, 1/b0v, 1/b0w, supply, est_pll, pll a, b */
    MANT_LO, 0, 0, MANT_LO, 0, 0,               /* kv_est, kw_est */
    0, 0                                        /* bl, h3 / bl */
};
static const int32_t param_hi[FM_PARAM_COUNT] = {
    65535, W_MAX,
    W_MAX, 7, 62, W_MAX, 7, 62,
    W_MAX, 7, 62, W_MAX, 7, 62,
    ONE_Q30, W_MAX, W_MAX, W_MAX, W_MAX, ONE_Q30,
    W_MAX, W_MAX, W_MAX, W_MAX, VEL_HI,
    W_MAX, 0, 62,
    W_MAX, W_MAX, W_MAX, VEL_HI,
    W_MAX, 0, 62,
    W_MAX, W_MAX, W_MAX, SUPPLY_HI, 1, ONE_Q30, ONE_Q30,
    W_MAX, 7, 62, W_MAX, 7, 62,
    VEL_HI, W_MAX
};

static fm_scale_t scale_from(const int32_t *w)
{
    fm_scale_t k;
    k.mant = w[0];
    k.lsh = (uint8_t)((uint32_t)w[1] & 0xFFu); /* in range once the set passed its bounds */
    k.rsh = (uint8_t)((uint32_t)w[2] & 0xFFu);
    return k;
}

static void scale_to(int32_t *w, fm_scale_t k)
{
    w[0] = k.mant;
    w[1] = (int32_t)k.lsh;
    w[2] = (int32_t)k.rsh;
}

/* a uint32 field as its int32 bit pattern (no implementation-defined conversion) */
static int32_t word_of_u32(uint32_t u)
{
    uint32_t low = u & 0x7FFFFFFFu;
    int32_t w = (int32_t)low;
    if (u > 0x7FFFFFFFu) {
        w = w - INT32_MAX - 1;
    }
    return w;
}

void fm_config_from_words(fm_config_t *cfg, const int32_t *w)
{
    cfg->inner_per_outer = (uint32_t)w[0];
    cfg->outer_hz = w[1];
    cfg->kv = scale_from(&w[2]);
    cfg->kw = scale_from(&w[5]);
    cfg->kds = scale_from(&w[8]);
    cfg->kdth = scale_from(&w[11]);
    cfg->d_q30 = w[14];
    cfg->alpha_bam = (uint32_t)w[15];
    cfg->k1_q21 = w[16];
    cfg->k2_q21 = w[17];
    cfg->k3_q21 = w[18];
    cfg->t_q31 = w[19];
    cfg->beta1_q16 = w[20];
    cfg->beta2t_q21 = w[21];
    cfg->b0v_q24 = w[22];
    cfg->b0w_q24 = w[23];
    cfg->eso_delta_q24 = w[24];
    cfg->eso_dinv = scale_from(&w[25]);
    cfg->h1_q21 = w[28];
    cfg->h2_q21 = w[29];
    cfg->h3_q20 = w[30];
    cfg->smc_delta_q24 = w[31];
    cfg->smc_dinv = scale_from(&w[32]);
    cfg->ilim_q27 = w[35];
    cfg->inv_b0v_q24 = w[36];
    cfg->inv_b0w_q24 = w[37];
    cfg->supply_q21 = w[38];
    cfg->est_pll = w[39] != 0;
    cfg->pll_a_q30 = w[40];
    cfg->pll_b_q30 = w[41];
    cfg->kv_est = scale_from(&w[42]);
    cfg->kw_est = scale_from(&w[45]);
    cfg->bl_q24 = w[48];
    cfg->h3bl_q21 = w[49];
}

void fm_config_to_words(const fm_config_t *cfg, int32_t *w)
{
    w[0] = word_of_u32(cfg->inner_per_outer);
    w[1] = cfg->outer_hz;
    scale_to(&w[2], cfg->kv);
    scale_to(&w[5], cfg->kw);
    scale_to(&w[8], cfg->kds);
    scale_to(&w[11], cfg->kdth);
    w[14] = cfg->d_q30;
    w[15] = word_of_u32(cfg->alpha_bam);
    w[16] = cfg->k1_q21;
    w[17] = cfg->k2_q21;
    w[18] = cfg->k3_q21;
    w[19] = cfg->t_q31;
    w[20] = cfg->beta1_q16;
    w[21] = cfg->beta2t_q21;
    w[22] = cfg->b0v_q24;
    w[23] = cfg->b0w_q24;
    w[24] = cfg->eso_delta_q24;
    scale_to(&w[25], cfg->eso_dinv);
    w[28] = cfg->h1_q21;
    w[29] = cfg->h2_q21;
    w[30] = cfg->h3_q20;
    w[31] = cfg->smc_delta_q24;
    scale_to(&w[32], cfg->smc_dinv);
    w[35] = cfg->ilim_q27;
    w[36] = cfg->inv_b0v_q24;
    w[37] = cfg->inv_b0w_q24;
    w[38] = cfg->supply_q21;
    w[39] = cfg->est_pll ? 1 : 0;
    w[40] = cfg->pll_a_q30;
    w[41] = cfg->pll_b_q30;
    scale_to(&w[42], cfg->kv_est);
    scale_to(&w[45], cfg->kw_est);
    w[48] = cfg->bl_q24;
    w[49] = cfg->h3bl_q21;
}

uint32_t fm_params_crc(const int32_t *w, uint32_t n)
{
    uint32_t crc = 0xFFFFFFFFu;
    uint32_t i;
    /*@ loop unroll 0; */ /* Frama-C Eva: no unrolling, the CRC's value is never needed */
    for (i = 0u; i < n; i++) {
        uint32_t u = (uint32_t)w[i];
        uint32_t b;
        /*@ loop unroll 0; */
        for (b = 0u; b < 32u; b++) { /* bytes low first, each bit low first: reflected */
            crc = (((crc ^ (u >> b)) & 1u) != 0u) ? ((crc >> 1) ^ 0xEDB88320u) : (crc >> 1);
        }
    }
    return ~crc;
}

bool fm_param_bounds(uint32_t id, int32_t *lo, int32_t *hi)
{
    if (id >= FM_PARAM_COUNT) {
        return false;
    }
    *lo = param_lo[id];
    *hi = param_hi[id];
    return true;
}

void fm_params_init(fm_params_t *p, const fm_config_t *cfg)
{
    uint32_t i;
    fm_config_to_words(cfg, p->active);
    for (i = 0u; i < FM_PARAM_COUNT; i++) {
        p->staged[i] = p->active[i];
    }
    p->active_crc = fm_params_crc(p->active, FM_PARAM_COUNT);
}

fm_param_result_t fm_params_read(const fm_params_t *p, uint32_t id, bool staged, int32_t *value)
{
    if (id >= FM_PARAM_COUNT) {
        return FM_PARAM_UNKNOWN_ID;
    }
    *value = staged ? p->staged[id] : p->active[id];
    return FM_PARAM_OK;
}

fm_param_result_t fm_params_write(fm_params_t *p, uint32_t id, int32_t value)
{
    if (id >= FM_PARAM_COUNT) {
        return FM_PARAM_UNKNOWN_ID;
    }
    if ((value < param_lo[id]) || (value > param_hi[id])) {
        return FM_PARAM_OUT_OF_RANGE;
    }
    p->staged[id] = value;
    return FM_PARAM_OK;
}

void fm_params_discard(fm_params_t *p)
{
    uint32_t i;
    for (i = 0u; i < FM_PARAM_COUNT; i++) {
        p->staged[i] = p->active[i];
    }
}

fm_param_result_t fm_params_commit(fm_params_t *p, uint32_t set_crc, bool disabled, fm_config_t *cfg_out,
                                   fm_cfg_err_t *cfg_err)
{
    fm_config_t cfg;
    uint32_t crc;
    uint32_t i;
    *cfg_err = FM_CFG_OK;
    if (!disabled) {
        return FM_PARAM_NOT_DISABLED;
    }
    crc = fm_params_crc(p->staged, FM_PARAM_COUNT);
    if (crc != set_crc) {
        return FM_PARAM_CRC_MISMATCH;
    }
    fm_config_from_words(&cfg, p->staged);
    *cfg_err = fm_config_check(&cfg);
    if (*cfg_err != FM_CFG_OK) {
        return FM_PARAM_REFUSED;
    }
    for (i = 0u; i < FM_PARAM_COUNT; i++) {
        p->active[i] = p->staged[i];
    }
    p->active_crc = crc;
    *cfg_out = cfg;
    return FM_PARAM_OK;
}
