"""Han's fal function and the sign convention of docs/ALGORITHM.md (pure float math)."""

from __future__ import annotations


def sgn(x: float) -> float:
    """Sign with sgn(0) = 0 (docs/ALGORITHM.md, Constants)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


def fal(e: float, sigma: float, delta: float) -> float:
    """fal(e, sigma, delta) = e / delta^(1-sigma) for |e| <= delta, |e|^sigma sgn(e) otherwise.

    Odd and continuous at |e| = delta (both branches give delta^sigma there); linear near
    zero so the ESO/SMC gain stays finite where |e|^sigma would have infinite slope.
    """
    if -delta <= e <= delta:
        return e / delta ** (1.0 - sigma)
    if e > 0.0:
        return e**sigma
    return -((-e) ** sigma)
