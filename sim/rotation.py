"""cos/sin of theta + delta from cos/sin of theta, for the RK4 stages of the plant and the reference.

An RK4 step needs the heading's cos/sin at four stages theta + delta_i (delta_i = h w_i / 2
or h w_i, a few milliradians) and at theta_i + alpha. Rotating (cos theta, sin theta) by
delta_i (short Taylor series of cos/sin delta_i) and by alpha (its cos/sin computed once)
replaces 14 of the 16 libm cos/sin calls per step with a few multiplications; libm trig
was nearly all of the batch simulator's time. The result differs from cos(theta + delta)
by an ulp or two, far below the model's accuracy.

Only +, -, * and libm cos/sin are used, in a fixed order, so sim.plant / sim.reference
(Python floats), sim.batch (numpy) and sim.batch_numba give the same bits.
"""

from __future__ import annotations

import math

# |delta| up to this uses the series (truncation error < 1e-21 relative); beyond it
# (a spinning, diverging robot) libm's cos/sin.
SMALL_ANGLE_RAD = 0.05
S3 = -1.0 / 6.0
S5 = 1.0 / 120.0
S7 = -1.0 / 5040.0
S9 = 1.0 / 362880.0
C2 = -0.5
C4 = 1.0 / 24.0
C6 = -1.0 / 720.0
C8 = 1.0 / 40320.0
C10 = -1.0 / 3628800.0


def small_cos_sin(d: float) -> tuple[float, float]:
    """(cos d, sin d): the series for |d| <= SMALL_ANGLE_RAD, libm beyond."""
    if abs(d) <= SMALL_ANGLE_RAD:
        z = d * d
        return 1.0 + z * (C2 + z * (C4 + z * (C6 + z * (C8 + z * C10)))), d + d * z * (S3 + z * (S5 + z * (S7 + z * S9)))
    return math.cos(d), math.sin(d)


def rotate(c: float, s: float, d: float) -> tuple[float, float]:
    """(cos(t + d), sin(t + d)) from (c, s) = (cos t, sin t)."""
    cd, sd = small_cos_sin(d)
    return c * cd - s * sd, s * cd + c * sd
