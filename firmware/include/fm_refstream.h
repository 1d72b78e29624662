/* fm_refstream.h: the reference a controller takes from a host over CAN (C twin of
 * firmware_model/refstream.py; the protocol's RefSample / VelocitySetpoint frames feed it,
 * docs/PROTOCOL.md "Reference and state streams").
 *
 * Trajectory mode: the five words of outer tick j's sample (x_r, y_r Q11.20, th_r BAM32,
 * v_r, w_r Q7.24), each stamped j mod 32, are filed under the tick their stamp names in
 * [j_next - 16, j_next + 15]; at tick j a complete sample is taken as sent (v_r, w_r clamped
 * to +/-16). A missing one is extrapolated (the reference robot one outer period on at its
 * last speeds); 10 missing in a row: STOPPING. Velocity mode: setpoints in mm/s and mrad/s,
 * the reference robot integrated at the outer rate with ramp limits 1 m/s^2, 2 rad/s^2; 50
 * outer ticks without a setpoint, or a (0, 0) setpoint: STOPPING, then IDLE at rest.
 * No heap, no floating point, no C library. Outer tick indices below 2^32 - 1. */
#ifndef FM_REFSTREAM_H
#define FM_REFSTREAM_H

#include <stdbool.h>
#include <stdint.h>

#include "fm_controller.h"

#define FM_REF_PARTS 5u
#define FM_REF_SLOTS 32u
#define FM_REF_EARLY_MAX 15u
#define FM_REF_TIMEOUT_TICKS 10u
#define FM_VEL_TIMEOUT_TICKS 50u
#define FM_REF_OUTER_HZ_MIN 10
#define FM_REF_OUTER_HZ_MAX 10000

/* fm_refstream_t.mode (firmware_model.refstream.RefMode, the protocol's StateHeading.mode) */
#define FM_REF_IDLE 0u
#define FM_REF_TRAJECTORY 1u
#define FM_REF_VELOCITY 2u
#define FM_REF_STOPPING 3u

/* The stream's integer constants (firmware_model.refstream.RefStreamConfig). */
typedef struct {
    int32_t inv16hz_q32; /* 2^32 / (16 outer_hz), rounded */
    int64_t th_step_q32; /* 2^40 / (2 pi outer_hz), rounded (from round(2^48 / 2 pi)) */
    int32_t dsa_q30;     /* d sin(alpha) */
    int32_t dca_q30;     /* d cos(alpha) */
    int32_t dv_q24;      /* 1 m/s^2 over one outer period */
    int32_t dw_q24;      /* 2 rad/s^2 over one outer period */
} fm_refstream_cfg_t;

typedef struct {
    fm_refstream_cfg_t cfg;
    uint32_t slot_j[FM_REF_SLOTS]; /* the tick a slot's parts are for (UINT32_MAX: none) */
    uint8_t slot_mask[FM_REF_SLOTS];
    int32_t slot_val[FM_REF_SLOTS][FM_REF_PARTS];
    uint8_t mode;      /* FM_REF_IDLE .. FM_REF_STOPPING */
    bool extrapolated; /* the last fm_ref_next had no sample */
    int32_t x_r;       /* the reference: Q11.20 m */
    int32_t y_r;
    uint32_t th_r;     /* BAM32 */
    int32_t v_r;       /* Q7.24 m/s, rad/s */
    int32_t w_r;
    int32_t v_set;     /* velocity mode's setpoint, Q7.24 */
    int32_t w_set;
    uint32_t vel_age;  /* outer ticks since the last setpoint */
    uint32_t missing;  /* counts: missing samples, in a row, late parts, bad parts, stops */
    uint32_t missing_run;
    uint32_t late;
    uint32_t bad_part;
    uint32_t stops;
} fm_refstream_t;

/* The constants for cfg; -1 if cfg->outer_hz is outside [FM_REF_OUTER_HZ_MIN, _MAX]. */
int fm_refstream_config(const fm_config_t *cfg, fm_refstream_cfg_t *out);
/* IDLE at the start pose, every slot free, every count 0. */
void fm_ref_reset(fm_refstream_t *rs, const fm_refstream_cfg_t *cfg, int32_t x_q20, int32_t y_q20, uint32_t th_bam);
/* One RefSample part; false: refused (part > 4: bad_part; stamp before j_next: late). */
bool fm_ref_part(fm_refstream_t *rs, uint32_t part, uint32_t stamp, int32_t value, uint32_t j_next);
/* One VelocitySetpoint (drops the queued samples). */
void fm_ref_velocity(fm_refstream_t *rs, int16_t v_mmps, int16_t w_mradps);
/* All five parts of tick j's sample are in. */
bool fm_ref_has_sample(const fm_refstream_t *rs, uint32_t j);
/* The reference for outer tick j. */
void fm_ref_next(fm_refstream_t *rs, uint32_t j, fm_ref_t *out);
/* sizeof(fm_refstream_t), for the host bindings' layout check. */
uint32_t fm_sizeof_refstream(void);

#endif
