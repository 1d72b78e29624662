/* The reference stream (see fm_refstream.h). */
#include "fm_refstream.h"

#include "fm_qmath.h"
#include "fm_qtrig.h"

#define INV_2PI_Q48 44798133900177LL /* round(2^48 / (2 pi)) */
#define MMPS_Q44 17592186044LL       /* round(2^44 / 1000) */
#define VW_MAX_Q24 268435456         /* 2^28: 16 m/s, 16 rad/s */
#define ACCEL_Q24 16777216           /* 1 m/s^2 */
#define ALPHA_Q24 33554432           /* 2 rad/s^2 */
#define ALL_PARTS 0x1Fu
#define NO_TICK 0xFFFFFFFFu

#define TWO_POW32 4294967296LL

int fm_refstream_config(const fm_config_t *cfg, fm_refstream_cfg_t *out)
{
    int32_t hz = cfg->outer_hz;
    int rc = -1;
    if ((hz >= FM_REF_OUTER_HZ_MIN) && (hz <= FM_REF_OUTER_HZ_MAX)) {
        int64_t h = (int64_t)hz;
        out->inv16hz_q32 = (int32_t)((TWO_POW32 + (8 * h)) / (16 * h));
        out->th_step_q32 = (INV_2PI_Q48 + (128 * h)) / (256 * h);
        out->dsa_q30 = (int32_t)q_mul_rnd(cfg->d_q30, q30_sin(cfg->alpha_bam), 30u);
        out->dca_q30 = (int32_t)q_mul_rnd(cfg->d_q30, q30_cos(cfg->alpha_bam), 30u);
        out->dv_q24 = (ACCEL_Q24 + (hz / 2)) / hz;
        out->dw_q24 = (ALPHA_Q24 + (hz / 2)) / hz;
        rc = 0;
    }
    return rc;
}

static void free_slots(fm_refstream_t *rs)
{
    uint32_t i;
    for (i = 0u; i < FM_REF_SLOTS; i++) {
        rs->slot_j[i] = NO_TICK;
        rs->slot_mask[i] = 0u;
    }
}

void fm_ref_reset(fm_refstream_t *rs, const fm_refstream_cfg_t *cfg, int32_t x_q20, int32_t y_q20, uint32_t th_bam)
{
    rs->cfg = *cfg;
    free_slots(rs);
    rs->mode = (uint8_t)FM_REF_IDLE;
    rs->extrapolated = false;
    rs->x_r = x_q20;
    rs->y_r = y_q20;
    rs->th_r = th_bam;
    rs->v_r = 0;
    rs->w_r = 0;
    rs->v_set = 0;
    rs->w_set = 0;
    rs->vel_age = 0u;
    rs->missing = 0u;
    rs->missing_run = 0u;
    rs->late = 0u;
    rs->bad_part = 0u;
    rs->stops = 0u;
}

static int32_t clamp_vw(int64_t x)
{
    return (x < -(int64_t)VW_MAX_Q24) ? -VW_MAX_Q24 : ((x > (int64_t)VW_MAX_Q24) ? VW_MAX_Q24 : (int32_t)x);
}

static int32_t sat32(int64_t x)
{
    return (x < (int64_t)INT32_MIN) ? INT32_MIN : ((x > (int64_t)INT32_MAX) ? INT32_MAX : (int32_t)x);
}

/* x + clamp(target - x, -step, step); |x|, |target| <= 2^28, step > 0 */
static int32_t toward(int32_t x, int32_t target, int32_t step)
{
    int32_t d = target - x;
    if (d > step) {
        d = step;
    } else if (d < -step) {
        d = -step;
    } else {
        /* within one step: reach it */
    }
    return x + d;
}

bool fm_ref_part(fm_refstream_t *rs, uint32_t part, uint32_t stamp, int32_t value, uint32_t j_next)
{
    uint32_t d = (stamp - j_next) & (FM_REF_SLOTS - 1u);
    bool ok = false;
    if (part >= FM_REF_PARTS) {
        rs->bad_part++;
    } else if (d > FM_REF_EARLY_MAX) { /* names a tick before j_next */
        rs->late++;
    } else {
        uint32_t j = j_next + d;
        uint32_t i = j & (FM_REF_SLOTS - 1u);
        if (rs->slot_j[i] != j) {
            rs->slot_j[i] = j;
            rs->slot_mask[i] = 0u;
        }
        rs->slot_val[i][part] = value;
        rs->slot_mask[i] = (uint8_t)(rs->slot_mask[i] | (1u << part));
        ok = true;
    }
    return ok;
}

static void stop(fm_refstream_t *rs)
{
    rs->mode = (uint8_t)FM_REF_STOPPING;
    rs->stops++;
}

void fm_ref_velocity(fm_refstream_t *rs, int16_t v_mmps, int16_t w_mradps)
{
    free_slots(rs); /* the velocity stream replaces what the trajectory stream had queued */
    rs->v_set = clamp_vw(q_rshift_rnd((int64_t)v_mmps * MMPS_Q44, 20u));
    rs->w_set = clamp_vw(q_rshift_rnd((int64_t)w_mradps * MMPS_Q44, 20u));
    rs->vel_age = 0u;
    if ((rs->v_set == 0) && (rs->w_set == 0)) { /* a stop asked for */
        if ((rs->mode == (uint8_t)FM_REF_TRAJECTORY) || (rs->mode == (uint8_t)FM_REF_VELOCITY)) {
            stop(rs);
        }
    } else if (rs->mode != (uint8_t)FM_REF_VELOCITY) {
        rs->mode = (uint8_t)FM_REF_VELOCITY;
        rs->missing_run = 0u;
    } else {
        /* already in velocity mode: the new setpoint only */
    }
}

bool fm_ref_has_sample(const fm_refstream_t *rs, uint32_t j)
{
    uint32_t i = j & (FM_REF_SLOTS - 1u);
    return (rs->slot_j[i] == j) && (rs->slot_mask[i] == ALL_PARTS);
}

/* The reference robot one outer period on at (v_r, w_r): forward Euler. */
static void advance(fm_refstream_t *rs)
{
    const fm_refstream_cfg_t *c = &rs->cfg;
    int32_t ce = q30_cos(rs->th_r);
    int32_t se = q30_sin(rs->th_r);
    int32_t q = rs->v_r - (int32_t)q_mul_rnd(rs->w_r, c->dsa_q30, 30u);
    int32_t wd = (int32_t)q_mul_rnd(rs->w_r, c->dca_q30, 30u);
    int32_t xd = (int32_t)q_mul_rnd(q, ce, 30u) - (int32_t)q_mul_rnd(wd, se, 30u);
    int32_t yd = (int32_t)q_mul_rnd(q, se, 30u) + (int32_t)q_mul_rnd(wd, ce, 30u);
    rs->x_r = sat32((int64_t)rs->x_r + q_mul_rnd(xd, c->inv16hz_q32, 32u));
    rs->y_r = sat32((int64_t)rs->y_r + q_mul_rnd(yd, c->inv16hz_q32, 32u));
    /* |w_r| <= 2^28, th_step < 2^35 (outer_hz >= 10): the product fits int64 */
    rs->th_r += (uint32_t)(int32_t)q_rshift_rnd((int64_t)rs->w_r * c->th_step_q32, 32u);
}

static void ramp(fm_refstream_t *rs, int32_t v_target, int32_t w_target)
{
    rs->v_r = toward(rs->v_r, v_target, rs->cfg.dv_q24);
    rs->w_r = toward(rs->w_r, w_target, rs->cfg.dw_q24);
}

void fm_ref_next(fm_refstream_t *rs, uint32_t j, fm_ref_t *out)
{
    uint32_t i = j & (FM_REF_SLOTS - 1u);
    rs->extrapolated = false;
    if ((rs->slot_j[i] == j) && (rs->slot_mask[i] == ALL_PARTS)) {
        const int32_t *v = rs->slot_val[i];
        rs->x_r = v[0];
        rs->y_r = v[1];
        rs->th_r = (uint32_t)v[2];
        rs->v_r = clamp_vw(v[3]);
        rs->w_r = clamp_vw(v[4]);
        rs->mode = (uint8_t)FM_REF_TRAJECTORY;
        rs->missing_run = 0u;
    } else if (rs->mode == (uint8_t)FM_REF_TRAJECTORY) {
        rs->missing++;
        rs->missing_run++;
        rs->extrapolated = true;
        advance(rs);
        if (rs->missing_run >= FM_REF_TIMEOUT_TICKS) {
            stop(rs);
        }
    } else if (rs->mode == (uint8_t)FM_REF_VELOCITY) {
        advance(rs);
        rs->vel_age++;
        if (rs->vel_age > FM_VEL_TIMEOUT_TICKS) {
            stop(rs);
            ramp(rs, 0, 0);
        } else {
            ramp(rs, rs->v_set, rs->w_set);
        }
    } else if (rs->mode == (uint8_t)FM_REF_STOPPING) {
        advance(rs);
        ramp(rs, 0, 0);
        if ((rs->v_r == 0) && (rs->w_r == 0)) {
            rs->mode = (uint8_t)FM_REF_IDLE;
        }
    } else {
        /* IDLE: the reference holds its pose */
    }
    rs->slot_j[i] = NO_TICK; /* taken, incomplete or stale: free */
    rs->slot_mask[i] = 0u;
    out->x_r = rs->x_r;
    out->y_r = rs->y_r;
    out->th_r = rs->th_r;
    out->v_r = rs->v_r;
    out->w_r = rs->w_r;
}

uint32_t fm_sizeof_refstream(void)
{
    return (uint32_t)sizeof(fm_refstream_t);
}
