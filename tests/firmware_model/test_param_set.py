"""firmware_model.params: the parameter set's words, bounds, CRC and its stage/commit rules."""

from __future__ import annotations

import dataclasses
import zlib

from firmware_model.config import PAPER_PARAMS, quantize_config
from firmware_model.params import (
    PARAM_COUNT,
    PARAM_IDS,
    PARAMS,
    ParamResult,
    ParamStore,
    config_from_words,
    config_to_words,
    params_crc,
)

CFG = quantize_config(PAPER_PARAMS)


def test_words_round_trip_and_name_every_field() -> None:
    w = config_to_words(CFG)
    assert len(w) == PARAM_COUNT == len(PARAMS)
    assert config_from_words(w) == CFG
    assert w[PARAM_IDS["k1_q21"]] == CFG.k1_q21 and w[PARAM_IDS["kv.rsh"]] == CFG.kv.rsh
    assert all(lo <= w[i] <= hi for i, _, lo, hi in PARAMS)  # a quantised config is inside every bound


def test_the_crc_is_zlibs_over_the_little_endian_words() -> None:
    w = config_to_words(CFG)
    raw = b"".join((x & 0xFFFFFFFF).to_bytes(4, "little") for x in w)
    assert params_crc(w) == zlib.crc32(raw)
    assert params_crc([]) == zlib.crc32(b"") == 0


def test_a_write_stages_only_in_bounds_and_applies_nothing() -> None:
    ps = ParamStore(CFG)
    k1 = PARAM_IDS["k1_q21"]
    assert ps.write(k1, -1) == ParamResult.OUT_OF_RANGE
    assert ps.write(PARAM_COUNT, 0) == ParamResult.UNKNOWN_ID
    assert ps.write(k1, 3 << 21) == ParamResult.OK
    assert ps.read(k1, staged=True) == (ParamResult.OK, 3 << 21)
    assert ps.read(k1, staged=False) == (ParamResult.OK, CFG.k1_q21)


def test_commit_takes_the_whole_set_only_disabled_with_its_crc() -> None:
    ps = ParamStore(CFG)
    sig0 = ps.active_crc
    ps.write(PARAM_IDS["k1_q21"], 3 << 21)
    ps.write(PARAM_IDS["h2_q21"], 7 << 21)
    crc = params_crc(ps.staged)
    assert ps.commit(crc, disabled=False)[0] == ParamResult.NOT_DISABLED
    assert ps.commit(crc ^ 1, disabled=True)[0] == ParamResult.CRC_MISMATCH
    assert ps.active_crc == sig0
    res, code, cfg = ps.commit(crc, disabled=True)
    assert (res, code) == (ParamResult.OK, 0)
    assert cfg == dataclasses.replace(CFG, k1_q21=3 << 21, h2_q21=7 << 21)
    assert ps.active_crc == crc != sig0


def test_a_set_the_check_refuses_is_named_and_kept_staged() -> None:
    ps = ParamStore(CFG)
    ps.write(PARAM_IDS["t_q31"], CFG.t_q31 + 1)  # in its own bounds, not 1 / inner_hz
    res, code, cfg = ps.commit(params_crc(ps.staged), disabled=True)
    assert (res, code, cfg) == (ParamResult.REFUSED, 11, None)
    assert ps.staged[PARAM_IDS["t_q31"]] == CFG.t_q31 + 1
    ps.discard()
    assert ps.staged == ps.active == config_to_words(CFG)
