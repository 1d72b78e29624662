"""The committed sine table is exactly what the generator produces (golden file)."""

from __future__ import annotations

import math

from firmware_model import gen_tables
from firmware_model.sin_table_q30 import SIN_Q30


def test_committed_table_matches_generator() -> None:
    assert gen_tables.OUT.read_text() == gen_tables.render(), "run python -m firmware_model.gen_tables"


def test_table_values_are_rounded_sines() -> None:
    assert len(SIN_Q30) == 1025
    assert SIN_Q30[0] == 0 and SIN_Q30[-1] == 1 << 30
    for i in range(0, 1025, 7):
        assert abs(SIN_Q30[i] - math.sin(i * math.pi / 2048) * 2**30) <= 0.5
