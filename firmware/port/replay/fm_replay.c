/* Test harness helpers (see fm_replay.h). */
#include "fm_replay.h"

static fm_scale_t scale_from(const int32_t *w)
{
    fm_scale_t k;
    k.mant = w[0];
    k.lsh = (uint8_t)w[1];
    k.rsh = (uint8_t)w[2];
    return k;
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

static int64_t *put_eso(int64_t *o, const fm_eso_t *e)
{
    *o++ = e->x1hat;
    *o++ = e->x2hat;
    *o++ = e->e1;
    *o++ = e->acc;
    *o++ = e->fal;
    return o;
}

static int64_t *put_smc(int64_t *o, const fm_smc_t *s)
{
    *o++ = s->integ;
    *o++ = s->eps;
    *o++ = s->fal;
    *o++ = s->s;
    *o++ = s->acc;
    *o++ = s->u;
    return o;
}

void fm_state_words(const fm_state_t *st, int64_t *out)
{
    int64_t *o = out;
    uint32_t i;
    o = put_eso(o, &st->eso_v);
    o = put_eso(o, &st->eso_w);
    o = put_smc(o, &st->smc_v);
    o = put_smc(o, &st->smc_w);
    *o++ = st->pll_r.q;
    *o++ = st->pll_r.om;
    *o++ = st->pll_r.ticks;
    *o++ = st->pll_l.q;
    *o++ = st->pll_l.om;
    *o++ = st->pll_l.ticks;
    *o++ = st->x_o;
    *o++ = st->y_o;
    *o++ = st->th_frac;
    *o++ = st->dth;
    *o++ = st->turns;
    *o++ = st->dc_r;
    *o++ = st->dc_l;
    *o++ = st->ds;
    *o++ = st->v_meas;
    *o++ = st->w_meas;
    *o++ = st->x_com;
    *o++ = st->y_com;
    *o++ = st->x_r;
    *o++ = st->y_r;
    *o++ = st->v_r;
    *o++ = st->w_r;
    *o++ = st->dx_ref;
    *o++ = st->dy_ref;
    *o++ = st->e_x;
    *o++ = st->e_y;
    *o++ = st->e_th;
    *o++ = st->ex_t;
    *o++ = st->ey_t;
    *o++ = st->k2_vr;
    *o++ = st->k3_vr;
    *o++ = st->v_p;
    *o++ = st->w_p;
    *o++ = st->vdot_v;
    *o++ = st->vdot_w;
    *o++ = st->u_r;
    *o++ = st->u_l;
    *o++ = st->om_sum;
    *o++ = st->om_diff;
    *o++ = st->prev_r;
    *o++ = st->prev_l;
    *o++ = st->th_bam;
    *o++ = st->th_r_bam;
    *o++ = st->outer_count;
    *o++ = st->vp_valid;
    *o++ = st->saturated;
    *o++ = st->started;
    *o++ = st->eso_started;
    for (i = 0u; i < (uint32_t)FM_SIG_COUNT; i++) {
        *o++ = st->diag.counts[i];
    }
    *o = st->diag.total;
}

uint64_t fm_words_digest(const int64_t *w, uint32_t n)
{
    uint64_t h = 0xcbf29ce484222325ull;
    uint32_t i;
    for (i = 0u; i < n; i++) {
        h = (h ^ (uint64_t)w[i]) * 0x100000001b3ull;
    }
    return h;
}
