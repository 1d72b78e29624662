/* Integer square root and fourth root (see fm_qsqrt.h). */
#include "fm_qsqrt.h"

/* Number of leading zero bits of a non-zero uint32 (CLZ on the Cortex-M4; a plain-C loop
 * elsewhere). Frama-C (which also defines __GNUC__) has no model of __builtin_clz: for it,
 * a binary search with the same count for every x != 0 (never compiled). */
/*@ requires x != 0;
    assigns \nothing;
    ensures \result <= 31; */
static unsigned fm_clz32(uint32_t x)
{
#if defined(__FRAMAC__)
    unsigned n = 0u;
    if (x <= 0x0000FFFFu) {
        n += 16u;
        x <<= 16;
    }
    if (x <= 0x00FFFFFFu) {
        n += 8u;
        x <<= 8;
    }
    if (x <= 0x0FFFFFFFu) {
        n += 4u;
        x <<= 4;
    }
    if (x <= 0x3FFFFFFFu) {
        n += 2u;
        x <<= 2;
    }
    if (x <= 0x7FFFFFFFu) {
        n += 1u;
    }
    return n;
#elif defined(__GNUC__)
    return (unsigned)__builtin_clz(x);
#else
    unsigned n = 0u;
    while ((x & 0x80000000u) == 0u) {
        x <<= 1;
        n++;
    }
    return n;
#endif
}

/*@ requires x != 0;
    assigns \nothing;
    ensures \result <= 63; */
static unsigned fm_clz64(uint64_t x)
{
    uint32_t hi = (uint32_t)(x >> 32);
    if (hi != 0u) {
        return fm_clz32(hi);
    }
    return 32u + fm_clz32((uint32_t)x);
}

/* floor(sqrt(y)) for y in [2^30, 2^32): two Newton steps on the 32-bit divider, then a
 * multiply check. The seed is the chord of sqrt over the interval, 32768 + (y - 2^30) /
 * 98304, at most 6 % below the root. Every floored Newton step lands at or above
 * floor(sqrt(y)) (AM-GM), the first within 0.2 % (125 units), the second within 0.25 of
 * the root, i.e. at floor(sqrt(y)) or one above; the loop then steps down to the floor
 * (g^2 in uint64: g can be 2^16). Contract (ACSL, for Frama-C Eva): the result is
 * floor(sqrt(y)), in [2^15, 2^16), so isqrt_u64_body's division by it is defined. Eva
 * checks every operation here but cannot bound the result through the loop (it learns
 * nothing from the unsigned g * g > y); the ensures is checked over all 3 2^30 inputs by
 * firmware/proof/fm_contract_check.c (tests/firmware/test_eva.py). */
/*@ requires y >= 0x40000000;
    assigns \nothing;
    ensures 32768 <= \result <= 65535; */
static uint32_t isqrt_u32_hi(uint32_t y)
{
    uint32_t g = 32768u + (uint32_t)(((uint64_t)(y - 0x40000000u) * 43691u) >> 32);
    g = (g + y / g) >> 1;
    g = (g + y / g) >> 1;
    while ((uint64_t)g * g > y) {
        g--;
    }
    return g;
}

/* GCC: inline the square root into the fourth root (two calls per fal power branch,
 * up to eight per tick), saving the call and register save/restore. */
#if defined(__GNUC__)
#define FM_ALWAYS_INLINE __attribute__((always_inline)) inline
#else
#define FM_ALWAYS_INLINE inline
#endif

static FM_ALWAYS_INLINE uint32_t isqrt_u64_body(uint64_t x)
{
    unsigned sh;
    uint64_t xn;
    uint32_t s;
    uint64_t rem;
    uint64_t r;
    if (x == 0u) {
        return 0u;
    }
#if defined(__FRAMAC__)
    /* Eva only (never compiled): enumerate the base-4 magnitude k of x, 4^k <= x < 4^(k+1),
     * one state each (split on k), so that Eva sees the exact shift of each bucket and
     * proves xn >= 2^62 below; merged again once xn is formed. */
    unsigned fc_k = 0u;
    /*@ slevel 40; */
    /*@ loop unroll 32; */
    while (fc_k < 31u && x >= ((uint64_t)1 << (2u * fc_k + 2u))) {
        fc_k++;
    }
    /*@ split fc_k; */
    /*@ slevel default; */
#endif
    /* Normalise by an even shift to xn in [2^62, 2^64): floor(sqrt(x)) =
     * floor(sqrt(xn)) >> (sh / 2) exactly, and sqrt(xn) lies in [2^31, 2^32). */
    sh = fm_clz64(x) & ~1u;
    xn = x << sh;
    /*@ assert normalised: xn >= 0x4000000000000000 && sh <= 62; */
#if defined(__FRAMAC__)
    /*@ merge fc_k; */
#endif
    /* One Newton step from s 2^16, s = floor(sqrt(high word)): r = s 2^16 + rem / (s 2^17)
     * with rem = xn - (s 2^16)^2 < (2s + 1) 2^32, so rem >> 17 fits 32 bits for the
     * 32-bit divider. The estimate is within a few units of the root; the two loops then
     * make it the exact floor (r^2 <= xn < (r + 1)^2, products by UMULL). */
    s = isqrt_u32_hi((uint32_t)(xn >> 32));
    rem = xn - ((uint64_t)s * s << 32);
    r = ((uint64_t)s << 16) + (uint32_t)(rem >> 17) / s;
    if (r > 0xFFFFFFFFu) {
        r = 0xFFFFFFFFu;
    }
    while (r * r > xn) {
        r--;
    }
    while (xn - r * r > 2u * r) { /* xn >= (r + 1)^2 */
        r++;
    }
    return (uint32_t)(r >> (sh >> 1));
}

uint32_t isqrt_u64(uint64_t x)
{
    return isqrt_u64_body(x);
}

uint32_t q29_root4_q24(uint32_t m)
{
    unsigned n;
    uint32_t a;
    uint64_t x;
    uint64_t b;
    if (m == 0u) {
        return 0u;
    }
    /* bit_length(m) = 32 - clz(m); n = (64 - bit_length) / 4, so m 16^n < 2^64. */
    n = (32u + fm_clz32(m)) >> 2;
    a = isqrt_u64_body((uint64_t)m << (n << 2));
    x = (uint64_t)a << 32;
    b = isqrt_u64_body(x);
    if (x - b * b > b) { /* x >= (b + 1/2)^2: round to nearest */
        b += 1u;
    }
    return (uint32_t)((b + ((uint64_t)1 << (n - 8u))) >> (n - 7u));
}
