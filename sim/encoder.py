"""Encoder counts as they cross the controller boundary: uint24, wrapping (docs/ALGORITHM.md)."""

from __future__ import annotations

import math

from sim.controller_api import ENCODER_MODULUS

_HALF_MODULUS = ENCODER_MODULUS // 2


def counts_from_angle(phi_rad: float, cpr: int) -> int:
    """floor(phi * CPR / 2 pi) wrapped to uint24 (what the drive's counter register holds)."""
    return math.floor(phi_rad * cpr / (2.0 * math.pi)) % ENCODER_MODULUS


def count_delta(enc_now: int, enc_prev: int) -> int:
    """wrap24(enc_now - enc_prev) as a signed int in [-2^23, 2^23): wrap-safe difference."""
    return (enc_now - enc_prev + _HALF_MODULUS) % ENCODER_MODULUS - _HALF_MODULUS
