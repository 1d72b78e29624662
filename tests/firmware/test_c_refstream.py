"""fm_refstream (C) against firmware_model.refstream: the same constants for every outer rate
and load, and the same reference, mode, flags and counts after every operation of long random
sequences of RefSample parts (on time, early, late, incomplete, bad part numbers, extreme
words), velocity setpoints (zero and extreme ones) and outer ticks (consecutive and jumps)."""

from __future__ import annotations

import ctypes
import dataclasses
import random

import pytest

from firmware import cbind
from firmware.fixed_controller import fixed_config
from firmware_model.errors import FixedConfigError
from firmware_model.refstream import REF_SLOTS, RefStream, refstream_config
from sim.scenario import load_scenario

SCENARIOS = ("paper-a", "paper-b", "load-step", "sim/scenarios/examples/box-12v-tuned.toml")


def _c_cfg(lib: ctypes.CDLL, cfg: object) -> tuple[int, cbind.FmRefstreamCfgT]:
    out = cbind.FmRefstreamCfgT()
    c = cbind.config_struct(cfg)  # type: ignore[arg-type]
    return int(lib.fm_refstream_config(ctypes.byref(c), ctypes.byref(out))), out


@pytest.mark.parametrize("hz", [10, 50, 100, 333, 1000, 10_000])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_constants_agree(lib: ctypes.CDLL, scenario: str, hz: int) -> None:
    cfg = dataclasses.replace(fixed_config(load_scenario(scenario)), outer_hz=hz)
    py = refstream_config(cfg)
    rc, c = _c_cfg(lib, cfg)
    assert rc == 0
    assert (c.inv16hz_q32, c.th_step_q32, c.dsa_q30, c.dca_q30, c.dv_q24, c.dw_q24) == (
        py.inv16hz_q32, py.th_step_q32, py.dsa_q30, py.dca_q30, py.dv_q24, py.dw_q24)


@pytest.mark.parametrize("hz", [1, 9, 10_001])
def test_an_outer_rate_outside_the_streams_is_refused_by_both(lib: ctypes.CDLL, hz: int) -> None:
    cfg = dataclasses.replace(fixed_config(load_scenario("paper-a")), outer_hz=hz)
    with pytest.raises(FixedConfigError) as exc:
        refstream_config(cfg)
    assert exc.value.field == "rates.outer_hz" and "[10, 10000]" in exc.value.allowed
    assert _c_cfg(lib, cfg)[0] == -1


def _state(rs: cbind.FmRefstreamT) -> tuple[int, ...]:
    return (rs.mode, int(rs.extrapolated), rs.x_r, rs.y_r, rs.th_r, rs.v_r, rs.w_r, rs.v_set, rs.w_set, rs.vel_age,
            rs.missing, rs.missing_run, rs.late, rs.bad_part, rs.stops)


def _model_state(m: RefStream) -> tuple[int, ...]:
    return (int(m.mode), int(m.extrapolated), m.x_r, m.y_r, m.th_r, m.v_r, m.w_r, m.v_set, m.w_set, m.vel_age,
            m.missing, m.missing_run, m.late, m.bad_part, m.stops)


def _word(rnd: random.Random, part: int) -> int:
    r = rnd.random()
    if r < 0.05:
        return rnd.choice((-(1 << 31), (1 << 31) - 1, 0, -1))
    if part in (3, 4):  # speeds: mostly plausible, some beyond the 16 m/s clamp
        return rnd.randint(-(1 << 29), 1 << 29) if r < 0.2 else rnd.randint(-(1 << 25), 1 << 25)
    return rnd.randint(-(1 << 31), (1 << 31) - 1)


@pytest.mark.parametrize("seed", range(6))
def test_random_sequences_agree_step_for_step(lib: ctypes.CDLL, seed: int) -> None:
    rnd = random.Random(seed)
    sc = load_scenario(SCENARIOS[seed % len(SCENARIOS)])
    cfg = fixed_config(sc)
    py_cfg = refstream_config(cfg)
    _, c_cfg = _c_cfg(lib, cfg)
    m = RefStream(py_cfg)
    rs = cbind.FmRefstreamT()
    x0, y0, th0 = rnd.randint(-(1 << 30), 1 << 30), rnd.randint(-(1 << 30), 1 << 30), rnd.getrandbits(32)
    m.reset(x0, y0, th0)
    lib.fm_ref_reset(ctypes.byref(rs), ctypes.byref(c_cfg), x0, y0, th0)
    out = cbind.FmRefT()
    j_next = 0
    for _ in range(6000):
        op = rnd.random()
        if op < 0.55:  # a part: mostly the next few ticks', some late, some bad
            j = j_next + rnd.choice((0, 0, 1, 2, 3, 8, 15, -1, -5, 16, 20))
            part = rnd.choice((0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 5, 7))
            stamp = j % REF_SLOTS
            w = _word(rnd, part)
            assert m.on_part(part, stamp, w, j_next) == lib.fm_ref_part(ctypes.byref(rs), part, stamp, w, j_next)
        elif op < 0.58:  # a whole sample for the next tick (the usual traffic)
            for part in range(5):
                w = _word(rnd, part)
                assert m.on_part(part, j_next % 32, w, j_next) == lib.fm_ref_part(ctypes.byref(rs), part, j_next % 32, w, j_next)
        elif op < 0.62:
            v = rnd.choice((0, 0, rnd.randint(-32768, 32767), 32767, -32768, 150))
            w = rnd.choice((0, rnd.randint(-32768, 32767), -32768, 32767, -900))
            m.on_velocity(v, w)
            lib.fm_ref_velocity(ctypes.byref(rs), v, w)
        else:  # an outer tick (sometimes a jump, as after a long feedback gap)
            j = j_next + (rnd.randint(1, 40) if rnd.random() < 0.02 else 0)
            assert m.has_sample(j) == lib.fm_ref_has_sample(ctypes.byref(rs), j)
            got = m.next(j)
            lib.fm_ref_next(ctypes.byref(rs), j, ctypes.byref(out))
            assert (out.x_r, out.y_r, out.th_r, out.v_r, out.w_r) == got
            j_next = j + 1
        assert _state(rs) == _model_state(m)
    # the run went through every mode
    assert m.stops > 0 and m.missing > 0 and m.late > 0 and m.bad_part > 0
