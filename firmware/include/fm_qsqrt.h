/* fm_qsqrt.h: integer square root and the fourth root of fal(., 0.25)
 * (C twin of firmware_model/qsqrt.py). No 64-bit division; the fourth root reads a
 * generated table of 257 nodes with a quadratic and a cubic term per interval, interleaved
 * as 513 words (inside q29_root4_q24 in fm_qsqrt.c, 2,052 bytes). */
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
 * Method (the same integers as the model): normalise by 16^n, n = clz(m) / 4, to u 2^28
 * with u in [1, 16); the octave of u and the next 6 bits pick one of 256 intervals; a
 * cubic interpolation between its two nodes, u^(1/4) 2^31, with the interval's quadratic
 * and cubic terms (five 32 x 32 -> 64 products, no division), then r >> (n + 1) rounded
 * half up. Error: at most 0.75 LSB of Q2.29 against the exact m^(1/4) (0.7486 over all
 * 2^31 inputs, RMS 0.297); monotone (non-decreasing) by construction and checked over all
 * inputs (firmware/proof/fm_contract_check.c root4; docs/FIRMWARE.md, "Tick cost").
 * Saturation: none needed ((2^31)^(1/4) 2^23 < 2^31). m = 0 returns 0.
 * Contract (ACSL, for Frama-C Eva, firmware/eva.py): m <= INT32_MAX (q29_fal_q24 passes
 * |e| clamped by q32_sat_abs), and the result fits an int32 (at most 1805811301 =
 * q29_root4_q24(INT32_MAX)), so the fal can negate it. Eva proves the requires and every
 * operation inside (the table indices included); the ensures is a functional bound it cannot
 * derive from the table's values: it holds because the result is monotone in m and
 * 1805811301 at INT32_MAX, both checked over every input (docs/FIRMWARE.md, "Eva");
 * m = 2^32 - 1 would give 2^31. */
/*@ requires m <= 0x7FFFFFFF;
    assigns \nothing;
    ensures \result <= 1805811301; */
uint32_t q29_root4_q24(uint32_t m);

#endif /* FM_QSQRT_H */
