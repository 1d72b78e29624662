"""Integer square roots and the fourth root used by fal(., sigma = 0.25).

No division, no tables: the classic digit-by-digit (restoring) square root, as a C port
would write it for a Cortex-M without a 64-bit divider.
"""

from __future__ import annotations


def isqrt_u64(x: int) -> int:
    """floor(sqrt(x)) for 0 <= x < 2^64, digit by digit (two result bits per iteration pair).

    C: `uint32_t isqrt_u64(uint64_t x)`, res and bit uint64 (res + bit exceeds 32 bits).
    Format-agnostic: sqrt of Q.2f is Q.f. Rounding: floor (exact integer square root).
    Never saturates (result < 2^32). Any exact method gives the same integer: the C
    (firmware/src/fm_qsqrt.c) uses a CLZ shift, a 32-bit Newton root and a +/-1 fix-up.
    """
    res = 0
    bit = 1 << 62
    while bit > x:
        bit >>= 2
    while bit:
        t = res + bit
        if x >= t:
            x -= t
            res = (res >> 1) + bit
        else:
            res >>= 1
        bit >>= 2
    return res


def q29_root4_q24(m: int) -> int:
    """m^(1/4) for a magnitude m in Q7.24 (0 <= m <= INT32_MAX), result in Q2.29.

    C: `uint32_t q29_root4_q24(uint32_t m)`; `m << 4n`, `a << 32`, `b`, `b * b` are uint64
    (b reaches 2^32 after the rounding step).
    Method: normalise by a power of 16 so that m << 4n lies in
    [2^60, 2^64); a = isqrt(m << 4n) = sqrt(m) 2^(2n) in [2^30, 2^32); b = sqrt(a << 32),
    rounded to nearest, = m^(1/4) 2^(n + 16) in [2^31, 2^32]; the result is
    b >> (n - 7) with round half up (n is in [8, 15] for m < 2^31).
    Rounding: nearest for b, then half up for the final shift (error <= ~1 LSB of Q2.29).
    Saturation: none needed: (2^31)^(1/4) 2^23 < 2^31. m = 0 returns 0.
    """
    if m <= 0:
        return 0
    n = (64 - m.bit_length()) >> 2  # C: (64 - (32 - __builtin_clz(m))) >> 2
    a = isqrt_u64(m << (n << 2))
    x = a << 32
    b = isqrt_u64(x)
    if x - b * b > b:  # x >= (b + 1/2)^2  <=>  x - b^2 > b  (integers): round to nearest
        b += 1
    return (b + (1 << (n - 8))) >> (n - 7)
