/* Integer square root and fourth root (see fm_qsqrt.h). */
#include "fm_qsqrt.h"

/* Number of leading zero bits of a non-zero uint32 (CLZ on the Cortex-M4; a plain-C loop
 * elsewhere). */
static unsigned fm_clz32(uint32_t x)
{
#if defined(__GNUC__)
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

static unsigned fm_clz64(uint64_t x)
{
    uint32_t hi = (uint32_t)(x >> 32);
    if (hi != 0u) {
        return fm_clz32(hi);
    }
    return 32u + fm_clz32((uint32_t)x);
}

uint32_t isqrt_u64(uint64_t x)
{
    uint64_t res = 0u;
    uint64_t bit;
    if (x == 0u) {
        return 0u;
    }
    /* The model starts at 2^62 and shifts right by 2 while bit > x: that stops at the
     * highest even power of two <= x, which the bit index gives directly. */
    bit = (uint64_t)1 << ((63u - fm_clz64(x)) & ~1u);
    while (bit != 0u) {
        uint64_t t = res + bit;
        if (x >= t) {
            x -= t;
            res = (res >> 1) + bit;
        } else {
            res >>= 1;
        }
        bit >>= 2;
    }
    return (uint32_t)res;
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
    a = isqrt_u64((uint64_t)m << (n << 2));
    x = (uint64_t)a << 32;
    b = isqrt_u64(x);
    if (x - b * b > b) { /* x >= (b + 1/2)^2: round to nearest */
        b += 1u;
    }
    return (uint32_t)((b + ((uint64_t)1 << (n - 8u))) >> (n - 7u));
}
