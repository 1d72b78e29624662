/* fm_qsqrt.h: integer square root and the fourth root of fal(., 0.25)
 * (C twin of firmware_model/qsqrt.py). No 64-bit division; the fourth root reads a
 * 257-word table of square-root nodes (fm_qsqrt.c). */
#ifndef FM_QSQRT_H
#define FM_QSQRT_H

#include <stdint.h>

/* floor(sqrt(x)) for any uint64 x. Format-agnostic: the square root of Q.2f is Q.f.
 * Rounding: floor (the exact integer square root, the same integer as the model's
 * digit-by-digit isqrt_u64). Never saturates (result < 2^32). Method, for a 32-bit core
 * without a 64-bit divider: normalise by an even CLZ shift, a 32-bit Newton square root of
 * the high word, one Newton step with the 32-bit divider, then an exact +/-1 fix-up with
 * 32 x 32 -> 64 products. */
uint32_t isqrt_u64(uint64_t x);

/* m^(1/4) for a magnitude m in Q7.24 (0 <= m <= INT32_MAX), result in Q2.29.
 * Normalise by 16^n so that m 16^n lies in [2^60, 2^64) (uint64), a = isqrt(m 16^n) in
 * [2^30, 2^32), b = sqrt(a 2^32) rounded to nearest (uint64: b*b and a << 32 exceed
 * 32 bits), result b >> (n - 7) round half up, n in [8, 15]. Error <= ~1 LSB of Q2.29.
 * Method (the same integers, fewer cycles): both square roots are of h 2^32 with h a
 * uint32, each a chord of a 257-node table, one 32-bit Newton division and an exact
 * +/-1 fix-up (fm_sqrt_q16 in fm_qsqrt.c); checked equal to the isqrt_u64 form for every
 * m in [0, INT32_MAX].
 * Saturation: none needed ((2^31)^(1/4) 2^23 < 2^31). m = 0 returns 0.
 * Contract (ACSL, for Frama-C Eva, firmware/eva.py): m <= INT32_MAX (q29_fal_q24 passes
 * |e| clamped by q32_sat_abs), and the result fits an int32 (at most 1805811301 =
 * q29_root4_q24(INT32_MAX)), so the fal can negate it. Eva proves the requires and every
 * operation inside; the ensures is a functional bound it cannot derive through the Newton
 * loops: it holds because isqrt is exact and monotone (docs/FIRMWARE.md, "Eva"); m = 2^32 - 1
 * would give 2^31. */
/*@ requires m <= 0x7FFFFFFF;
    assigns \nothing;
    ensures \result <= 1805811301; */
uint32_t q29_root4_q24(uint32_t m);

#endif /* FM_QSQRT_H */
