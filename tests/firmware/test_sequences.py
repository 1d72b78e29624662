"""Hypothesis-generated encoder/reference sequences with int32 extremes: the C firmware
and firmware_model agree on every status and state word, every tick.

Covers what the closed loops never reach: negative and extreme start poses, turn counter
saturation, counts that are not uint24 (BAD_INPUT), count jumps of +/- 2^23, references at
the int32 and BAM extremes, e_th within a few BAM of +/- pi (cos e_th = -1: the
ONE_Q30 - ce term reaches 2^31), low counts per revolution.
"""

from __future__ import annotations

import ctypes
import dataclasses

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware import cbind
from firmware_model.config import PAPER_PARAMS, FixedConfig, quantize_config
from firmware_model.controller import FmController

I32_MIN, I32_MAX = -(1 << 31), (1 << 31) - 1
I32X = st.one_of(st.integers(I32_MIN, I32_MAX), st.sampled_from([I32_MIN, I32_MIN + 1, -1, 0, 1, I32_MAX]))
U32 = st.integers(0, 0xFFFFFFFF)
CONFIGS: dict[str, FixedConfig] = {
    "paper": quantize_config(PAPER_PARAMS),
    "cpr512": quantize_config(dataclasses.replace(PAPER_PARAMS, encoder_cpr=512)),
    "fast-outer": quantize_config(dataclasses.replace(PAPER_PARAMS, outer_hz=1000, supply_v=500.0)),
    "count-difference": quantize_config(dataclasses.replace(PAPER_PARAMS, estimator="count-difference")),
    "pll-fast": quantize_config(dataclasses.replace(PAPER_PARAMS, encoder_cpr=512, pll_bandwidth_radps=500.0)),
}

tick = st.tuples(
    st.one_of(st.integers(-400, 400), st.sampled_from([-(1 << 23), (1 << 23) - 1]), st.none()),  # dc_r or raw
    st.one_of(st.integers(-400, 400), st.sampled_from([-(1 << 23), (1 << 23) - 1]), st.none()),
    U32,  # raw word when the difference is None (may exceed 24 bits)
    st.tuples(I32X, I32X, st.one_of(U32, st.sampled_from([0x80000000, 0x7FFFFFFF, 0x80000001])), I32X, I32X),
    st.booleans(),  # aim th_r at th + pi +/- a few BAM (e_th near +/- pi)
    st.integers(-3, 3),
)


def _run(lib: ctypes.CDLL, cfg: FixedConfig, reset: dict[str, int], ticks: list) -> None:  # type: ignore[type-arg]
    m = FmController(cfg)
    c = cbind.CController(lib, cfg)
    m.reset(**reset)
    c.reset(**reset)
    assert cbind.model_state_words(m) == c.state_words()
    er, el = reset["enc_r0"] & 0xFFFFFF, reset["enc_l0"] & 0xFFFFFF
    for k, (dr, dl, raw, ref, at_pi, off) in enumerate(ticks):
        er_w = raw if dr is None else (er + dr) & 0xFFFFFF
        el_w = raw if dl is None else (el + dl) & 0xFFFFFF
        er, el = er_w & 0xFFFFFF, el_w & 0xFFFFFF
        x_r, y_r, th_r, v_r, w_r = ref
        if at_pi:
            th_r = (m.th_bam + 0x80000000 + off) & 0xFFFFFFFF
        for o in (m, c):
            if o.outer_due():
                o.set_reference(x_r, y_r, th_r, v_r, w_r)
        sm = m.step(er_w, el_w)
        sc = c.step(er_w, el_w)
        wm, wc = cbind.model_state_words(m), c.state_words()
        assert sm == sc, k
        assert wm == wc, (k, [(cbind.STATE_WORDS[i] if i < len(cbind.STATE_WORDS) else i, a, b)
                             for i, (a, b) in enumerate(zip(wm, wc, strict=True)) if a != b][:6])


@given(
    cfg_name=st.sampled_from(sorted(CONFIGS)),
    x0=I32X,
    y0=I32X,
    frac=st.integers(-(1 << 63), (1 << 63) - 1),
    turns=I32X,
    enc0=st.tuples(U32, U32),
    ticks=st.lists(tick, min_size=1, max_size=40),
)
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_sequences_bit_exact(
    lib: ctypes.CDLL, cfg_name: str, x0: int, y0: int, frac: int, turns: int, enc0: tuple[int, int], ticks: list  # type: ignore[type-arg]
) -> None:
    reset = {"x0_q20": x0, "y0_q20": y0, "th0_frac48": frac, "th0_turns": turns, "enc_r0": enc0[0], "enc_l0": enc0[1]}
    _run(lib, CONFIGS[cfg_name], reset, ticks)


@pytest.mark.parametrize("turns", [I32_MIN, I32_MAX])
@pytest.mark.parametrize("direction", [-1, 1])
def test_turn_counter_saturates_alike(lib: ctypes.CDLL, turns: int, direction: int) -> None:
    """Spinning past the int32 turn counter (SIG_TURNS) from either end, both directions."""
    reset = {"x0_q20": -(1 << 30), "y0_q20": 1 << 30, "th0_frac48": (1 << 48) - 1 if direction > 0 else 0,
             "th0_turns": turns, "enc_r0": 0, "enc_l0": 0}
    ticks = [(direction * 4000, -direction * 4000, 0, (0, 0, 0, 0, 0), True, 0) for _ in range(300)]
    _run(lib, CONFIGS["cpr512"], reset, ticks)
