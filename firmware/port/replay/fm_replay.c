/* Test harness helpers (see fm_replay.h). */
#include "fm_replay.h"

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
