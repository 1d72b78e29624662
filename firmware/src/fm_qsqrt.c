/* Integer square root and fourth root (see fm_qsqrt.h). */
#include "fm_qsqrt.h"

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

/* isqrt_u64's body, kept a function of its own (Eva's harness and tests name it); GCC
 * inlines it into isqrt_u64. The fourth root below no longer uses a square root. */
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

/* The same integers as the model (firmware_model/qsqrt.py), step by step: c = clz(m) in
 * [1, 31] (m in [1, 2^31)), xn = m << c has bit 31 set; m 16^(c >> 2) = u 2^28 with u in
 * [1, 16); i = 64 j + k with j = 3 - (c & 3) the octave of u and k the 6 bits of xn below
 * its leading one (i <= 255: FM_ROOT4[2 i .. 2 i + 2] is inside the table, the nodes Y_i,
 * Y_(i+1) and between them (C_i << 16) | D_i); t = xn << 7 the Q0.32 position tau in the
 * interval. h = floor(t (2^32 - t) / 2^32) <= 2^30 (0u - t is 2^32 - t
 * modulo 2^32, and 0 at t = 0, where the product is 0 anyway); s = 2^30 - (t >> 1) in
 * (-2^30, 2^30] and v = floor(h s / 2^32) are int32. The sum d t + 2 C h + D v is
 * non-negative and below d 2^32 (4 C + D < d), formed modulo 2^64 (the int64 D v converted
 * to uint64), so r = Y[i] + (sum >> 32) < Y[i] + d <= 2^32: no wrap (d, the rise to the
 * next node, is formed modulo 2^32: exact for i = 255 too, whose far node is stored as 0).
 * Products: UMULL, UMLAL, SMULL, SMLAL; one base address (node) for the three words. The
 * result is r / 2^((c >> 2) + 1) rounded half up, (q + 1) >> 1 with q = r >> (c >> 2): q + 1 cannot
 * wrap (c >> 2 = 0 means c <= 3, u < 8 and r < 1.69 2^31; otherwise q < 2^31). */
uint32_t q29_root4_q24(uint32_t m)
{
    /* The fourth root's table (generated; the values of firmware_model/root4_table.py). */
    /* BEGIN GENERATED fourth-root table (python -m firmware_model.gen_tables; do not edit) */
    /* FM_ROOT4[2 i] = Y_i = round(u_i^(1/4) 2^31) mod 2^32 at u_i = 2^j (1 + k/64), i = 64 j + k,
     * u_256 = 16 (FM_ROOT4[512] = Y_256 = 2^32 wraps to 0: only its difference with Y_255 is
     * read, modulo 2^32); FM_ROOT4[2 i + 1] = (C_i << 16) | D_i, interval i's quadratic and
     * cubic terms. Interleaved so that one base address reaches a whole interval. The values
     * of firmware_model/root4_table.py (firmware_model/gen_tables.py, root4_tables). */
    static const uint32_t FM_ROOT4[513] = {
        0x80000000u, 0x5EB4036Au, 0x807F41BBu, 0x5C30034Eu, 0x80FD0DB5u, 0x59C70320u,
        0x81796DC7u, 0x5776030Au, 0x81F46B67u, 0x553D02E6u, 0x826E0FA6u, 0x531B02C9u,
        0x82E6633Bu, 0x510D02B5u, 0x835D6E86u, 0x4F140290u, 0x83D33992u, 0x4D2E027Eu,
        0x8447CC1Fu, 0x4B5A0261u, 0x84BB2DA0u, 0x4998024Bu, 0x852D6543u, 0x47E5023Bu,
        0x859E79F3u, 0x46420223u, 0x860E725Au, 0x44AE0217u, 0x867D54E7u, 0x432701FEu,
        0x86EB27CDu, 0x41AF01EDu, 0x8757F10Au, 0x404301DEu, 0x87C3B667u, 0x3EE401C8u,
        0x882E7D7Au, 0x3D9001BEu, 0x88984BABu, 0x3C4701B0u, 0x89012633u, 0x3B0901A4u,
        0x89691220u, 0x39D40198u, 0x89D01456u, 0x38AA017Fu, 0x8A363190u, 0x378A017Bu,
        0x8A9B6E66u, 0x36720172u, 0x8AFFCF49u, 0x35630163u, 0x8B635887u, 0x345B015Fu,
        0x8BC60E4Eu, 0x335B0153u, 0x8C27F4AAu, 0x3264013Cu, 0x8C890F88u, 0x31730143u,
        0x8CE962BBu, 0x308A012Bu, 0x8D48F1F4u, 0x2FA8012Eu, 0x8DA7C0CEu, 0x2ECB0123u,
        0x8E05D2C6u, 0x2DF50118u, 0x8E632B41u, 0x2D250110u, 0x8EBFCD8Cu, 0x2C5A0110u,
        0x8F1BBCDDu, 0x2B9500FCu, 0x8F76FC51u, 0x2AD600FBu, 0x8FD18EF3u, 0x2A1B00F8u,
        0x902B77B7u, 0x296500F3u, 0x9084B97Du, 0x28B400E6u, 0x90DD5711u, 0x280800E2u,
        0x9135532Eu, 0x276000DFu, 0x918CB07Cu, 0x26BD00D5u, 0x91E37191u, 0x261D00D8u,
        0x923998F4u, 0x258100CBu, 0x928F2919u, 0x24EA00BFu, 0x92E42466u, 0x245600CCu,
        0x93388D34u, 0x23C600B8u, 0x938C65C8u, 0x233A00BBu, 0x93DFB05Eu, 0x22B000B1u,
        0x94326F21u, 0x222B00B2u, 0x9484A431u, 0x21A700B3u, 0x94D651A0u, 0x212700A1u,
        0x95277972u, 0x20AA00A9u, 0x95781DA3u, 0x2031009Bu, 0x95C8401Fu, 0x1FB900A6u,
        0x9617E2CBu, 0x1F440093u, 0x9667077Cu, 0x1ED2009Eu, 0x96B5B002u, 0x1E63008Au,
        0x9703DE1Du, 0x1DF60097u, 0x97519389u, 0x1D8B008Cu, 0x979ED1F3u, 0x1D230082u,
        0x97EB9B01u, 0x1CBD0090u, 0x9837F052u, 0x709F040Du, 0x98CF45FDu, 0x6DA203E6u,
        0x9964DF2Fu, 0x6AC303C0u, 0x99F8C7A0u, 0x6802039Eu, 0x9A8B0A8Eu, 0x655D0375u,
        0x9B1BB2C2u, 0x62D40348u, 0x9BAACA98u, 0x60640334u, 0x9C385C07u, 0x5E0B0310u,
        0x9CC470A0u, 0x5BC902F4u, 0x9D4F1199u, 0x599C02D8u, 0x9DD847CFu, 0x578402C5u,
        0x9E601BCCu, 0x557E02A4u, 0x9EE695C8u, 0x538C0288u, 0x9F6BBDB1u, 0x51AC0272u,
        0x9FEF9B2Du, 0x4FDD025Fu, 0xA072359Du, 0x4E1C0253u, 0xA0F39421u, 0x4C6B0232u,
        0xA173BD98u, 0x4ACA0223u, 0xA1F2B8A9u, 0x49350218u, 0xA2708BC1u, 0x47AE01FEu,
        0xA2ED3D15u, 0x463401EAu, 0xA368D2A8u, 0x44C701E0u, 0xA3E3524Cu, 0x436301DCu,
        0xA45CC1A3u, 0x420B01C0u, 0xA4D5261Fu, 0x40BE01B1u, 0xA54C850Au, 0x3F7C01ACu,
        0xA5C2E384u, 0x3E430199u, 0xA6384683u, 0x3D130192u, 0xA6ACB2D9u, 0x3BEC017Eu,
        0xA7202D31u, 0x3ACE017Eu, 0xA792BA16u, 0x39B80167u, 0xA8045DEDu, 0x38AC015Fu,
        0xA8751CFEu, 0x37A6015Cu, 0xA8E4FB71u, 0x36A60154u, 0xA953FD4Fu, 0x35AF013Cu,
        0xA9C22683u, 0x34BF013Du, 0xAA2F7AE0u, 0x33D4013Du, 0xAA9BFE1Cu, 0x32F00126u,
        0xAB07B3D1u, 0x32130121u, 0xAB729F84u, 0x313A0121u, 0xABDCC4A1u, 0x30680113u,
        0xAC46267Bu, 0x2F9B010Eu, 0xACAEC851u, 0x2ED3010Cu, 0xAD16AD4Cu, 0x2E100100u,
        0xAD7DD87Fu, 0x2D5300F4u, 0xADE44CEAu, 0x2C9A00F7u, 0xAE4A0D7Bu, 0x2BE600EFu,
        0xAEAF1D0Bu, 0x2B3600E7u, 0xAF137E62u, 0x2A8A00E3u, 0xAF773437u, 0x29E300D8u,
        0xAFDA412Fu, 0x294100D4u, 0xB03CA7E0u, 0x28A200D3u, 0xB09E6AD0u, 0x280600CDu,
        0xB0FF8C75u, 0x276D00CCu, 0xB1600F37u, 0x26D800C7u, 0xB1BFF56Fu, 0x264700BEu,
        0xB21F4168u, 0x25BA00B3u, 0xB27DF560u, 0x252F00BEu, 0xB2DC138Au, 0x24A700AFu,
        0xB3399E08u, 0x242300B3u, 0xB39696F4u, 0x23A100A8u, 0xB3F30059u, 0x232200A9u,
        0xB44EDC39u, 0x22A600A4u, 0xB4AA2C89u, 0x222D009Fu, 0xB504F334u, 0x85EE04DCu,
        0xB5B8EB13u, 0x825F04A3u, 0xB66AD25Fu, 0x7EF7046Du, 0xB71AB708u, 0x7BB1044Eu,
        0xB7C8A66Eu, 0x788C0415u, 0xB874AD63u, 0x758703FCu, 0xB91ED83Cu, 0x72A003C3u,
        0xB9C732CDu, 0x6FD603AAu, 0xBA6DC87Bu, 0x6D260382u, 0xBB12A438u, 0x6A900361u,
        0xBBB5D08Fu, 0x68130346u, 0xBC5757A7u, 0x65AC0323u, 0xBCF74347u, 0x635C0305u,
        0xBD959CDDu, 0x612002F3u, 0xBE326D82u, 0x5EF802CBu, 0xBECDBDFAu, 0x5CE402C1u,
        0xBF6796C0u, 0x5AE1029Fu, 0xC0000000u, 0x58EF0290u, 0xC09701A3u, 0x570F026Eu,
        0xC12CA34Bu, 0x553E0269u, 0xC1C0EC5Eu, 0x537C0248u, 0xC253E3FFu, 0x51C90240u,
        0xC2E5911Bu, 0x50230229u, 0xC375FA63u, 0x4E8A021Au, 0xC4052654u, 0x4CFE0203u,
        0xC4931B36u, 0x4B7F01F5u, 0xC51FDF21u, 0x4A0B01EAu, 0xC5AB77FDu, 0x48A201DCu,
        0xC635EB84u, 0x474301D2u, 0xC6BF3F45u, 0x45EF01B6u, 0xC74778A3u, 0x44A501B5u,
        0xC7CE9CDDu, 0x436501A1u, 0xC854B107u, 0x422D019Bu, 0xC8D9BA13u, 0x40FD0196u,
        0xC95DBCCEu, 0x3FD60180u, 0xC9E0BDE1u, 0x3EB80179u, 0xCA62C1D7u, 0x3DA2016Bu,
        0xCAE3CD19u, 0x3C930166u, 0xCB63E3F3u, 0x3B8B015Cu, 0xCBE30A92u, 0x3A8A0151u,
        0xCC614507u, 0x39900149u, 0xCCDE9748u, 0x389D0140u, 0xCD5B0530u, 0x37B00139u,
        0xCDD69281u, 0x36C80132u, 0xCE5142E4u, 0x35E70128u, 0xCECB19EAu, 0x350B011Bu,
        0xCF441B0Du, 0x34350122u, 0xCFBC49B3u, 0x3364010Cu, 0xD033A928u, 0x32980116u,
        0xD0AA3CA9u, 0x31D00101u, 0xD1200759u, 0x310E0106u, 0xD1950C4Du, 0x305000F7u,
        0xD2094E83u, 0x2F9700F7u, 0xD27CD0EAu, 0x2EE200EBu, 0xD2EF965Du, 0x2E3200E8u,
        0xD361A1A8u, 0x2D8600DFu, 0xD3D2F585u, 0x2CDD00E4u, 0xD44394A0u, 0x2C3700DCu,
        0xD4B38193u, 0x2B9600D3u, 0xD522BEEAu, 0x2AF900CCu, 0xD5914F23u, 0x2A5F00CBu,
        0xD5FF34AEu, 0x29C800CAu, 0xD66C71EDu, 0x293400C3u, 0xD6D90934u, 0x28A400BFu,
        0xD744FCCBu, 0x9F4505C6u, 0xD81B01CAu, 0x9B0A0587u, 0xD8EE9234u, 0x96FC0542u,
        0xD9BFBE9Bu, 0x93180518u, 0xDA8E96E7u, 0x8F5B04E7u, 0xDB5B2A59u, 0x8BC404ACu,
        0xDC258797u, 0x88510482u, 0xDCEDBCB7u, 0x84FF045Eu, 0xDDB3D743u, 0x81CD0428u,
        0xDE77E43Fu, 0x7EBA0408u, 0xDF39F036u, 0x7BC303E6u, 0xDFFA073Au, 0x78E803B6u,
        0xE0B834EBu, 0x76290398u, 0xE1748481u, 0x73810382u, 0xE22F00CDu, 0x70F00356u,
        0xE2E7B43Cu, 0x6E770345u, 0xE39EA8E3u, 0x6C13031Bu, 0xE453E87Au, 0x69C4030Fu,
        0xE5077C6Au, 0x678802E5u, 0xE5B96DC6u, 0x655F02DAu, 0xE669C55Au, 0x634802BCu,
        0xE7188BA4u, 0x614202ABu, 0xE7C5C8DFu, 0x5F4C0294u, 0xE8718501u, 0x5D670277u,
        0xE91BC7C0u, 0x5B90026Eu, 0xE9C49897u, 0x59C70259u, 0xEA6BFEC3u, 0x580C0246u,
        0xEB12014Au, 0x5660022Cu, 0xEBB6A6FBu, 0x54BF022Au, 0xEC59F674u, 0x532A0213u,
        0xECFBF61Du, 0x51A10206u, 0xED9CAC31u, 0x502401EDu, 0xEE3C1EBBu, 0x4EB201EAu,
        0xEEDA539Du, 0x4D4A01D7u, 0xEF77508Bu, 0x4BEB01D3u, 0xF0131B13u, 0x4A9601C1u,
        0xF0ADB899u, 0x494B01AAu, 0xF1472E5Cu, 0x480A01A8u, 0xF1DF8179u, 0x46D0019Cu,
        0xF276B6E7u, 0x459E019Bu, 0xF30CD37Du, 0x4475017Fu, 0xF3A1DBEEu, 0x43530183u,
        0xF435D4D3u, 0x42380176u, 0xF4C8C2A2u, 0x41250165u, 0xF55AA9B5u, 0x401A015Eu,
        0xF5EB8E4Bu, 0x3F150159u, 0xF67B7487u, 0x3E160150u, 0xF70A6071u, 0x3D1D0148u,
        0xF79855F8u, 0x3C2B013Eu, 0xF82558F2u, 0x3B3E0139u, 0xF8B16D1Eu, 0x3A570131u,
        0xF93C9623u, 0x39760127u, 0xF9C6D792u, 0x38990123u, 0xFA5034E7u, 0x37C20123u,
        0xFAD8B189u, 0x36EF0114u, 0xFB6050C9u, 0x36220107u, 0xFBE715E6u, 0x355A0111u,
        0xFC6D040Eu, 0x34950101u, 0xFCF21E58u, 0x33D500FFu, 0xFD7667CDu, 0x331A00F0u,
        0xFDF9E362u, 0x326400F1u, 0xFE7C93FEu, 0x31B000EEu, 0xFEFE7C76u, 0x310100E6u,
        0xFF7F9F8Fu, 0x305500E7u, 0x00000000u,
    };
    /* END GENERATED fourth-root table */
    unsigned c;
    uint32_t xn;
    uint32_t i;
    uint32_t t;
    const uint32_t *node;
    uint32_t y0;
    uint32_t cd;
    uint32_t d;
    uint32_t h;
    int32_t s;
    int32_t v;
    int32_t dd;
    uint64_t sum;
    uint32_t r;
    uint32_t q;
    if (m == 0u) {
        return 0u;
    }
    c = fm_clz32(m);
    xn = m << c;
    i = ((3u - (c & 3u)) << 6) | ((xn >> 25) & 63u);
    t = xn << 7;
    node = &FM_ROOT4[2u * i];
    y0 = node[0];
    cd = node[1];
    d = node[2] - y0;
    h = (uint32_t)(((uint64_t)t * (0u - t)) >> 32);
    s = (int32_t)0x40000000 - (int32_t)(t >> 1);
    v = (int32_t)(((int64_t)(int32_t)h * s) >> 32);
    dd = (int32_t)(cd & 0xFFFFu);
    FM_I32_REG(dd); /* GCC for Arm: one SMLAL for D v (it would widen dd as unsigned) */
    sum = (uint64_t)d * t + (uint64_t)(cd >> 16) * (h << 1) + (uint64_t)((int64_t)dd * v);
    r = y0 + (uint32_t)(sum >> 32);
    q = r >> (c >> 2);
    return (q + 1u) >> 1;
}
