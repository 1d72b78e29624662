"""cos/sin of an RK4 stage heading from the step's first heading: a small rotation.

The plant's and the reference's RK4 stages need (cos, sin) of th + a, where (cos th,
sin th) is already known and a = (h/2) w or h w is tiny (h = 0.25 ms: |a| < 1e-3 at
4 rad/s). Rotating by a costs a few multiplies; a libm call costs ~8 ns, and the
per-stage calls were most of the batch simulator's time (sim.batch, sim.batch_numba).

For |a| <= ROT_MAX_RAD the Taylor polynomials below are exact to below half an ulp of 1
(truncation a^8/8! = 2.5e-21 at 0.01 rad); the rotated pair then differs from
libm(cos(th + a)) by a few ulps. Past ROT_MAX_RAD (a diverging lane, a wheel at
> 80 rad/s) the stage heading goes to libm instead. The operation order here is the
contract: sim.batch (numpy) and sim.batch_numba repeat it so the engines stay bit-equal
to the scalar simulator.
"""

from __future__ import annotations

import math

ROT_MAX_RAD = 0.01
C2 = 0.5
C4 = 1.0 / 24.0
C6 = 1.0 / 720.0
S3 = 1.0 / 6.0
S5 = 1.0 / 120.0
S7 = 1.0 / 5040.0


def rotate(c: float, s: float, a: float, th_a: float) -> tuple[float, float]:
    """(cos th_a, sin th_a) for th_a = th + a, given (c, s) = (cos th, sin th)."""
    if abs(a) <= ROT_MAX_RAD:
        a2 = a * a
        ca = 1.0 - a2 * (C2 - a2 * (C4 - a2 * C6))
        sa = a * (1.0 - a2 * (S3 - a2 * (S5 - a2 * S7)))
        return c * ca - s * sa, s * ca + c * sa
    return math.cos(th_a), math.sin(th_a)
