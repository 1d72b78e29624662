/* fm_qmath.h: integer primitives of the controller firmware (C twin of firmware_model/qmath.py).
 *
 * Q formats: a Qm.f word is a signed 32-bit int with f fraction bits (value = word 2^-f);
 * the formats of every signal are in fm_qformats.h and docs/FIXED_POINT.md.
 *
 * Rounding (the only rule in the firmware): round half up, (x + 2^(n-1)) >> n on int64_t
 * with an arithmetic right shift; ties of negative values go towards +infinity.
 * Saturation: a result that must fit an int32 word goes through q32_sat, which clamps to
 * [INT32_MIN, INT32_MAX] and counts the event in the diagnostics under a signal id.
 * Every sum or difference that can leave int32 is formed in int64 first (signed overflow
 * is undefined in C); nothing here relies on wrap-around of signed types.
 */
#ifndef FM_QMATH_H
#define FM_QMATH_H

#include <stdbool.h>
#include <stdint.h>

#include "fm_signals.h"

/* Every >> of a negative value below relies on an arithmetic (sign-extending) shift, which
 * C99 leaves implementation-defined: refuse to build where it is not (C99 has no
 * _Static_assert; a negative array size is the portable compile-time failure). */
typedef char fm_assert_asr32[((-1 >> 1) == -1) ? 1 : -1];
typedef char fm_assert_asr64[(((int64_t)-5 >> 1) == (int64_t)-3) ? 1 : -1];

/* FM_I32_REG(v): v, an int32 variable, is an int32 in a register from here on. GCC for Arm
 * may otherwise keep the int64 it was clamped from (q32_sat) or negated from and multiply
 * that, high word and all (mul, mla, umull: five cycles on the Cortex-M4), where the int32
 * operand takes one smull. An empty asm with v as its in-out operand: no instruction, and
 * the value is unchanged; every other compiler, Frama-C and cppcheck see nothing. */
#if defined(__GNUC__) && defined(__arm__) && !defined(__FRAMAC__)
#define FM_I32_REG(v) __asm__("" : "+r"(v))
#else
#define FM_I32_REG(v) ((void)0)
#endif

/* FM_LIKELY(c): c, for the compiler's block layout only (GCC: __builtin_expect). An
 * overflow guard that holds on every normal tick then falls through, and its counting is
 * moved out of line: a taken branch is 3 cycles on the Cortex-M4, one not taken is 1. */
#if defined(__GNUC__) && !defined(__FRAMAC__)
#define FM_LIKELY(c) (__builtin_expect(!!(c), 1) != 0)
#else
#define FM_LIKELY(c) (c)
#endif

/* Saturation counters, one per signal id (Python: firmware_model.qmath.Diag). The counts
 * are uint32 and wrap after 2^32 events (49 days of one event per tick at 1 kHz). */
typedef struct {
    uint32_t counts[FM_SIG_COUNT];
    uint32_t tick_events; /* saturations in the current tick (cleared by fm_step) */
    uint32_t total;
} fm_diag_t;

/* A normalised scale constant mant 2^(lsh - rsh), mant in [2^30, 2^31), at most one shift
 * non-zero (Python: firmware_model.config.Scale). */
typedef struct {
    int32_t mant;
    uint8_t lsh;
    uint8_t rsh;
} fm_scale_t;

static inline void fm_diag_count(fm_diag_t *d, uint8_t sig)
{
    d->counts[sig]++;
    d->tick_events++;
    d->total++;
}

/* The low 32 bits of an int64 as uint32 (Python: & MASK32); conversion to unsigned is
 * modular in C, so this is defined for negative x too. */
static inline uint32_t u32_low(int64_t x)
{
    return (uint32_t)((uint64_t)x & 0xFFFFFFFFu);
}

/* Clamp an int64 to int32, counting a saturation of signal sig. Format unchanged.
 * x is in [INT32_MIN, INT32_MAX] exactly when its high word x >> 32 is the sign extension
 * of its low word (0 with bit 31 clear, -1 with it set): one compare on the Cortex-M4
 * (cmp hi, lo, asr #31), the same verdict as x > INT32_MAX / x < INT32_MIN; out of range,
 * the sign of x picks the bound. */
static inline int32_t q32_sat(fm_diag_t *d, uint8_t sig, int64_t x)
{
    if (FM_LIKELY((int32_t)(x >> 32) == -(int32_t)(u32_low(x) >> 31))) {
        return (int32_t)x;
    }
    fm_diag_count(d, sig);
    return x < 0 ? INT32_MIN : INT32_MAX;
}

/* Clamp to [-lim, lim] (lim >= 0) for a designed limit (supply, anti-windup), not an
 * overflow: not counted. x and lim share one Q format. Never returns INT32_MIN. */
static inline int32_t q32_clamp(int64_t x, int32_t lim)
{
    if (x > lim) {
        return lim;
    }
    if (x < -(int64_t)lim) {
        return -lim;
    }
    return (int32_t)x;
}

/* q32_clamp of an int32 x: the same result with 32-bit compares (x widened to int64 gives
 * the same comparisons; -lim is an int32 for lim >= 0). */
static inline int32_t q32_clamp32(int32_t x, int32_t lim)
{
    if (x > lim) {
        return lim;
    }
    if (x < -lim) {
        return -lim;
    }
    return x;
}

/* (x + 2^(n-1)) >> n, n in [1, 62]: Q(a.b) -> Q(a.(b-n)), round half up.
 * Headroom: the caller guarantees x + 2^(n-1) <= INT64_MAX. */
static inline int64_t q_rshift_rnd(int64_t x, unsigned n)
{
    return (x + ((int64_t)1 << (n - 1u))) >> n;
}

/* (a b + 2^(n-1)) >> n with the product in int64 (|a b| <= 2^62): Q.fa * Q.fb ->
 * Q.(fa+fb-n), round half up, not saturated (callers saturate with q32_sat). */
static inline int64_t q_mul_rnd(int32_t a, int32_t b, unsigned n)
{
    FM_I32_REG(a);
    FM_I32_REG(b);
    return ((int64_t)a * b + ((int64_t)1 << (n - 1u))) >> n;
}

/* Saturating a + b (same Q format), formed in int64 and clamped, counted under sig. */
static inline int32_t q32_sat_add(fm_diag_t *d, uint8_t sig, int32_t a, int32_t b)
{
    return q32_sat(d, sig, (int64_t)a + b);
}

/* Saturating a - b (same Q format), formed in int64 and clamped, counted under sig. */
static inline int32_t q32_sat_sub(fm_diag_t *d, uint8_t sig, int32_t a, int32_t b)
{
    return q32_sat(d, sig, (int64_t)a - b);
}

/* -x, with -INT32_MIN saturated to INT32_MAX (INT32_MIN is never negated). */
static inline int32_t q32_sat_neg(int32_t x)
{
    return x == INT32_MIN ? INT32_MAX : -x;
}

/* |x|, with |INT32_MIN| saturated to INT32_MAX. */
static inline int32_t q32_sat_abs(int32_t x)
{
    if (x < 0) {
        return x == INT32_MIN ? INT32_MAX : -x;
    }
    return x;
}

/* Sign of x: -1, 0 or +1 (sgn(0) = 0). */
static inline int32_t q_sgn(int32_t x)
{
    return (int32_t)(x > 0) - (int32_t)(x < 0);
}

/* x mant 2^(lsh - rsh), round half up on the right shift. |x mant| < 2^62 always fits.
 * The left shift is a multiplication by 2^lsh (shifting a negative int64 left is undefined
 * in C); a product that would leave int64 (only possible for |x| > 2^24 with lsh > 0) is
 * clamped to INT64_MIN/MAX, which every caller then saturates to int32 exactly as the
 * model's unbounded value would be. Count differences (|x| <= 2^24) never reach it. */
static inline int64_t q_scale_apply(int32_t x, fm_scale_t k)
{
    int64_t p;
    FM_I32_REG(x);
    p = (int64_t)x * k.mant;
    if (k.rsh != 0u) {
        return (p + ((int64_t)1 << (k.rsh - 1u))) >> k.rsh;
    }
    /* (Eva: one state per shift, so that the bound INT64_MAX >> lsh and the product below
     * use the same lsh; a comment for any compiler.) */
    /*@ split k.lsh; */
    if (p > (INT64_MAX >> k.lsh)) {
        return INT64_MAX;
    }
    if (p < (INT64_MIN >> k.lsh)) {
        return INT64_MIN;
    }
    return p * ((int64_t)1 << k.lsh);
}

/* Reinterpret a uint32 bit pattern as int32 (two's complement), without the
 * implementation-defined out-of-range conversion. */
static inline int32_t s32_from_u32(uint32_t x)
{
    if (x <= (uint32_t)INT32_MAX) {
        return (int32_t)x;
    }
    return -(int32_t)(~x) - 1;
}

#endif /* FM_QMATH_H */
