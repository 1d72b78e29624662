"""Integer arithmetic primitives: rounding shifts, int32 saturation, safe negation/abs.

Rounding rule (the only one in the firmware): round half up, i.e. add 2^(n-1) then
shift right arithmetically by n (`q_rshift_rnd`). For negative values this rounds ties
towards +infinity (-2.5 -> -2), exactly as C `(x + (1 << (n - 1))) >> n` on int64_t with
an arithmetic right shift (what GCC/Clang do on every MCU target; C99 leaves it
implementation-defined, so firmware/include/fm_qmath.h refuses to compile without it).

Saturation rule: results that must fit an int32 word go through `q32_sat`, which clamps
to [INT32_MIN, INT32_MAX] and counts the event in a `Diag` struct under a signal id.
INT32_MIN is never negated: `q32_sat_neg` / `q32_sat_abs` map it to INT32_MAX.

Python ints are unbounded; every helper documents the C width it stands for. Nothing
here allocates containers; Python int objects are the only allocation (C: registers).
"""

from __future__ import annotations

INT32_MAX = 0x7FFFFFFF
INT32_MIN = -0x80000000
UINT32_MASK = 0xFFFFFFFF
INT64_MAX = 0x7FFFFFFFFFFFFFFF
INT64_MIN = -0x8000000000000000


class Diag:
    """Saturation counters, one per signal id (C: `fm_diag_t`, uint32_t counts[FM_SIG_COUNT]).

    `counts` is a list preallocated at construction; the step only replaces its ints.
    `tick_events` counts saturations in the current tick (cleared by the step).
    """

    __slots__ = ("counts", "tick_events", "total")

    def __init__(self, n_signals: int) -> None:
        self.counts = [0] * n_signals
        self.tick_events = 0
        self.total = 0

    def reset(self) -> None:
        """Zero every counter (C: memset)."""
        counts = self.counts
        i = 0
        n = len(counts)
        while i < n:
            counts[i] = 0
            i += 1
        self.tick_events = 0
        self.total = 0


def q32_sat(d: Diag, sig: int, x: int) -> int:
    """Clamp an int64 value to int32, counting a saturation of signal `sig`.

    C: `static inline int32_t q32_sat(fm_diag_t *d, uint8_t sig, int64_t x)`.
    Format: unchanged (any Q format). Saturation: to [INT32_MIN, INT32_MAX], counted.
    """
    if x > INT32_MAX:
        d.counts[sig] += 1
        d.tick_events += 1
        d.total += 1
        return INT32_MAX
    if x < INT32_MIN:
        d.counts[sig] += 1
        d.tick_events += 1
        d.total += 1
        return INT32_MIN
    return x


def q32_clamp(x: int, lim: int) -> int:
    """Clamp to [-lim, lim] for a designed limit (supply, anti-windup), not an overflow.

    C: `static inline int32_t q32_clamp(int64_t x, int32_t lim)`, lim >= 0.
    Format: x and lim share one Q format. Never produces INT32_MIN (lim <= INT32_MAX).
    """
    if x > lim:
        return lim
    if x < -lim:
        return -lim
    return x


def q_rshift_rnd(x: int, n: int) -> int:
    """Shift right by n >= 1 with round half up: (x + 2^(n-1)) >> n.

    C: `static inline int64_t q_rshift_rnd(int64_t x, unsigned n)` (arithmetic shift).
    Format: Q(a.b) -> Q(a.(b-n)). No saturation (the int64 result is narrower than x).
    Caller guarantees x + 2^(n-1) does not overflow int64.
    """
    return (x + (1 << (n - 1))) >> n


def q_mul_rnd(a: int, b: int, n: int) -> int:
    """Product a*b in int64, shifted right by n >= 1 with round half up.

    C: `static inline int64_t q_mul_rnd(int32_t a, int32_t b, unsigned n)`:
    `((int64_t)a * b + (1LL << (n - 1))) >> n`. Formats: Q.fa * Q.fb -> Q.(fa+fb-n).
    No saturation: |a*b| <= 2^62 fits int64; callers saturate with q32_sat where the result
    must be a 32-bit word. Both operands must be int32 words: where the model passes a wider
    Python int (ONE_Q30 - cos, up to 2^31), the C forms the int64 product itself.
    """
    return (a * b + (1 << (n - 1))) >> n


def q32_sat_add(d: Diag, sig: int, a: int, b: int) -> int:
    """Saturating int32 addition a + b (same Q format), counted under `sig`.

    C: `static inline int32_t q32_sat_add(fm_diag_t *d, uint8_t sig, int32_t a, int32_t b)`
    (computed as `(int64_t)a + b`, then clamped: an int32 sum can overflow, undefined in C). libfixmath's fix16_sadd, without its in-band error value.
    """
    return q32_sat(d, sig, a + b)


def q32_sat_sub(d: Diag, sig: int, a: int, b: int) -> int:
    """Saturating int32 subtraction a - b (same Q format), counted under `sig`.

    C: `static inline int32_t q32_sat_sub(fm_diag_t *d, uint8_t sig, int32_t a, int32_t b)`,
    computed as `(int64_t)a - b`, then clamped.
    """
    return q32_sat(d, sig, a - b)


def q32_sat_neg(x: int) -> int:
    """-x for an int32, with -INT32_MIN saturated to INT32_MAX (never negates INT32_MIN).

    C: `static inline int32_t q32_sat_neg(int32_t x)`: `x == INT32_MIN ? INT32_MAX : -x`.
    """
    if x == INT32_MIN:
        return INT32_MAX
    return -x


def q32_sat_abs(x: int) -> int:
    """|x| for an int32, with |INT32_MIN| saturated to INT32_MAX.

    C: `static inline int32_t q32_sat_abs(int32_t x)`.
    """
    if x < 0:
        if x == INT32_MIN:
            return INT32_MAX
        return -x
    return x


def q_sgn(x: int) -> int:
    """Sign of x: -1, 0 or +1 (sgn(0) = 0, docs/ALGORITHM.md).

    C: `static inline int32_t q_sgn(int32_t x)`: `(x > 0) - (x < 0)`.
    """
    if x > 0:
        return 1
    if x < 0:
        return -1
    return 0


def q_scale_apply(x: int, mant: int, lsh: int, rsh: int) -> int:
    """Multiply by a normalised scale constant M * 2^(lsh - rsh), round half up.

    C: `static inline int64_t q_scale_apply(int32_t x, fm_scale_t k)` with
    k = {int32_t mant in [2^30, 2^31), uint8_t lsh, uint8_t rsh}, at most one shift non-zero:
    `rsh ? ((int64_t)x * mant + (1LL << (rsh - 1))) >> rsh : ((int64_t)x * mant) * (1LL << lsh)`
    (a multiplication, not `<< lsh`: x is negative whenever dc_r < dc_l, and shifting a
    negative int64 left is undefined in C). Headroom: |x| <= 2^24, lsh <= 7.
    Used for geometry scales (counts -> m/s, m, turns) whose magnitude depends on the
    configuration, so they keep 31 significant bits whatever the encoder or wheel size.
    No saturation here; the caller saturates or keeps the int64.
    """
    if rsh:
        return (x * mant + (1 << (rsh - 1))) >> rsh
    return (x * mant) << lsh


def s32_from_u32(x: int) -> int:
    """Reinterpret a uint32 bit pattern as int32 (two's complement).

    C: `static inline int32_t s32_from_u32(uint32_t x)`: `x <= INT32_MAX ? (int32_t)x :
    -(int32_t)~x - 1` (a plain `(int32_t)x` of a value above INT32_MAX is
    implementation-defined). Input: any int, reduced modulo 2^32 first.
    """
    x &= UINT32_MASK
    if x > INT32_MAX:
        return x - 0x100000000
    return x
