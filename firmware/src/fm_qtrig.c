/* sin/cos of a binary angle (see fm_qtrig.h). */
#include "fm_qtrig.h"

#include "fm_qmath.h"

#define NODE_SHIFT 20u /* 2^30 / 2^20 = 1024 intervals per quarter wave */
#define QUAD_MASK (FM_BAM_QUARTER - 1u)

/* sin of a phase 0 <= ph <= 2^30 (first quadrant), Q1.30 >= 0. Products rounded half up
 * to Q.40, the sum rounded half up to Q.30; every term in int64. */
/*@ requires ph <= FM_BAM_QUARTER;
    assigns \nothing;
    ensures 0 <= \result <= 0x40000000; */
static int32_t q30_sin_quarter(uint32_t ph)
{
#if defined(__FRAMAC__)
    {
        /* Eva only (never compiled): one state per table node, ph within half an interval
         * of node 2^20, so that Eva keeps |dl| <= 2^19 (the relation of ph and i) and
         * proves the int64 products below; the slevel keeps the 1025 states apart. */
        uint32_t node = 0u;
        /*@ slevel 1100; */
        /*@ loop unroll 1025; */
        while (node < FM_SIN_NODES && ph >= (node << NODE_SHIFT) + (1u << (NODE_SHIFT - 1u))) {
            node++;
        }
    }
#endif
    uint32_t i = (ph + (1u << (NODE_SHIFT - 1u))) >> NODE_SHIFT; /* nearest node, 0..1024 */
    int32_t dl = (int32_t)ph - (int32_t)(i << NODE_SHIFT);      /* [-2^19, 2^19] BAM */
    int32_t s = FM_SIN_Q30[i];
    int32_t c = FM_SIN_Q30[FM_SIN_NODES - i];
    /* |d40| <= 2^19 pi 2^29 / 2^20 < 2^30 and sq40 <= 2^20: both are int32, so every product
     * below is a 32 x 32 -> 64 one (SMULL / SMLAL on the Cortex-M4), of the same integers. */
    int32_t d40 = (int32_t)(((int64_t)dl * FM_PI_Q29 + ((int64_t)1 << 19)) >> 20); /* rad, Q.40 */
    int32_t sq40 = (int32_t)(((int64_t)d40 * d40 + ((int64_t)1 << 39)) >> 40);       /* d^2, Q.40 */
    int64_t acc;
    FM_I32_REG(sq40);
    acc = (int64_t)s * 1024 + (((int64_t)c * d40 + ((int64_t)1 << 29)) >> 30) -
                  (((int64_t)s * sq40 + ((int64_t)1 << 30)) >> 31);
    return (int32_t)((acc + ((int64_t)1 << 9)) >> 10);
}

int32_t q30_sin(uint32_t a)
{
    uint32_t p = a & QUAD_MASK;
    switch (a >> 30) {
    case 0u:
        return q30_sin_quarter(p);
    case 1u:
        return q30_sin_quarter(FM_BAM_QUARTER - p);
    case 2u:
        return -q30_sin_quarter(p);
    default:
        return -q30_sin_quarter(FM_BAM_QUARTER - p);
    }
}

int32_t q30_cos(uint32_t a)
{
    return q30_sin(a + FM_BAM_QUARTER);
}
