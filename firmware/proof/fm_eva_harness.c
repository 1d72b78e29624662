/* fm_eva_harness.c: the entry point of Frama-C Eva's proof that the controller's integer
 * code has no runtime error (firmware/eva.py runs it; docs/FIRMWARE.md, "Eva"). Never
 * compiled by gcc: only Frama-C reads it (__fc_builtin.h is Frama-C's own header).
 *
 * One abstract run covers every configuration the quantizer can produce, every start pose
 * and count, and FM_EVA_TICKS ticks with any encoder words and any reference sample:
 *   config (firmware_model.config.quantize_config; each field independently, a superset):
 *     inner_per_outer [1, 2^32 - 1]     outer_hz [1, INT32_MAX]
 *     kv kw kds kdth kv_est kw_est      mant [2^30, 2^31 - 1], lsh [0, 7], rsh [0, 62]
 *     eso_dinv smc_dinv                 mant [2^30, 2^31 - 1], lsh 0, rsh [16, 28]
 *                                       (delta in [1e-4, 10] gives rsh 16 .. 28)
 *     eso_delta_q24 smc_delta_q24       [1678, 167772160]  (round(2^24 [1e-4, 10]))
 *     bl_q24                            [0, 167772160]
 *     d_q30 pll_a_q30 pll_b_q30         [0, 2^30]
 *     t_q31                             [1, 2^30]          (T = 1/inner_hz, inner_hz >= 2)
 *     supply_q21                        [0, 511 2^21]
 *     alpha_bam                         any uint32;        est_pll: both
 *     k1 k2 k3 h1 h2 h3 h3bl beta1 beta2t ilim b0v b0w inv_b0v inv_b0w   [0, INT32_MAX]
 *   fm_reset: x0, y0, th0_turns any int32, th0_frac48 any int64, enc_r0, enc_l0 any uint32
 *   each tick: enc_r, enc_l any uint32 (the C masks non-uint24 words), each fm_ref_t field
 *     over its whole int32 / uint32 range, drawn afresh every tick.
 * The tick loop is unrolled (no widening across ticks): FM_EVA_TICKS (-D, default 24) is
 * more than one outer period of the paper's configuration (inner_per_outer + 2 = 12), and
 * each tick may be an outer or an inner one (outer_count is abstract after the first).
 * Then the public primitives that the tick does not reach over their whole input range:
 * isqrt_u64 (any uint64), q29_root4_q24 (its contract's range), q30_sin / q30_cos.
 *
 * A second entry point, eva_params_main (firmware/eva.py target "params", frama-c -main),
 * covers the parameter service (fm_params.c) as CAN requests drive it: fm_params_init from
 * the configuration above, FM_EVA_PARAM_REQUESTS (default 6) requests, each any of read /
 * write / discard / commit with every argument over its whole range, then the configuration
 * the last successful commit returned bound with fm_init and FM_EVA_PARAM_TICKS (default 4)
 * ticks with it (see its comment). */
#include <stdbool.h>
#include <stdint.h>

#include "__fc_builtin.h"
#include "fm_controller.h"
#include "fm_params.h"
#include "fm_qsqrt.h"
#include "fm_refstream.h"
#include "fm_qtrig.h"

#ifndef FM_EVA_TICKS
#define FM_EVA_TICKS 24
#endif
#ifndef FM_EVA_PARAM_REQUESTS
#define FM_EVA_PARAM_REQUESTS 6
#endif
#ifndef FM_EVA_PARAM_TICKS
#define FM_EVA_PARAM_TICKS 4
#endif

static int32_t eva_any_i32(int32_t lo, int32_t hi)
{
    return (int32_t)Frama_C_interval(lo, hi);
}

static uint32_t eva_any_u32(void)
{
    return (uint32_t)Frama_C_unsigned_int_interval(0u, UINT32_MAX);
}

/* A scale constant as firmware_model.config.make_scale can normalise it (lsh and rsh
 * drawn independently: q_scale_apply ignores lsh when rsh != 0, so this is no narrower). */
static fm_scale_t eva_any_scale(int lsh_max, int rsh_min, int rsh_max)
{
    fm_scale_t k;
    k.mant = eva_any_i32(0x40000000, INT32_MAX);
    k.lsh = (uint8_t)Frama_C_interval(0, lsh_max);
    k.rsh = (uint8_t)Frama_C_interval(rsh_min, rsh_max);
    return k;
}

/* Every configuration the quantizer can produce (the ranges in the header). */
static void eva_any_config(fm_config_t *c)
{
    c->inner_per_outer = (uint32_t)Frama_C_unsigned_int_interval(1u, UINT32_MAX);
    c->outer_hz = eva_any_i32(1, INT32_MAX);
    c->kv = eva_any_scale(7, 0, 62);
    c->kw = eva_any_scale(7, 0, 62);
    c->kds = eva_any_scale(7, 0, 62);
    c->kdth = eva_any_scale(7, 0, 62);
    c->d_q30 = eva_any_i32(0, 0x40000000);
    c->alpha_bam = eva_any_u32();
    c->k1_q21 = eva_any_i32(0, INT32_MAX);
    c->k2_q21 = eva_any_i32(0, INT32_MAX);
    c->k3_q21 = eva_any_i32(0, INT32_MAX);
    c->t_q31 = eva_any_i32(1, 0x40000000);
    c->beta1_q16 = eva_any_i32(0, INT32_MAX);
    c->beta2t_q21 = eva_any_i32(0, INT32_MAX);
    c->b0v_q24 = eva_any_i32(0, INT32_MAX);
    c->b0w_q24 = eva_any_i32(0, INT32_MAX);
    c->eso_delta_q24 = eva_any_i32(1678, 167772160);
    c->eso_dinv = eva_any_scale(0, 16, 28);
    c->h1_q21 = eva_any_i32(0, INT32_MAX);
    c->h2_q21 = eva_any_i32(0, INT32_MAX);
    c->h3_q20 = eva_any_i32(0, INT32_MAX);
    c->smc_delta_q24 = eva_any_i32(1678, 167772160);
    c->smc_dinv = eva_any_scale(0, 16, 28);
    c->ilim_q27 = eva_any_i32(0, INT32_MAX);
    c->inv_b0v_q24 = eva_any_i32(0, INT32_MAX);
    c->inv_b0w_q24 = eva_any_i32(0, INT32_MAX);
    c->supply_q21 = eva_any_i32(0, 511 * (1 << 21));
    c->est_pll = Frama_C_interval(0, 1) != 0;
    c->pll_a_q30 = eva_any_i32(0, 0x40000000);
    c->pll_b_q30 = eva_any_i32(0, 0x40000000);
    c->kv_est = eva_any_scale(7, 0, 62);
    c->kw_est = eva_any_scale(7, 0, 62);
    c->bl_q24 = eva_any_i32(0, 167772160);
    c->h3bl_q21 = eva_any_i32(0, INT32_MAX);
}

static void eva_any_ticks(fm_state_t *st, int n)
{
    fm_ref_t ref;
    int k;
    fm_reset(st, eva_any_i32(INT32_MIN, INT32_MAX), eva_any_i32(INT32_MIN, INT32_MAX),
             (int64_t)Frama_C_long_long_interval(INT64_MIN, INT64_MAX), eva_any_i32(INT32_MIN, INT32_MAX),
             eva_any_u32(), eva_any_u32());
    /*@ loop unroll FM_EVA_TICKS; */
    for (k = 0; k < n; k++) {
        ref.x_r = eva_any_i32(INT32_MIN, INT32_MAX);
        ref.y_r = eva_any_i32(INT32_MIN, INT32_MAX);
        ref.th_r = eva_any_u32();
        ref.v_r = eva_any_i32(INT32_MIN, INT32_MAX);
        ref.w_r = eva_any_i32(INT32_MIN, INT32_MAX);
        (void)fm_tick(st, eva_any_u32(), eva_any_u32(), &ref);
    }
}

/* The parameter service (fm_params.h) as CAN requests drive it: init from cfg0, then
 * FM_EVA_PARAM_REQUESTS requests, each any of read / write / discard / commit with every
 * argument over its whole range (id any uint32, value any int32, staged and disabled both,
 * set_crc any uint32); then, if a commit succeeded, its configuration bound with fm_init
 * and FM_EVA_PARAM_TICKS ticks with it. A write's id is split by value below 50 (a
 * partition, not a narrowing: the ids >= 50 take the other branch), so that each word
 * keeps its own bounds. The partition on `have` keeps "nothing committed" apart from
 * "cfg holds a committed configuration". */
int eva_params_main(void)
{
    static fm_params_t p;
    static fm_config_t committed;
    static fm_state_t st;
    fm_config_t cand;
    fm_cfg_err_t err;
    int32_t value;
    int have = 0;
    int k;
    fm_config_t cfg0;
    eva_any_config(&cfg0);
    committed = cfg0;
    fm_params_init(&p, &cfg0);
    /*@ loop unroll FM_EVA_PARAM_REQUESTS; */
    for (k = 0; k < FM_EVA_PARAM_REQUESTS; k++) {
        int op = Frama_C_interval(0, 3);
        uint32_t id = eva_any_u32();
        if (op == 0) {
            (void)fm_params_read(&p, id, Frama_C_interval(0, 1) != 0, &value);
        } else if (op == 1) {
            int32_t v = eva_any_i32(INT32_MIN, INT32_MAX);
            if (id < FM_PARAM_COUNT) {
                //@ split id;
                (void)fm_params_write(&p, id, v);
                //@ merge id;
            } else {
                (void)fm_params_write(&p, id, v);
            }
        } else if (op == 2) {
            fm_params_discard(&p);
        } else {
            if (fm_params_commit(&p, eva_any_u32(), Frama_C_interval(0, 1) != 0, &cand, &err) == FM_PARAM_OK) {
                committed = cand;
                have = 1;
            }
        }
        //@ split have;
    }
    if ((have != 0) && (fm_init(&st, &committed) == FM_CFG_OK)) {
        eva_any_ticks(&st, FM_EVA_PARAM_TICKS);
    }
    {
        int32_t lo;
        int32_t hi;
        (void)fm_param_bounds(eva_any_u32(), &lo, &hi);
    }
    return 0;
}

int main(void)
{
    fm_config_t cfg;
    fm_state_t st;
    fm_ref_t ref;
    int k;
    eva_any_config(&cfg);
    (void)fm_init(&st, &cfg);
    fm_reset(&st, eva_any_i32(INT32_MIN, INT32_MAX), eva_any_i32(INT32_MIN, INT32_MAX),
             (int64_t)Frama_C_long_long_interval(INT64_MIN, INT64_MAX), eva_any_i32(INT32_MIN, INT32_MAX),
             eva_any_u32(), eva_any_u32());
    /*@ loop unroll FM_EVA_TICKS; */
    for (k = 0; k < FM_EVA_TICKS; k++) {
        ref.x_r = eva_any_i32(INT32_MIN, INT32_MAX);
        ref.y_r = eva_any_i32(INT32_MIN, INT32_MAX);
        ref.th_r = eva_any_u32();
        ref.v_r = eva_any_i32(INT32_MIN, INT32_MAX);
        ref.w_r = eva_any_i32(INT32_MIN, INT32_MAX);
        (void)fm_tick(&st, eva_any_u32(), eva_any_u32(), &ref);
    }

    (void)isqrt_u64((uint64_t)Frama_C_unsigned_long_long_interval(0u, UINT64_MAX));
    (void)q29_root4_q24((uint32_t)Frama_C_unsigned_int_interval(0u, (uint32_t)INT32_MAX));
    (void)q30_sin(eva_any_u32());
    (void)q30_cos(eva_any_u32());
    (void)fm_sizeof_state();
    (void)fm_sizeof_config();
    return 0;
}

/* A third entry point, eva_refstream_main (firmware/eva.py target "refstream", frama-c
 * -main): the reference stream (fm_refstream.c) as the host link drives it: the constants
 * of any configuration (refused outside 10..10000 Hz), a reset at any pose, then
 * FM_EVA_REF_OPS operations, each any of a RefSample part (any part number, stamp, word and
 * next tick), a VelocitySetpoint (any int16 pair) or an outer tick (any index). */
#ifndef FM_EVA_REF_OPS
#define FM_EVA_REF_OPS 12
#endif

int eva_refstream_main(void)
{
    static fm_refstream_t rs;
    fm_refstream_cfg_t rc;
    fm_config_t cfg;
    fm_ref_t out;
    int k;
    eva_any_config(&cfg);
    if (fm_refstream_config(&cfg, &rc) != 0) {
        return 0;
    }
    fm_ref_reset(&rs, &rc, eva_any_i32(INT32_MIN, INT32_MAX), eva_any_i32(INT32_MIN, INT32_MAX), eva_any_u32());
    /*@ loop unroll FM_EVA_REF_OPS; */
    for (k = 0; k < FM_EVA_REF_OPS; k++) {
        int op = Frama_C_interval(0, 2);
        if (op == 0) {
            (void)fm_ref_part(&rs, eva_any_u32(), eva_any_u32(), eva_any_i32(INT32_MIN, INT32_MAX), eva_any_u32());
        } else if (op == 1) {
            fm_ref_velocity(&rs, (int16_t)Frama_C_interval(INT16_MIN, INT16_MAX),
                            (int16_t)Frama_C_interval(INT16_MIN, INT16_MAX));
        } else {
            uint32_t j = eva_any_u32();
            (void)fm_ref_has_sample(&rs, j);
            fm_ref_next(&rs, j, &out);
        }
    }
    (void)fm_sizeof_refstream();
    return 0;
}
