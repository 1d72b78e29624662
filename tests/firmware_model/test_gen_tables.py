"""The committed sine and fourth-root tables are exactly what the generator produces (golden files)."""

from __future__ import annotations

import math

from firmware_model import gen_tables
from firmware_model.root4_table import ROOT4_C, ROOT4_D, ROOT4_Y
from firmware_model.sin_table_q30 import SIN_Q30


def test_committed_table_matches_generator() -> None:
    assert gen_tables.OUT.read_text() == gen_tables.render(), "run python -m firmware_model.gen_tables"


def test_table_values_are_rounded_sines() -> None:
    assert len(SIN_Q30) == 1025
    assert SIN_Q30[0] == 0 and SIN_Q30[-1] == 1 << 30
    for i in range(0, 1025, 7):
        assert abs(SIN_Q30[i] - math.sin(i * math.pi / 2048) * 2**30) <= 0.5


def test_committed_root4_table_matches_generator() -> None:
    assert gen_tables.OUT_ROOT4.read_text() == gen_tables.render_root4(), "run python -m firmware_model.gen_tables"


def test_root4_nodes_are_rounded_fourth_roots() -> None:
    assert len(ROOT4_Y) == 257 and len(ROOT4_C) == 256 and len(ROOT4_D) == 256
    assert ROOT4_Y[0] == 1 << 31 and ROOT4_Y[256] == 0  # 2^32 stored modulo 2^32
    ys = [*ROOT4_Y[:256], 1 << 32]
    for i in range(257):
        j, k = divmod(i, 64)
        u = 16.0 if i == 256 else 2.0**j * (1 + k / 64)
        assert abs(ys[i] - u**0.25 * 2**31) <= 0.5 + 1e-6
    for i in range(256):
        j, k = divmod(i, 64)
        mid = 2.0**j * (1 + (k + 0.5) / 64)
        assert abs(ys[i] + ys[i + 1] + ROOT4_C[i] - 2 * mid**0.25 * 2**31) <= 0.5 + 1e-6
        assert 0 < ROOT4_C[i] < 1 << 16 and 0 < ROOT4_D[i] < 1 << 16
        assert 4 * ROOT4_C[i] + ROOT4_D[i] < ys[i + 1] - ys[i]  # the monotonicity argument's margin
        # the cubic term matches the odd part of the error at t = 1/4, 3/4 (to a few units)
        q1, q3 = (2.0**j * (1 + (k + q / 4) / 64) for q in (1, 3))
        odd = (q1**0.25 - q3**0.25) * 2**31 + (ys[i + 1] - ys[i]) / 2
        assert abs(ROOT4_D[i] - 64 * odd / 3) <= 0.5 + 1e-3 * ROOT4_D[i]
