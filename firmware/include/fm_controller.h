/* fm_controller.h: the controller's per-tick sequence of docs/ALGORITHM.md, integer only
 * (C twin of firmware_model/controller.py; every name mirrors the model's).
 *
 * Use: fill an fm_config_t (generated from the float parameters by
 * firmware_model.config.quantize_config), fm_init() a caller-owned fm_state_t once,
 * fm_reset() it from the start pose and the current counts, then call fm_tick() once per
 * inner tick with the counts and the current reference sample. No heap, no floating point,
 * no static state (several controllers can run side by side), no C library: only the
 * compiler's own <stdint.h> and <stdbool.h>.
 *
 * Rounding everywhere: half up. Saturation: q32_sat, counted per signal in st->diag. */
#ifndef FM_CONTROLLER_H
#define FM_CONTROLLER_H

#include <stdbool.h>
#include <stdint.h>

#include "fm_qformats.h"
#include "fm_qmath.h"

/* Result of one step, the most severe condition of the tick. The values equal the
 * model's Status (firmware_model.controller.Status), so both report the same numbers;
 * 0 is OK, and the others are conditions, not failures of the call. */
typedef enum {
    FM_OK = 0,           /* normal tick */
    FM_SUPPLY_LIMIT = 1, /* a wheel voltage was clamped to +/- supply (designed behaviour) */
    FM_OVERFLOW = 2,     /* some signal left its Q format and was saturated (see diag.counts) */
    FM_BAD_INPUT = 3,    /* an encoder count was not a uint24; it was masked to 24 bits */
    FM_BAD_CONFIG = 4    /* the bound configuration failed fm_config_check: 0 V out, no law run */
} fm_status_t;

/* The integer configuration (Python: firmware_model.config.FixedConfig), field by field. */
typedef struct {
    uint32_t inner_per_outer; /* N = inner_hz / outer_hz, >= 1 */
    int32_t outer_hz;         /* [Hz] */
    fm_scale_t kv;            /* (dc_r + dc_l) -> v, Q7.24 */
    fm_scale_t kw;            /* (dc_r - dc_l) -> w, Q7.24 */
    fm_scale_t kds;           /* (dc_r + dc_l) -> ds, Q-1.32 m */
    fm_scale_t kdth;          /* (dc_r - dc_l) -> dth, 2^-48 turn */
    q1_30_t d_q30;            /* load offset d [m], [0, 1] */
    bam32_t alpha_bam;        /* load angle alpha */
    q10_21_t k1_q21;
    q10_21_t k2_q21;
    q10_21_t k3_q21;
    q0_31_t t_q31;        /* T [s] */
    q15_16_t beta1_q16;   /* [1/s] */
    q10_21_t beta2t_q21;  /* beta2 T [1/s] */
    int32_t b0v_q24;      /* Q7.24 b01 [(m/s^2)/V] */
    int32_t b0w_q24;      /* Q7.24 b02 [(rad/s^2)/V] */
    q7_24_t eso_delta_q24;
    fm_scale_t eso_dinv;  /* delta^(sigma-1) 2^5 (lsh = 0) */
    q10_21_t h1_q21;
    q10_21_t h2_q21;
    q11_20_t h3_q20;
    q7_24_t smc_delta_q24;
    fm_scale_t smc_dinv;
    q4_27_t ilim_q27;     /* SMC integral limit */
    int32_t inv_b0v_q24;  /* Q7.24 1/b01 */
    int32_t inv_b0w_q24;  /* Q7.24 1/b02 */
    q10_21_t supply_q21;  /* [V], [0, 511] */
    bool est_pll;         /* wheel-speed estimator: PLL (true) or the count difference */
    q1_30_t pll_a_q30;    /* a = kp T = 2 bw T (<= 1) */
    q1_30_t pll_b_q30;    /* b = ki T^2 = (bw T)^2 */
    fm_scale_t kv_est;    /* (om_r + om_l) Q15.16 counts/tick -> v, Q7.24 */
    fm_scale_t kw_est;    /* (om_r - om_l) Q15.16 counts/tick -> w, Q7.24 */
    /* switching term: bl_q24 = 0 is h3 sgn(s); otherwise the boundary layer phi = bl_q24
     * (Q7.24) and h3 / phi = h3bl_q21 (Q10.21): (h3 / phi) clamp(s, -phi, phi) */
    q7_24_t bl_q24;
    q10_21_t h3bl_q21;
} fm_config_t;

/* ESO state of one channel: x1hat Q7.24, x2hat Q11.20; e1 Q7.24, acc Q11.20, fal Q2.29
 * are the last tick's intermediates (kept for telemetry and the range counters). */
typedef struct {
    q7_24_t x1hat;
    q11_20_t x2hat;
    q7_24_t e1;
    q11_20_t acc;
    q2_29_t fal;
} fm_eso_t;

/* Sliding-mode state of one channel: integ Q4.27; eps Q7.24, fal Q2.29, s Q7.24,
 * acc Q11.20; u int64 Q.21 [V] (unclamped). */
typedef struct {
    q4_27_t integ;
    q7_24_t eps;
    q2_29_t fal;
    q7_24_t s;
    q11_20_t acc;
    int64_t u;
} fm_smc_t;

/* One wheel's speed estimator (PLL on the unwrapped wheel angle): q Q15.16 [counts], the
 * angle estimate minus the centre of the latest count (bounded: no count, no wrap enters
 * it); om Q15.16 [counts/tick], the speed; ticks 0, 1, then 2 (seeding). */
typedef struct {
    q15_16_t q;
    q15_16_t om;
    uint8_t ticks;
} fm_pll_t;

/* The reference sample of one outer tick: COM pose and velocities. */
typedef struct {
    q11_20_t x_r;  /* [m] */
    q11_20_t y_r;  /* [m] */
    bam32_t th_r;  /* heading */
    q7_24_t v_r;   /* [m/s] */
    q7_24_t w_r;   /* [rad/s] */
} fm_ref_t;

/* The whole firmware state (Python: FmController's slots). Heading = turns + th_frac 2^-48
 * turns, th_frac in [0, 2^48) between ticks; it is int64 (signed) so that the floor shift
 * th_frac >> 48 of a negative intermediate gives the turn carry -1. */
typedef struct {
    const fm_config_t *cfg;
    fm_diag_t diag;
    fm_eso_t eso_v;
    fm_eso_t eso_w;
    fm_smc_t smc_v;
    fm_smc_t smc_w;
    fm_pll_t pll_r;    /* wheel-speed estimators */
    fm_pll_t pll_l;
    q31_32_t x_o;      /* axle midpoint [m] */
    q31_32_t y_o;
    int64_t th_frac;   /* 2^-48 turn, [0, 2^48) */
    int64_t dth;       /* last heading increment, 2^-48 turn */
    int32_t turns;     /* saturates (SIG_TURNS), never wraps */
    int32_t dc_r;      /* count differences of the last tick */
    int32_t dc_l;
    int32_t ds;        /* Q-1.32 [m] */
    q7_24_t v_meas;
    q7_24_t w_meas;
    q11_20_t x_com;
    q11_20_t y_com;
    q11_20_t x_r;
    q11_20_t y_r;
    q7_24_t v_r;
    q7_24_t w_r;
    q11_20_t dx_ref;
    q11_20_t dy_ref;
    q7_24_t e_x;
    q7_24_t e_y;
    int32_t e_th;      /* signed BAM32 in [-pi, pi) */
    q7_24_t ex_t;
    q7_24_t ey_t;
    q7_24_t k2_vr;
    q7_24_t k3_vr;
    q7_24_t v_p;
    q7_24_t w_p;
    q11_20_t vdot_v;
    q11_20_t vdot_w;
    q10_21_t u_r;      /* output: right wheel voltage [V] */
    q10_21_t u_l;      /* output: left wheel voltage [V] */
    q15_16_t om_sum;   /* pll_r.om + pll_l.om [counts/tick] (saturated) */
    q15_16_t om_diff;  /* pll_r.om - pll_l.om */
    uint32_t prev_r;   /* uint24 counts of the last tick */
    uint32_t prev_l;
    bam32_t th_bam;    /* heading rounded to BAM32 */
    bam32_t th_r_bam;
    uint32_t outer_count; /* inner ticks until the next outer tick */
    bool vp_valid;
    bool saturated;
    bool started;
    bool eso_started;
    uint8_t cfg_err;   /* fm_config_check of cfg at fm_init (fm_cfg_err_t); non-zero: fm_step idles */
} fm_state_t;

/* fm_config_check's verdict: FM_CFG_OK, or the first field (in struct order) outside the
 * range the integer code is defined for (Python: firmware_model.config.CONFIG_CHECKS, same
 * numbers; docs/FIRMWARE.md lists each range). */
typedef enum {
    FM_CFG_OK = 0,
    FM_CFG_INNER_PER_OUTER = 1, /* [1, 65535] */
    FM_CFG_OUTER_HZ = 2,        /* >= 1 */
    FM_CFG_KV = 3,              /* scale: mant [2^30, 2^31), lsh <= 7, rsh <= 62, not both */
    FM_CFG_KW = 4,
    FM_CFG_KDS = 5,
    FM_CFG_KDTH = 6,
    FM_CFG_D_Q30 = 7,           /* [0, 2^30] (d in [0, 1] m) */
    FM_CFG_K1_Q21 = 8,          /* >= 0 */
    FM_CFG_K2_Q21 = 9,
    FM_CFG_K3_Q21 = 10,
    FM_CFG_T_Q31 = 11,          /* round(2^31 / P), P = inner_per_outer outer_hz in [2, 2^31] */
    FM_CFG_BETA1_Q16 = 12,      /* >= 0 */
    FM_CFG_BETA2T_Q21 = 13,
    FM_CFG_B0V_Q24 = 14,        /* >= 1 */
    FM_CFG_B0W_Q24 = 15,
    FM_CFG_ESO_DELTA_Q24 = 16,  /* [1, 10 2^24] */
    FM_CFG_ESO_DINV = 17,       /* scale with lsh = 0, rsh in [1, 62] */
    FM_CFG_H1_Q21 = 18,         /* >= 0 */
    FM_CFG_H2_Q21 = 19,
    FM_CFG_H3_Q20 = 20,
    FM_CFG_SMC_DELTA_Q24 = 21,
    FM_CFG_SMC_DINV = 22,
    FM_CFG_ILIM_Q27 = 23,       /* >= 0 */
    FM_CFG_INV_B0V_Q24 = 24,    /* >= 1, b0v inv_b0v within 2^48 (1 +- 1/32) */
    FM_CFG_INV_B0W_Q24 = 25,
    FM_CFG_SUPPLY_Q21 = 26,     /* [0, 511 2^21] */
    FM_CFG_PLL_A_Q30 = 27,      /* [0, 2^30], >= 1 with est_pll */
    FM_CFG_PLL_B_Q30 = 28,
    FM_CFG_KV_EST = 29,         /* scale, as kv */
    FM_CFG_KW_EST = 30,
    FM_CFG_BL_Q24 = 31,         /* [0, 10 2^24] */
    FM_CFG_H3BL_Q21 = 32        /* >= 0 */
} fm_cfg_err_t;

/* Range-check every field of cfg (pure; no state). A configuration that fails would make
 * an undefined shift (a scale's rsh = 0 where the code rounds by rsh - 1), stall the
 * outer loop (inner_per_outer = 0) or run a law with a sign or a time step it was not
 * designed for. fm_init calls it; a parameter commit must too. */
fm_cfg_err_t fm_config_check(const fm_config_t *cfg);

/* x1hat = x2hat = 0 and the intermediates (the model's EsoChannel.reset). */
void fm_eso_reset(fm_eso_t *ch);

/* I = 0 and the intermediates (the model's SmcChannel.reset). */
void fm_smc_reset(fm_smc_t *ch);

/* At the centre of the current count, at rest, not seeded (the model's PllChannel.reset). */
void fm_pll_reset(fm_pll_t *ch);

/* Zero every saturation counter (the model's Diag.reset). */
void fm_diag_reset(fm_diag_t *d);

/* Bind a state to its configuration (kept by pointer: cfg must outlive st), check it
 * (fm_config_check, kept in st->cfg_err) and reset the state to the origin with zero
 * counts. Returns the check's verdict: with anything but FM_CFG_OK every fm_step puts out
 * 0 V and returns FM_BAD_CONFIG (the motors stay off; the caller reports the code). */
fm_cfg_err_t fm_init(fm_state_t *st, const fm_config_t *cfg);

/* Start from the COM pose x0, y0 (Q11.20 [m]), theta0 = th0_turns + th0_frac48 2^-48 turn
 * (th0_frac48 is taken modulo 2^48) and the current counts (taken modulo 2^24). Odometry
 * starts at the axle midpoint x_o = x0 - d cos(theta0 + alpha), likewise y_o. */
void fm_reset(fm_state_t *st, int32_t x0, int32_t y0, int64_t th0_frac48, int32_t th0_turns,
              uint32_t enc_r0, uint32_t enc_l0);

/* True when the next step is an outer tick (k mod N == 0) and reads the reference. */
static inline bool fm_outer_due(const fm_state_t *st)
{
    return st->outer_count == 0u;
}

/* Latch the reference sample for the next outer tick: x_r, y_r Q11.20 [m], th_r BAM32,
 * v_r, w_r Q7.24. */
void fm_set_reference(fm_state_t *st, int32_t x_r, int32_t y_r, uint32_t th_r, int32_t v_r, int32_t w_r);

/* COM pose from the odometry into st->x_com, y_com (Q11.20) and st->th_bam. */
void fm_update_com_pose(fm_state_t *st);

/* One inner tick (docs/ALGORITHM.md steps 1-6): uint24 counts in (a wider value is
 * masked and reported as FM_BAD_INPUT), wrap-safe count differences, the wheel-speed
 * estimate (PLL when cfg->est_pll, else the difference itself), outputs in st->u_r,
 * st->u_l (Q10.21 [V]). Never fails; the status is the most severe condition of the tick. */
fm_status_t fm_step(fm_state_t *st, uint32_t enc_r, uint32_t enc_l);

/* The entry point per tick: latch *ref when an outer tick is due, then fm_step. */
fm_status_t fm_tick(fm_state_t *st, uint32_t enc_r, uint32_t enc_l, const fm_ref_t *ref);

/* A Q10.21 voltage as the wire's int16 millivolts: u 1000 2^-21 rounded half away from
 * zero (the protocol's rounding, protocol.codec.mv_from_volts, which gives the same
 * integer for every Q10.21 word), saturated to +/-32767 (never -32768). */
static inline int16_t fm_volt_q21_to_mv(int32_t u_q21)
{
    int64_t a = u_q21 < 0 ? -(int64_t)u_q21 : (int64_t)u_q21;
    int64_t mv = (a * 1000 + ((int64_t)1 << (FM_FRAC_VOLT - 1))) >> FM_FRAC_VOLT;
    if (mv > 32767) {
        mv = 32767;
    }
    return (int16_t)(u_q21 < 0 ? -mv : mv);
}

/* sizeof(fm_state_t) and sizeof(fm_config_t), for bindings that mirror the layout. */
uint32_t fm_sizeof_state(void);
uint32_t fm_sizeof_config(void);

#endif /* FM_CONTROLLER_H */
