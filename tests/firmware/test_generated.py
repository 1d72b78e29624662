"""The generated C sources (sine table, the fourth root's table in fm_qsqrt.c, signal ids) are what the generator writes now,
from the same values as the Python model (golden files; regenerate with
`python -m firmware_model.gen_tables`)."""

from __future__ import annotations

import ctypes

from firmware_model import gen_tables
from firmware_model.signals import N_SIGNALS, SIGNALS
from firmware_model.sin_table_q30 import SIN_Q30


def test_c_table_matches_generator() -> None:
    assert gen_tables.OUT_C_TABLE.read_text() == gen_tables.render_c_table(), "run python -m firmware_model.gen_tables"


def test_c_root4_table_matches_generator() -> None:
    text = gen_tables.OUT_C_ROOT4.read_text()
    assert text.count(gen_tables.ROOT4_BEGIN) == 1 and text.count(gen_tables.ROOT4_END) == 1
    assert text == gen_tables.render_c_qsqrt(text), "run python -m firmware_model.gen_tables"


def test_c_signals_match_generator() -> None:
    assert gen_tables.OUT_C_SIGNALS.read_text() == gen_tables.render_c_signals()
    text = gen_tables.OUT_C_SIGNALS.read_text()
    for i, s in enumerate(SIGNALS):
        assert f"FM_SIG_{s[0].upper()} = {i}," in text
    assert f"FM_SIG_COUNT = {N_SIGNALS}" in text


def test_linked_table_equals_python_table(lib: ctypes.CDLL) -> None:
    table = (ctypes.c_int32 * 1025).in_dll(lib, "FM_SIN_Q30")
    assert list(table) == list(SIN_Q30)
