"""Q formats of every runtime signal and constant (fraction-bit counts; ints only).

Notation Qm.f: a signed 32-bit word (unless stated) with m integer and f fraction bits,
m + f = 31, value = word 2^-f. Negative m (e.g. Q-1.32) means the word holds only
fractions of a unit. The table with units, ranges and resolutions is docs/FIXED_POINT.md.
"""

from __future__ import annotations

FRAC_VEL = 24  # Q7.24: v, w [m/s, rad/s], x1, x1hat, e1, eps, s, v_p, w_p, v_r, w_r; also e_x, e_y [m]
FRAC_ACC = 20  # Q11.20: x2hat, Vdot_p [m/s^2, rad/s^2], ESO/SMC sums, h3
FRAC_FAL = 29  # Q2.29: fal outputs
FRAC_INT = 27  # Q4.27: SMC integral of fal
FRAC_VOLT = 21  # Q10.21: u_r, u_l, u1, u2 [V], supply
FRAC_POS = 20  # Q11.20: x_r, y_r, COM pose x, y [m]
FRAC_POS_ACC = 32  # int64 Q31.32: odometry axle-midpoint accumulators x_o, y_o; per-tick ds [m]
FRAC_TRIG = 30  # Q1.30: sin, cos
FRAC_TURN_ACC = 48  # int64: heading accumulator, 2^48 = one turn (fraction kept in [0, 2^48))
FRAC_GAIN = 21  # Q10.21: k1, k2, k3, h1, h2, beta2*T
FRAC_BETA1 = 16  # Q15.16: beta1
FRAC_B0 = 24  # Q7.24: b0, 1/b0
FRAC_T = 31  # Q0.31: T = 1/inner_hz [s]
FRAC_D = 30  # Q1.30: load offset d [m]
FRAC_PLL = 16  # Q15.16: PLL angle offset q [counts] and speed om [counts/tick], per wheel
FRAC_PLL_GAIN = 30  # Q1.30: PLL gains a = kp T, b = ki T^2 (both <= 1)
MASK24 = (1 << 24) - 1
HALF24 = 1 << 23
MOD24 = 1 << 24
MASK32 = 0xFFFFFFFF
MASK48 = (1 << 48) - 1
