/* fm_contract_check.c: checks, over every input, the two ACSL postconditions that Frama-C
 * Eva reports as "unknown" (it cannot bound a result through the Newton loops or from the
 * fourth root's table) and uses as hypotheses (firmware/eva.py, docs/FIRMWARE.md "Eva").
 * Built by tests/firmware/test_eva.py with the firmware's own flags; it includes fm_qsqrt.c
 * to reach the static isqrt_u32_hi.
 *   hi:    isqrt_u32_hi(y) = floor(sqrt(y)), in [2^15, 2^16), for every y in [2^30, 2^32)
 *          (3 2^30 inputs, ~15 s at -O2 on one x86 core)
 *   root4: q29_root4_q24(m) <= 1805811301 for every m in [0, INT32_MAX], and the result is
 *          monotone (never below that of m - 1): 2^31 inputs, ~10 s
 * Prints "ok <mode> max=<largest result>" and exits 0, or names the first failure, exit 1. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "../src/fm_qsqrt.c"

static int check_hi(void)
{
    uint64_t y;
    uint32_t root = 32768u; /* floor(sqrt(y)), stepped up with y */
    uint32_t max = 0u;
    for (y = 0x40000000u; y <= 0xFFFFFFFFu; y++) {
        uint32_t g;
        while ((uint64_t)(root + 1u) * (root + 1u) <= y) {
            root++;
        }
        g = isqrt_u32_hi((uint32_t)y);
        if (g != root || g < 32768u || g > 65535u) {
            printf("isqrt_u32_hi(%llu) = %lu, floor(sqrt) = %lu\n", (unsigned long long)y, (unsigned long)g,
                   (unsigned long)root);
            return 1;
        }
        max = g > max ? g : max;
    }
    printf("ok hi max=%lu\n", (unsigned long)max);
    return 0;
}

static int check_root4(void)
{
    uint32_t m;
    uint32_t max = 0u;
    uint32_t prev = 0u;
    for (m = 0u; m <= 0x7FFFFFFFu; m++) {
        uint32_t q = q29_root4_q24(m);
        if (q > 1805811301u) {
            printf("q29_root4_q24(%lu) = %lu > 1805811301\n", (unsigned long)m, (unsigned long)q);
            return 1;
        }
        if (q < prev) {
            printf("q29_root4_q24(%lu) = %lu < %lu at m - 1\n", (unsigned long)m, (unsigned long)q,
                   (unsigned long)prev);
            return 1;
        }
        prev = q;
        max = q > max ? q : max;
    }
    printf("ok root4 max=%lu\n", (unsigned long)max);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc == 2 && strcmp(argv[1], "hi") == 0) {
        return check_hi();
    }
    if (argc == 2 && strcmp(argv[1], "root4") == 0) {
        return check_root4();
    }
    printf("usage: fm_contract_check hi|root4\n");
    return 2;
}
