"""fm_params (C) against firmware_model.params: the same bounds table, CRC, words and the
same result, staged and active words and signature after every request of long random
sequences of reads, writes, discards and commits."""

from __future__ import annotations

import ctypes
import random

from firmware import cbind
from firmware_model.config import PAPER_PARAMS, quantize_config
from firmware_model.params import PARAM_COUNT, PARAMS, ParamStore, config_to_words, params_crc

CFG = quantize_config(PAPER_PARAMS)


def test_the_bounds_tables_agree(lib: ctypes.CDLL) -> None:
    lo, hi = ctypes.c_int32(), ctypes.c_int32()
    for i, _, plo, phi in PARAMS:
        assert lib.fm_param_bounds(i, ctypes.byref(lo), ctypes.byref(hi))
        assert (lo.value, hi.value) == (plo, phi), PARAMS[i]
    assert not lib.fm_param_bounds(PARAM_COUNT, ctypes.byref(lo), ctypes.byref(hi))


def test_the_crc_agrees(lib: ctypes.CDLL) -> None:
    rnd = random.Random(3)
    for n in (0, 1, 7, PARAM_COUNT):
        w = [rnd.randint(-(1 << 31), (1 << 31) - 1) for _ in range(n)]
        arr = (ctypes.c_int32 * max(n, 1))(*w)
        assert lib.fm_params_crc(arr, n) == params_crc(w)


def test_random_requests_give_the_same_results(lib: ctypes.CDLL) -> None:
    rnd = random.Random(26)
    c = cbind.FmParamsT()
    lib.fm_params_init(ctypes.byref(c), ctypes.byref(cbind.config_struct(CFG)))
    m = ParamStore(CFG)
    assert list(c.active) == list(c.staged) == m.active and c.active_crc == m.active_crc
    out_cfg = cbind.FmConfigT()
    err = ctypes.c_int()
    val = ctypes.c_int32()
    kinds = {"ok": 0, "refused": 0, "crc": 0}
    for step in range(4000):
        op = rnd.random()
        if op < 0.6:
            pid = rnd.choice([rnd.randrange(PARAM_COUNT), PARAM_COUNT, 255])
            _, _, lo, hi = PARAMS[pid] if pid < PARAM_COUNT else (0, "", 0, 0)
            cur = m.staged[pid] if pid < PARAM_COUNT else 0
            value = rnd.choice([lo, hi, lo - 1 if lo > -(1 << 31) else lo, hi + 1 if hi < (1 << 31) - 1 else hi,
                                cur, cur + rnd.randint(-3, 3), rnd.randint(lo, hi)])
            value = max(-(1 << 31), min((1 << 31) - 1, value))
            assert lib.fm_params_write(ctypes.byref(c), pid, value) == m.write(pid, value), (step, pid, value)
        elif op < 0.7:
            pid = rnd.randrange(PARAM_COUNT + 2)
            staged = rnd.random() < 0.5
            rc = lib.fm_params_read(ctypes.byref(c), pid, staged, ctypes.byref(val))
            mr, mv = m.read(pid, staged=staged)
            assert rc == mr and (rc != 0 or val.value == mv)
        elif op < 0.75:
            lib.fm_params_discard(ctypes.byref(c))
            m.discard()
        else:
            crc = params_crc(m.staged) if rnd.random() < 0.8 else rnd.getrandbits(32)
            disabled = rnd.random() < 0.9
            rc = lib.fm_params_commit(ctypes.byref(c), crc, disabled, ctypes.byref(out_cfg), ctypes.byref(err))
            mr, code, cfg = m.commit(crc, disabled=disabled)
            assert (rc, err.value) == (mr, code), step
            if cfg is not None:  # the configuration handed back is the committed set, in both twins
                kinds["ok"] += 1
                assert config_to_words(cfg) == list(c.active)
                assert cbind.config_check(lib, cfg) == 0
                assert [getattr(out_cfg, f) for f in ("k1_q21", "h2_q21", "t_q31")] == [cfg.k1_q21, cfg.h2_q21,
                                                                                        cfg.t_q31]
            elif mr == 5:
                kinds["refused"] += 1
            elif mr == 4:
                kinds["crc"] += 1
            if rnd.random() < 0.3:  # back to a set the check accepts, so commits keep succeeding
                lib.fm_params_init(ctypes.byref(c), ctypes.byref(cbind.config_struct(CFG)))
                m = ParamStore(CFG)
        assert list(c.staged) == m.staged and list(c.active) == m.active and c.active_crc == m.active_crc, step
    assert min(kinds.values()) > 10, kinds  # the draw reached every outcome
