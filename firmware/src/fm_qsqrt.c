/* Integer square root and fourth root (see fm_qsqrt.h). */
#include "fm_qsqrt.h"

#include <stdbool.h>

#include "fm_qmath.h"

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

/* For h in [2^30, 2^32) and y = h 2^32: floor(sqrt(y)) (round_half = false) or sqrt(y)
 * rounded to nearest (round_half = true), both in [2^31, 2^32), the same integers as
 * isqrt_u64(y) and isqrt_u64(y) + (y - isqrt_u64(y)^2 > isqrt_u64(y)).
 * Estimate: the chord of the table between the nodes i = h >> 24 and i + 1 (concave sqrt:
 * the chord of floored nodes lies below it, at most 2^14 + 2 units below for i >= 64), so
 * rem = y - g^2 >= 0 and rem < 2^48; one Newton step g + rem / (2g) on the 32-bit divider
 * ((rem >> 16) / (g >> 15 | 1)) lands within one unit of the root. The loops then make the
 * result exact whatever the estimate was (floor: r^2 <= y < (r + 1)^2; nearest: r^2 - r <
 * y <= r^2 + r, i.e. (r - 1/2)^2 < y < (r + 1/2)^2), so exactness does not depend on the
 * estimate; products by UMULL (r < 2^32: r^2 + 2r <= 2^64 - 1). The | 1 keeps the divisor
 * non-zero for every uint32 h (for h >= 2^30 it is >= 2^16 anyway). Checked against
 * isqrt_u64 for all 2^31 inputs of q29_root4_q24 (docs/FIRMWARE.md). */
static FM_ALWAYS_INLINE uint32_t fm_sqrt_q16(uint32_t h, bool round_half)
{
    /* Nodes of the square root: FM_SQRT_NODE[i] = floor(2^28 sqrt(i)) =
     * floor(sqrt(i 2^56)) for i = 0..256, i.e. floor(sqrt(y)) at y = i 2^56 (generated with
     * Python's math.isqrt; entry 256, 2^32, is stored modulo 2^32 as 0: only the difference
     * FM_SQRT_NODE[256] - FM_SQRT_NODE[255], taken modulo 2^32, is used, and it is exact).
     * Entries 0..63 are never read for the inputs q29_root4_q24 passes; they keep every index
     * h >> 24 of a uint32 h inside the table. */
    static const uint32_t FM_SQRT_NODE[257] = {
        0x00000000u, 0x10000000u, 0x16A09E66u, 0x1BB67AE8u, 0x20000000u, 0x23C6EF37u,
        0x27311C28u, 0x2A54FF53u, 0x2D413CCCu, 0x30000000u, 0x3298B075u, 0x3510E527u,
        0x376CF5D0u, 0x39B05688u, 0x3BDDD422u, 0x3DF7BD62u, 0x40000000u, 0x41F83D9Au,
        0x43E1DB33u, 0x45BE0CD1u, 0x478DDE6Eu, 0x49523AE4u, 0x4B0BF165u, 0x4CBBB9D5u,
        0x4E623850u, 0x50000000u, 0x5195957Cu, 0x532370B9u, 0x54A9FEA7u, 0x5629A292u,
        0x57A2B748u, 0x59159015u, 0x5A827999u, 0x5BE9BA85u, 0x5D4B9436u, 0x5EA84346u,
        0x60000000u, 0x6152FECDu, 0x62A17093u, 0x63EB8305u, 0x653160EBu, 0x66733266u,
        0x67B11D28u, 0x68EB44A8u, 0x6A21CA4Fu, 0x6B54CDA5u, 0x6C846C71u, 0x6DB0C2E0u,
        0x6ED9EBA1u, 0x70000000u, 0x71231800u, 0x72434A74u, 0x7360AD11u, 0x747B5481u,
        0x75935478u, 0x76A8BFBEu, 0x77BBA845u, 0x78CC1F31u, 0x79DA34E6u, 0x7AE5F915u,
        0x7BEF7AC5u, 0x7CF6C85Du, 0x7DFBEFAEu, 0x7EFEFDFAu, 0x80000000u, 0x80FF01FBu,
        0x81FC0FB1u, 0x82F73477u, 0x83F07B35u, 0x84E7EE6Cu, 0x85DD983Du, 0x86D1826Cu,
        0x87C3B666u, 0x88B43D45u, 0x89A31FD1u, 0x8A906689u, 0x8B7C19A3u, 0x8C66410Eu,
        0x8D4EE47Bu, 0x8E360B59u, 0x8F1BBCDCu, 0x90000000u, 0x90E2DB86u, 0x91C45600u,
        0x92A475C8u, 0x9383410Cu, 0x9460BDC9u, 0x953CF1D1u, 0x9617E2CAu, 0x96F19633u,
        0x97CA1161u, 0x98A15985u, 0x997773ABu, 0x9A4C64BDu, 0x9B203182u, 0x9BF2DEA0u,
        0x9CC470A0u, 0x9D94EBEBu, 0x9E6454CDu, 0x9F32AF77u, 0xA0000000u, 0xA0CC4A61u,
        0xA197927Du, 0xA261DC1Fu, 0xA32B2AF8u, 0xA3F382A5u, 0xA4BAE6ABu, 0xA5815A7Bu,
        0xA646E172u, 0xA70B7ED6u, 0xA7CF35DEu, 0xA89209ABu, 0xA953FD4Eu, 0xAA1513C6u,
        0xAAD55001u, 0xAB94B4DCu, 0xAC534525u, 0xAD11039Au, 0xADCDF2EAu, 0xAE8A15B6u,
        0xAF456E91u, 0xB0000000u, 0xB0B9CC79u, 0xB172D668u, 0xB22B202Bu, 0xB2E2AC13u,
        0xB3997C68u, 0xB44F9363u, 0xB504F333u, 0xB5B99DFEu, 0xB66D95DDu, 0xB720DCDFu,
        0xB7D3750Bu, 0xB885605Au, 0xB936A0C1u, 0xB9E73827u, 0xBA97286Du, 0xBB467369u,
        0xBBF51AEBu, 0xBCA320B7u, 0xBD50868Cu, 0xBDFD4E20u, 0xBEA97922u, 0xBF550937u,
        0xC0000000u, 0xC0AA5F13u, 0xC1542803u, 0xC1FD5C5Au, 0xC2A5FD9Bu, 0xC34E0D42u,
        0xC3F58CC8u, 0xC49C7D9Bu, 0xC542E127u, 0xC5E8B8D0u, 0xC68E05F3u, 0xC732C9EBu,
        0xC7D7060Au, 0xC87ABB9Fu, 0xC91DEBF1u, 0xC9C09844u, 0xCA62C1D6u, 0xCB0469E2u,
        0xCBA5919Au, 0xCC463A2Fu, 0xCCE664CCu, 0xCD861298u, 0xCE2544B4u, 0xCEC3FC3Fu,
        0xCF623A51u, 0xD0000000u, 0xD09D4E5Cu, 0xD13A2674u, 0xD1D68950u, 0xD27277F6u,
        0xD30DF367u, 0xD3A8FCA2u, 0xD443949Fu, 0xD4DDBC57u, 0xD57774BCu, 0xD610BEBFu,
        0xD6A99B4Bu, 0xD7420B49u, 0xD7DA0FA1u, 0xD871A934u, 0xD908D8E3u, 0xD99F9F8Au,
        0xDA35FE02u, 0xDACBF523u, 0xDB6185C1u, 0xDBF6B0ACu, 0xDC8B76B4u, 0xDD1FD8A3u,
        0xDDB3D742u, 0xDE477359u, 0xDEDAADAAu, 0xDF6D86F7u, 0xE0000000u, 0xE092197Fu,
        0xE123D42Fu, 0xE1B530C9u, 0xE2463000u, 0xE2D6D289u, 0xE3671914u, 0xE3F70450u,
        0xE48694E9u, 0xE515CB8Au, 0xE5A4A8DAu, 0xE6332D81u, 0xE6C15A23u, 0xE74F2F61u,
        0xE7DCADDCu, 0xE869D634u, 0xE8F6A903u, 0xE98326E6u, 0xEA0F5074u, 0xEA9B2646u,
        0xEB26A8F0u, 0xEBB1D906u, 0xEC3CB71Au, 0xECC743BDu, 0xED517F7Du, 0xEDDB6AE7u,
        0xEE650686u, 0xEEEE52E4u, 0xEF77508Bu, 0xF0000000u, 0xF08861C8u, 0xF1107668u,
        0xF1983E62u, 0xF21FBA37u, 0xF2A6EA67u, 0xF32DCF6Fu, 0xF3B469CCu, 0xF43AB9FBu,
        0xF4C0C074u, 0xF5467DB2u, 0xF5CBF22Au, 0xF6511E55u, 0xF6D602A6u, 0xF75A9F91u,
        0xF7DEF58Au, 0xF8630501u, 0xF8E6CE67u, 0xF96A522Bu, 0xF9ED90BAu, 0xFA708A82u,
        0xFAF33FEEu, 0xFB75B169u, 0xFBF7DF5Cu, 0xFC79CA30u, 0xFCFB724Cu, 0xFD7CD817u,
        0xFDFDFBF5u, 0xFE7EDE4Cu, 0xFEFF7F7Fu, 0xFF7FDFEFu, 0x00000000u
    };
    uint32_t i = h >> 24;
    uint32_t v = FM_SQRT_NODE[i];
    uint32_t dv = FM_SQRT_NODE[i + 1u] - v; /* modulo 2^32: exact for i = 255 too */
    uint32_t g = v + (uint32_t)(((uint64_t)dv * (h & 0x00FFFFFFu)) >> 24);
    uint64_t y = (uint64_t)h << 32;
    uint32_t r = g + (uint32_t)((y - (uint64_t)g * g) >> 16) / ((g >> 15) | 1u);
    if (round_half) {
        while (FM_UNLIKELY((uint64_t)r * r - r >= y)) {
            r--;
        }
        while (FM_UNLIKELY((uint64_t)r * r + r < y)) {
            r++;
        }
    } else {
        while (FM_UNLIKELY((uint64_t)r * r > y)) {
            r--;
        }
        while (FM_UNLIKELY((uint64_t)r * r + 2u * (uint64_t)r < y)) {
            r++;
        }
    }
    return r;
}

/* The same integer as the digit-by-digit model (firmware_model/qsqrt.py): with c = clz(m)
 * (m in [1, 2^31)) and n = (32 + c) / 4, m 16^n = h 2^(32 - (c & 2)), h = m << (c & ~1) in
 * [2^30, 2^32), so a = isqrt(m 16^n) = floor(floor(sqrt(h 2^32)) / 2^((c & 2) / 2))
 * (floor of a floor); b = sqrt(a 2^32) rounded to nearest (a in [2^30, 2^32)); the result
 * floor((b + 2^(n-8)) / 2^(n-7)) = floor((t + 1) / 2) with t = b >> (n - 8), formed as
 * (t >> 1) + (t & 1) so that t = 2^32 - 1 (n = 8) does not overflow. */
uint32_t q29_root4_q24(uint32_t m)
{
    unsigned c;
    uint32_t a;
    uint32_t t;
    if (m == 0u) {
        return 0u;
    }
    c = fm_clz32(m);
    a = fm_sqrt_q16(m << (c & ~1u), false) >> ((c >> 1) & 1u);
    t = fm_sqrt_q16(a, true) >> (((32u + c) >> 2) - 8u);
    return (t >> 1) + (t & 1u);
}
