"""Float <-> integer conversions at the controller boundary (host side, floats allowed).

Not a runtime module: the MCU receives integers (counts over CAN, an on-board planner's
integer reference). These helpers turn a float RefSample/pose into the runtime's input
formats and the runtime's outputs back into SI floats, rounding half up, saturating to
the word (a reference far outside its format is clamped, never wrapped).
"""

from __future__ import annotations

import math

from firmware_model import qformats as qf

_I32_MAX = (1 << 31) - 1
_I32_MIN = -(1 << 31)
TWO_PI = 2.0 * math.pi


def to_q32(value: float, frac: int) -> int:
    """round(value 2^frac) half up, clamped to int32 (non-finite -> 0)."""
    if not math.isfinite(value):
        return 0
    q = math.floor(value * (1 << frac) + 0.5)
    return max(_I32_MIN, min(_I32_MAX, q))


def from_q(q: int, frac: int) -> float:
    """q 2^-frac as a float."""
    return math.ldexp(float(q), -frac)


def angle_to_bam(theta_rad: float) -> int:
    """theta [rad] -> uint32 binary angle (2^32 = one turn), round half up."""
    if not math.isfinite(theta_rad):
        return 0
    return math.floor((theta_rad / TWO_PI) * 4294967296.0 + 0.5) & 0xFFFFFFFF


def angle_to_turns48(theta_rad: float) -> tuple[int, int]:
    """theta [rad] -> (turns, fraction in 2^-48 turn) with the fraction in [0, 2^48)."""
    t = theta_rad / TWO_PI
    turns = math.floor(t)
    frac = math.floor((t - turns) * (1 << qf.FRAC_TURN_ACC) + 0.5)
    if frac >= 1 << qf.FRAC_TURN_ACC:
        frac -= 1 << qf.FRAC_TURN_ACC
        turns += 1
    return turns, frac


def turns48_to_angle(turns: int, frac48: int) -> float:
    """Unwrapped heading [rad] from (turns, 2^-48 fraction)."""
    return TWO_PI * (turns + math.ldexp(float(frac48), -qf.FRAC_TURN_ACC))
