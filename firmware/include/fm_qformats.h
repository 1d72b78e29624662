/* fm_qformats.h: the Q format of every runtime signal (C twin of firmware_model/qformats.py).
 *
 * Qm.f: a signed 32-bit word (unless stated) with m integer and f fraction bits, m + f = 31,
 * value = word 2^-f. The table with units, ranges and resolutions is docs/FIXED_POINT.md.
 * One typedef per format documents a word's format in a declaration; all are int32_t
 * (int64_t where stated), so the compiler does not check them: the names are for readers. */
#ifndef FM_QFORMATS_H
#define FM_QFORMATS_H

#include <stdint.h>

typedef int32_t q7_24_t;  /* v, w [m/s, rad/s], x1, x1hat, e1, eps, s, v_p, w_p, v_r, w_r, e_x, e_y [m] */
typedef int32_t q11_20_t; /* x2hat, Vdot_p [m/s^2, rad/s^2], ESO/SMC sums; x, y [m] */
typedef int32_t q2_29_t;  /* fal outputs */
typedef int32_t q4_27_t;  /* SMC integral of fal */
typedef int32_t q10_21_t; /* u_r, u_l, u1, u2 [V], supply; gains k1, k2, k3, h1, h2, beta2 T */
typedef int32_t q1_30_t;  /* sin, cos; load offset d [m] */
typedef int32_t q15_16_t; /* beta1; PLL q [counts] and om [counts/tick] */
typedef int32_t q0_31_t;  /* T = 1/inner_hz [s] */
typedef int64_t q31_32_t; /* int64: odometry accumulators x_o, y_o [m]; per-tick ds (int32, Q-1.32) */
typedef uint32_t bam32_t; /* binary angle, 2^32 = one turn */

#define FM_FRAC_VEL 24
#define FM_FRAC_ACC 20
#define FM_FRAC_FAL 29
#define FM_FRAC_INT 27
#define FM_FRAC_VOLT 21
#define FM_FRAC_POS 20
#define FM_FRAC_POS_ACC 32
#define FM_FRAC_TRIG 30
#define FM_FRAC_TURN_ACC 48 /* int64 heading accumulator: 2^48 = one turn, fraction in [0, 2^48) */
#define FM_FRAC_GAIN 21
#define FM_FRAC_BETA1 16
#define FM_FRAC_B0 24
#define FM_FRAC_T 31
#define FM_FRAC_D 30
#define FM_FRAC_PLL 16      /* Q15.16: PLL angle offset q [counts], speed om [counts/tick] */
#define FM_FRAC_PLL_GAIN 30 /* Q1.30: PLL gains a = kp T, b = ki T^2 (both <= 1) */

#define FM_MASK24 0x00FFFFFFu
#define FM_HALF24 0x00800000
#define FM_MOD24 0x01000000
#define FM_MASK48 0x0000FFFFFFFFFFFFull

#endif /* FM_QFORMATS_H */
