/* fm_qfal.h: Han's fal(e, sigma = 0.25, delta) in fixed point (C twin of firmware_model/qfal.py). */
#ifndef FM_QFAL_H
#define FM_QFAL_H

#include <stdint.h>

#include "fm_qmath.h"

/* fal(e, 0.25, delta): e Q7.24, delta Q7.24 (> 0), result Q2.29.
 * |e| <= delta: e dinv, dinv = delta^(-0.75) 2^5 as a scale constant (lsh = 0, rsh >= 1),
 * product in int64, round half up; |result| <= delta^0.25 2^29 < 2^31 for delta <= 10.
 * |e| > delta: sgn(e) q29_root4_q24(|e|) (< 128^0.25 2^29 < 2^31).
 * |INT32_MIN| is taken as INT32_MAX (q32_sat_abs), never negated. No saturation needed.
 * The clamp is also what keeps the power branch defined: q29_root4_q24 requires
 * m <= INT32_MAX (its root of 2^32 - 1 would be 2^31, INT32_MIN as an int32, and -r would
 * overflow); the ACSL contracts state it for Frama-C Eva (firmware/eva.py). */
/*@ requires delta >= 1;
    requires 1 <= dinv.rsh <= 62;
    assigns \nothing; */
int32_t q29_fal_q24(int32_t e, int32_t delta, fm_scale_t dinv);

#endif /* FM_QFAL_H */
