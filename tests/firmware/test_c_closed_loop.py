"""Bit-exact closed loops: the C firmware and firmware_model side by side for 20 s of each
paper scenario (every output millivolt word, status and state word, every tick)."""

from __future__ import annotations

import pytest

from hil.c_controller import lockstep_closed_loop


@pytest.mark.parametrize("scenario", ["paper-a", "paper-b", "figure8"])
def test_closed_loop_bit_exact(scenario: str) -> None:
    lc = lockstep_closed_loop(scenario, 20.0)
    assert lc.ticks == 20000
    assert lc.mismatched_ticks == 0, lc.first_mismatch
