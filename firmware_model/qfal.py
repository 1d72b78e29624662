"""Han's fal(e, sigma, delta) for sigma = 0.25 in fixed point.

fal(e) = e delta^(sigma - 1) for |e| <= delta, |e|^sigma sgn(e) otherwise.
Input e in Q7.24 (a velocity-like error), output in Q2.29. delta^(sigma - 1) is a
build-time scale constant (mantissa + shift, 31 significant bits) that already contains
the Q7.24 -> Q2.29 change of format, so the linear branch is a single rounded product.
The power branch is q29_root4_q24 (nested integer square roots).
"""

from __future__ import annotations

from firmware_model.qmath import q32_sat_abs
from firmware_model.qsqrt import q29_root4_q24


def q29_fal_q24(e: int, delta: int, dinv_mant: int, dinv_rsh: int) -> int:
    """fal(e, 0.25, delta): e Q7.24, delta Q7.24 (> 0), result Q2.29.

    C: `int32_t q29_fal_q24(int32_t e, int32_t delta, fm_scale_t dinv)`, dinv =
    delta^(-0.75) 2^5 as mantissa in [2^30, 2^31) and right shift dinv_rsh.
    Rounding: half up in both branches. Saturation: none needed: |e| <= delta gives
    |result| <= delta^0.25 2^29, and |e|^0.25 <= 128^0.25 < 4. |INT32_MIN| is taken as
    INT32_MAX (q32_sat_abs), never negated.
    """
    m = q32_sat_abs(e)
    if m <= delta:
        return (e * dinv_mant + (1 << (dinv_rsh - 1))) >> dinv_rsh
    r = q29_root4_q24(m)
    if e < 0:
        return -r
    return r
