"""sin/cos of a binary angle (BAM32) in Q1.30, from a quarter-wave table.

Angles are uint32 binary angles: 2^32 is one turn, so wrapping is free (C unsigned
overflow) and there is no "pi" constant to round. A signed int32 BAM is the same angle
in [-pi, pi). Between table nodes the value is a second-order Taylor step from the
nearest node, using the table itself for the derivative (cos = sin mirrored):
sin(x_i + d) = s_i + c_i d - s_i d^2 / 2 (remainder |c d^3 / 6| < 0.08 LSB).
"""

from __future__ import annotations

from firmware_model.sin_table_q30 import SIN_Q30

BAM_QUARTER = 1 << 30  # pi/2 as a BAM32 angle
BAM_MASK = 0xFFFFFFFF
_QUAD_MASK = BAM_QUARTER - 1
_NODE_SHIFT = 20  # 2^30 / 2^20 = 1024 intervals per quarter wave
_NODE_HALF = 1 << (_NODE_SHIFT - 1)
_N_NODES = 1 << 10
PI_Q29 = 1686629713  # round(pi 2^29)


def _q30_sin_quarter(ph: int) -> int:
    """sin(ph (2 pi / 2^32)) for a phase 0 <= ph <= 2^30 (first quadrant), Q1.30 >= 0.

    C: `static int32_t q30_sin_quarter(uint32_t ph)`. Intermediates in Q.40 (int64).
    Rounding: each product rounded half up to Q.40, the sum rounded half up to Q.30.
    """
    i = (ph + _NODE_HALF) >> _NODE_SHIFT  # nearest node, 0..1024
    dl = ph - (i << _NODE_SHIFT)  # [-2^19, 2^19): offset in BAM units
    s = SIN_Q30[i]
    c = SIN_Q30[_N_NODES - i]
    d40 = (dl * PI_Q29 + (1 << 19)) >> 20  # offset in rad, Q.40: dl 2 pi 2^8 = dl pi 2^9
    sq40 = (d40 * d40 + (1 << 39)) >> 40  # d^2, Q.40
    acc = (s << 10) + ((c * d40 + (1 << 29)) >> 30) - ((s * sq40 + (1 << 30)) >> 31)
    return (acc + (1 << 9)) >> 10


def q30_sin(a: int) -> int:
    """sin of a BAM32 angle, Q1.30 in [-2^30, 2^30].

    C: `int32_t q30_sin(uint32_t a)`. Input: any int, taken modulo 2^32 (a signed
    int32 BAM works too). Rounding: half up (see _q30_sin_quarter); max error ~1 LSB.
    Saturation: none needed; the result never exceeds 1.0 = 2^30 in magnitude, and only
    values in [0, 2^30] are negated.
    """
    a &= BAM_MASK
    quad = a >> 30
    p = a & _QUAD_MASK
    if quad == 0:
        return _q30_sin_quarter(p)
    if quad == 1:
        return _q30_sin_quarter(BAM_QUARTER - p)
    if quad == 2:
        return -_q30_sin_quarter(p)
    return -_q30_sin_quarter(BAM_QUARTER - p)


def q30_cos(a: int) -> int:
    """cos of a BAM32 angle, Q1.30: sin(a + pi/2). C: `int32_t q30_cos(uint32_t a)`."""
    return q30_sin(a + BAM_QUARTER)
