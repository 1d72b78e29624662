"""The integer runtime: schedule, reset semantics, never-raise, status codes, allocation."""

from __future__ import annotations

import dataclasses
import math
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import firmware_model
from firmware_model import qformats as qf
from firmware_model.config import PAPER_PARAMS as PAPER
from firmware_model.config import FixedConfig, quantize_config
from firmware_model.controller import FmController, Status
from firmware_model.instrument import InstrumentedFmController
from firmware_model.qmath import q_mul_rnd
from firmware_model.signals import SIGNALS


def _cfg() -> FixedConfig:
    return quantize_config(PAPER)


def _encoder_track(n: int) -> list[tuple[int, int]]:
    """Counts of two wheels accelerating and turning, wrapping through 2^24."""
    out = []
    pr = (1 << 24) - 3000
    pl = 5
    for k in range(n):
        pr += 30 + (k % 17)
        pl += 25 + (k % 11) - 3 * ((k // 500) % 2)
        out.append((pr & qf.MASK24, pl & qf.MASK24))
    return out


def _start(fm: FmController, enc: tuple[int, int]) -> None:
    fm.reset(x0_q20=3 << 20, y0_q20=(8 << 20) // 10, th0_frac48=0, th0_turns=0, enc_r0=enc[0], enc_l0=enc[1])


def _ref(fm: FmController, k: int) -> None:
    if fm.outer_due():
        fm.set_reference((3 << 20) + 400 * k, 1 << 20, (k * 26000) & qf.MASK32, 6710886, 10066330)


def test_first_tick_outputs_zero_and_outer_runs_every_n() -> None:
    fm = FmController(_cfg())
    track = _encoder_track(40)
    _start(fm, track[0])
    outer_ticks = []
    for k, (r, l) in enumerate(track):
        due = fm.outer_due()
        if due:
            outer_ticks.append(k)
        _ref(fm, k)
        fm.step(r, l)
        if k == 0:
            assert (fm.u_r, fm.u_l) == (0, 0)
            assert (fm.dc_r, fm.dc_l) == (0, 0)
            assert (fm.vdot_v, fm.vdot_w) == (0, 0)
        if k == 1:
            assert fm.eso_v.x1hat == fm.v_meas and fm.eso_v.x2hat == 0
    assert outer_ticks == [0, 10, 20, 30]


def test_wrap_safe_count_difference() -> None:
    fm = FmController(_cfg())
    _start(fm, ((1 << 24) - 2, 1))
    fm.step((1 << 24) - 2, 1)
    fm.step(3, (1 << 24) - 4)  # +5 through the wrap on the right, -5 on the left
    assert (fm.dc_r, fm.dc_l) == (5, -5)
    assert fm.v_meas == 0 and fm.w_meas > 0


def test_reset_restores_initial_state() -> None:
    fm = FmController(_cfg())
    track = _encoder_track(300)
    _start(fm, track[0])
    for k, (r, l) in enumerate(track):
        _ref(fm, k)
        fm.step(r, l)
    first = [fm.u_r, fm.u_l, fm.x_o, fm.eso_v.x2hat, fm.smc_w.integ]
    _start(fm, track[0])
    assert fm.eso_v.x2hat == 0 and fm.smc_v.integ == 0 and fm.u_r == 0 and not fm.started
    for k, (r, l) in enumerate(track):
        _ref(fm, k)
        fm.step(r, l)
    assert [fm.u_r, fm.u_l, fm.x_o, fm.eso_v.x2hat, fm.smc_w.integ] == first


def test_odometry_straight_line_is_exact_to_a_micrometre() -> None:
    """Both wheels +1000 counts: P_o moves 2 pi r 1000/CPR along the heading (15 deg)."""
    fm = FmController(_cfg())
    th = math.radians(15.0)
    fm.reset(x0_q20=0, y0_q20=0, th0_frac48=round(th / (2 * math.pi) * 2**48), th0_turns=0, enc_r0=0, enc_l0=0)
    fm.step(0, 0)
    for i in range(1, 101):
        fm.step(10 * i, 10 * i)
    dist = 0.12 * 2 * math.pi * 1000 / 65536
    x_o = fm.x_o / 2**32 + 0.05 * math.cos(th + math.radians(30))
    y_o = fm.y_o / 2**32 + 0.05 * math.sin(th + math.radians(30))
    assert abs(x_o - dist * math.cos(th)) < 1e-6
    assert abs(y_o - dist * math.sin(th)) < 1e-6


def test_supply_saturation_reported_and_freezes_integral() -> None:
    fm = FmController(_cfg())
    _start(fm, (0, 0))
    fm.set_reference(10 << 20, 0, 0, 2 << 24, 0)  # 7 m ahead at 2 m/s: the law asks for far too much
    statuses = [fm.step(0, 0) for _ in range(5)]
    assert statuses[0] in (Status.OK, Status.SUPPLY_LIMIT)
    assert Status.SUPPLY_LIMIT in statuses[1:]
    assert abs(fm.u_r) == fm.cfg.supply_q21 or abs(fm.u_l) == fm.cfg.supply_q21
    integ = fm.smc_v.integ
    fm.step(0, 0)
    assert fm.smc_v.integ == integ  # anti-windup: not advanced while the previous output saturated


def test_blocked_wheels_drive_both_integrals_into_their_clamp_and_no_further() -> None:
    """Counts frozen (both wheels blocked) under a reference that asks for v < 0, w > 0: the
    errors persist, so I_v falls to -limit and I_w rises to +limit (the shipped scenarios
    peak at 0.011-0.024 against 0.5). A 511 V supply (the format's ceiling) keeps the
    voltages unsaturated for 118 (v) and 199 (w) ticks at the clamp, so it is the clamp
    that holds I there, not only the saturation freeze; s is built from the clamped value."""
    cfg = quantize_config(dataclasses.replace(PAPER, supply_v=511.0))
    lim = cfg.ilim_q27
    assert lim == round(PAPER.integral_limit * 2**qf.FRAC_INT)
    fm = FmController(cfg)
    fm.reset(x0_q20=3 << 20, y0_q20=1 << 20, th0_frac48=0, th0_turns=0, enc_r0=0, enc_l0=0)
    rows = []
    for _ in range(1500):
        if fm.outer_due():  # the reference stays on the robot: only its speeds ask for motion
            fm.set_reference(3 << 20, 1 << 20, 0, -(3 << 24) // 10, 1 << 23)  # -0.3 m/s, 0.5 rad/s
        sat_prev = fm.saturated
        status = fm.step(0, 0)
        assert fm.diag.total == 0
        for sign, ch in ((-1, fm.smc_v), (1, fm.smc_w)):
            assert abs(ch.integ) <= lim
            if ch.integ == sign * lim:
                assert ch.s == ch.eps + q_mul_rnd(cfg.h1_q21, sign * lim, 24)
        rows.append((fm.smc_v.integ, fm.smc_w.integ, sat_prev, status))
    for col, sign in ((0, -1), (1, 1)):
        first = next(k for k, r in enumerate(rows) if r[col] == sign * lim)
        assert all(r[col] == sign * lim for r in rows[first:])  # reached, then held
        assert sum(1 for r in rows[first:] if not r[2]) >= 100  # unsaturated at the clamp
    assert rows[-1][3] == Status.SUPPLY_LIMIT


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-(1 << 40), 1 << 40), st.integers(-(1 << 40), 1 << 40)), min_size=3, max_size=40),
       st.integers(-(1 << 31), (1 << 31) - 1), st.integers(-(1 << 31), (1 << 31) - 1))
def test_step_never_raises_on_any_input(encs: list[tuple[int, int]], xr: int, vr: int) -> None:
    fm = InstrumentedFmController(_cfg())
    _start(fm, (0, 0))
    for r, l in encs:
        if fm.outer_due():
            fm.set_reference(xr, -xr, xr, vr, -vr)
        st_ = fm.step(r, l)
        assert isinstance(st_, Status)
        assert -fm.cfg.supply_q21 <= fm.u_r <= fm.cfg.supply_q21
        if (r >> 24) or (l >> 24):
            assert st_ == Status.BAD_INPUT


def test_overflow_is_saturated_counted_and_reported() -> None:
    fm = FmController(_cfg())
    _start(fm, (0, 0))
    fm.set_reference((1 << 31) - 1, 0, 0, 0, 0)  # 2047 m away: dx_ref leaves Q11.20
    fm.x_com = -(1 << 30)
    st_ = fm.step(0, 0)
    assert st_ == Status.OVERFLOW
    assert fm.diag.total >= 1


def test_instrumented_matches_plain_and_records_ranges() -> None:
    a = FmController(_cfg())
    b = InstrumentedFmController(_cfg())
    track = _encoder_track(500)
    for fm in (a, b):
        _start(fm, track[0])
    for k, (r, l) in enumerate(track):
        for fm in (a, b):
            _ref(fm, k)
            fm.step(r, l)
        assert (a.u_r, a.u_l) == (b.u_r, b.u_l)
    i = [s[0] for s in SIGNALS].index("x1hat_v")
    assert b.sig_min[i] <= b.eso_v.x1hat <= b.sig_max[i]
    assert 0 < b.headroom_bits(i) < 31


# ---- allocation -----------------------------------------------------------------


FM_DIR = str(Path(firmware_model.__file__).resolve().parent)


def _firmware_blocks(snap: tracemalloc.Snapshot) -> int:
    flt = [tracemalloc.Filter(True, FM_DIR + "/*")]
    return sum(s.count for s in snap.filter_traces(flt).statistics("filename"))


def _slot_objects(fm: FmController) -> int:
    """Distinct objects held by state slots that were allocated (while tracing) in firmware_model.

    CPython allocates an int object for every value outside [-5, 256]; a slot holding
    such an int keeps exactly one block alive. These blocks are state, not a leak."""
    objs: dict[int, object] = {}
    structs: list[object] = [fm, fm.eso_v, fm.eso_w, fm.smc_v, fm.smc_w]
    for s in structs:
        for name in type(s).__slots__:
            if hasattr(s, name):
                v = getattr(s, name)
                objs[id(v)] = v
    for v in fm.diag.counts:
        objs[id(v)] = v
    n = 0
    for v in objs.values():
        tb = tracemalloc.get_object_traceback(v)
        if tb is not None and tb[0].filename.startswith(FM_DIR + "/"):
            n += 1
    return n


def _net_retained_blocks(fm: FmController, n_steps: int) -> int:
    track = _encoder_track(2000 + n_steps)
    refs = [((3 << 20) + 400 * k, 1 << 20, (k * 26000) & qf.MASK32, 6710886, 10066330) for k in range(len(track))]
    _start(fm, track[0])
    for k in range(1900):  # warm-up, untraced (objects from here have no traceback)
        if fm.outer_due():
            fm.set_reference(*refs[k])
        fm.step(*track[k])
    tracemalloc.start()
    try:
        for k in range(1900, 2000):  # traced warm-up
            if fm.outer_due():
                fm.set_reference(*refs[k])
            fm.step(*track[k])
        snap0 = tracemalloc.take_snapshot()
        own0 = _slot_objects(fm)
        for k in range(2000, 2000 + n_steps):
            if fm.outer_due():
                fm.set_reference(*refs[k])
            fm.step(*track[k])
        snap1 = tracemalloc.take_snapshot()
        own1 = _slot_objects(fm)
    finally:
        tracemalloc.stop()
    return (_firmware_blocks(snap1) - own1) - (_firmware_blocks(snap0) - own0)


@pytest.mark.slow
def test_step_retains_no_allocation_over_10000_steps() -> None:
    assert _net_retained_blocks(FmController(_cfg()), 10_000) == 0


def test_allocation_measurement_detects_a_leak() -> None:
    """A step that keeps one firmware-allocated int per tick must show up as >= n blocks."""
    import firmware_model.controller as ctl

    # compiled under controller.py's file name, so tracemalloc attributes it to firmware_model
    ns: dict[str, object] = {}
    exec(compile("def hook(fm, kept):\n    kept.append(fm.x_o + 12345)\n", ctl.__file__, "exec"), ns)
    hook = ns["hook"]
    kept: list[int] = []

    class Leaky(FmController):
        __slots__ = ()

        def step(self, enc_r: int, enc_l: int) -> Status:
            s = FmController.step(self, enc_r, enc_l)
            hook(self, kept)  # type: ignore[operator]
            return s

    assert _net_retained_blocks(Leaky(_cfg()), 1000) >= 1000
