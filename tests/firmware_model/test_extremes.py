"""Fixed-point functions and the controller step at the int32 / int64 extremes (issue 6).

Adds what test_qmath/test_qsqrt/test_qfal/test_qtrig/test_controller leave out: curated
+/-1 cases around every saturation boundary of q32_sat / q32_clamp, exact int64 bounds of
the rounded products at INT32_MIN * INT32_MIN, scale products in the controller's domain,
fal at the quantizer's delta limits (1e-4 and 10 m/s) and its monotonicity across the
threshold, trig of angles far outside uint32, and a controller driven by the most extreme
encoder and reference words, where every state word must stay inside its declared C width
(Python ints never wrap, so a value outside its width is what a wrap would be in C).
"""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_model import qformats as qf
from firmware_model.config import PAPER_PARAMS as PAPER
from firmware_model.config import make_scale, quantize_config
from firmware_model.controller import FmController, Status
from firmware_model.qfal import q29_fal_q24
from firmware_model.qmath import (
    INT32_MAX,
    INT32_MIN,
    INT64_MAX,
    INT64_MIN,
    Diag,
    q32_clamp,
    q32_sat,
    q32_sat_abs,
    q32_sat_add,
    q32_sat_neg,
    q32_sat_sub,
    q_mul_rnd,
    q_rshift_rnd,
    q_scale_apply,
    q_sgn,
    s32_from_u32,
)
from firmware_model.qsqrt import q29_root4_q24
from firmware_model.qtrig import q30_cos, q30_sin
from firmware_model.signals import SIGNALS

EDGES32 = [INT32_MIN, INT32_MIN + 1, -2, -1, 0, 1, 2, INT32_MAX - 1, INT32_MAX]
I32 = st.integers(INT32_MIN, INT32_MAX)
ONE_Q30 = 1 << 30


def _in32(x: int) -> bool:
    return INT32_MIN <= x <= INT32_MAX


def _in64(x: int) -> bool:
    return INT64_MIN <= x <= INT64_MAX


def _round_half_up(num: Fraction) -> int:
    """floor(num + 1/2), the firmware's one rounding rule, exactly."""
    return int((num + Fraction(1, 2)).__floor__())


# --- qmath: saturation boundaries, +/-1 around them --------------------------------------

SAT_CASES = [
    (INT32_MAX - 1, INT32_MAX - 1, 0),
    (INT32_MAX, INT32_MAX, 0),
    (INT32_MAX + 1, INT32_MAX, 1),
    (INT32_MIN + 1, INT32_MIN + 1, 0),
    (INT32_MIN, INT32_MIN, 0),
    (INT32_MIN - 1, INT32_MIN, 1),
    (INT64_MAX, INT32_MAX, 1),
    (INT64_MIN, INT32_MIN, 1),
    (0, 0, 0),
    (-1, -1, 0),
    (1, 1, 0),
]


@pytest.mark.parametrize(("x", "want", "counted"), SAT_CASES)
def test_sat32_at_its_boundaries_and_int64_extremes(x: int, want: int, counted: int) -> None:
    d = Diag(3)
    assert q32_sat(d, 1, x) == want
    assert (d.counts, d.tick_events, d.total) == ([0, counted, 0], counted, counted)


@pytest.mark.parametrize("a", EDGES32)
@pytest.mark.parametrize("b", EDGES32)
def test_sat_add_sub_never_wrap(a: int, b: int) -> None:
    d = Diag(1)
    s = q32_sat_add(d, 0, a, b)
    t = q32_sat_sub(d, 0, a, b)
    assert _in32(s) and _in32(t)
    # saturation keeps the sign of the true result: a wrap would flip it
    assert (s > 0) == (a + b > 0) and (s < 0) == (a + b < 0)
    assert (t > 0) == (a - b > 0) and (t < 0) == (a - b < 0)


@pytest.mark.parametrize("lim", [0, 1, INT32_MAX - 1, INT32_MAX])
@pytest.mark.parametrize("x", [INT64_MIN, INT32_MIN - 1, INT32_MIN, INT32_MIN + 1, -1, 0, 1, INT32_MAX, INT32_MAX + 1, INT64_MAX])
def test_clamp_stays_within_lim_and_never_yields_int32_min(x: int, lim: int) -> None:
    c = q32_clamp(x, lim)
    assert -lim <= c <= lim
    assert c != INT32_MIN
    assert c == max(-lim, min(lim, x))


@given(st.integers(INT64_MIN, INT64_MAX), st.integers(0, INT32_MAX))
def test_clamp_hypothesis(x: int, lim: int) -> None:
    c = q32_clamp(x, lim)
    assert -lim <= c <= lim and _in32(c)


@pytest.mark.parametrize("x", [INT32_MIN, INT32_MIN + 1, INT32_MAX - 1, INT32_MAX])
def test_neg_abs_sgn_at_the_edges(x: int) -> None:
    assert q32_sat_neg(x) == (INT32_MAX if x == INT32_MIN else -x)
    assert q32_sat_abs(x) == (INT32_MAX if x == INT32_MIN else abs(x))
    assert q_sgn(x) == (1 if x > 0 else -1)
    # twice: the identity, except INT32_MIN, which comes back one LSB short (-INT32_MAX)
    assert q32_sat_neg(q32_sat_neg(x)) == (-INT32_MAX if x == INT32_MIN else x)


@pytest.mark.parametrize("a", [INT32_MIN, INT32_MIN + 1, -1, 1, INT32_MAX - 1, INT32_MAX])
@pytest.mark.parametrize("b", [INT32_MIN, INT32_MIN + 1, -1, 1, INT32_MAX - 1, INT32_MAX])
@pytest.mark.parametrize("n", [1, 2, 30, 31, 32, 61, 62])
def test_mul_rnd_exact_and_in_int64_at_the_extremes(a: int, b: int, n: int) -> None:
    """(int64)a*b + 2^(n-1) must not overflow int64 in C: largest case INT32_MIN^2 + 2^61."""
    assert _in64(a * b + (1 << (n - 1)))
    r = q_mul_rnd(a, b, n)
    assert r == _round_half_up(Fraction(a * b, 1 << n))
    assert _in64(r)


@pytest.mark.parametrize("n", [1, 12, 26, 40, 62])
@pytest.mark.parametrize("x", [INT64_MIN, INT64_MIN + 1, -1, 0, 1])
def test_rshift_rnd_at_int64_min_and_the_largest_safe_input(x: int, n: int) -> None:
    """Caller's guarantee: x + 2^(n-1) fits int64; at both ends the result is exact."""
    hi = INT64_MAX - (1 << (n - 1))  # largest x whose rounding add stays in int64
    for v in (x, hi, hi - 1):
        r = q_rshift_rnd(v, n)
        assert r == _round_half_up(Fraction(v, 1 << n)) and _in64(r)


@pytest.mark.parametrize("mant", [1 << 30, (1 << 31) - 1])
@pytest.mark.parametrize("x", [INT32_MIN, INT32_MIN + 1, -1, 0, 1, INT32_MAX])
@pytest.mark.parametrize("rsh", [1, 31, 62])
def test_scale_apply_right_shift_int32_extremes_fit_int64(x: int, mant: int, rsh: int) -> None:
    assert _in64(x * mant + (1 << (rsh - 1)))
    r = q_scale_apply(x, mant, 0, rsh)
    assert r == _round_half_up(Fraction(x * mant, 1 << rsh)) and _in64(r)


@pytest.mark.parametrize("lsh", range(8))
@pytest.mark.parametrize("x", [-(1 << 24), -(1 << 24) + 1, 1 << 24])
def test_scale_apply_left_shift_fits_int64_on_the_count_domain(x: int, lsh: int) -> None:
    """The step feeds count sums |dc_r +/- dc_l| <= 2^24 and config allows lsh <= 7."""
    r = q_scale_apply(x, (1 << 31) - 1, lsh, 0)
    assert r == x * ((1 << 31) - 1) * (1 << lsh) and _in64(r)


@pytest.mark.parametrize(
    ("x", "want"),
    [(INT32_MAX, INT32_MAX), (INT32_MAX + 1, INT32_MIN), (0xFFFFFFFF, -1), (1 << 32, 0), (-1, -1),
     (INT32_MIN, INT32_MIN), (INT32_MIN - 1, INT32_MAX), (INT64_MAX, -1), (INT64_MIN, 0)],
)
def test_s32_from_u32_reinterprets_exactly(x: int, want: int) -> None:
    assert s32_from_u32(x) == want


# --- qsqrt: the top of the fourth-root domain ------------------------------------------

@pytest.mark.parametrize("m", [INT32_MAX - 2, INT32_MAX - 1, INT32_MAX])
def test_root4_at_int32_max_stays_below_int32_max(m: int) -> None:
    r = q29_root4_q24(m)
    assert 0 < r < INT32_MAX
    assert q29_root4_q24(m - 1) <= r  # monotonic up to the last input
    assert abs(r - (m / 2**24) ** 0.25 * 2**29) <= 1.0


# --- qfal: the quantizer's delta limits and the threshold -----------------------------------

DELTA_MIN_Q24 = round(1e-4 * 2**24)
DELTA_MAX_Q24 = round(10.0 * 2**24)


def _dinv(dq: int) -> tuple[int, int]:
    sc = make_scale("delta", (dq / 2**24) ** -0.75 * 2**5, max_lsh=0)
    return sc.mant, sc.rsh


def _fal_ref_lsb(e: int, dq: int) -> float:
    ev, dl = e / 2**24, dq / 2**24
    if abs(ev) <= dl:
        return ev * dl**-0.75 * 2**29
    return abs(ev) ** 0.25 * (1 if ev > 0 else -1) * 2**29


@pytest.mark.parametrize("dq", [DELTA_MIN_Q24, DELTA_MAX_Q24])
def test_fal_at_the_delta_limits(dq: int) -> None:
    mant, rsh = _dinv(dq)
    for e in (INT32_MIN, INT32_MIN + 1, -dq - 1, -dq, -dq + 1, -1, 0, 1, dq - 1, dq, dq + 1, INT32_MAX - 1, INT32_MAX):
        r = q29_fal_q24(e, dq, mant, rsh)
        assert _in32(r) and r != INT32_MIN
        assert abs(r - _fal_ref_lsb(e, dq)) <= 1.0 + 1e-9, (e, r)
    assert q29_fal_q24(INT32_MIN, dq, mant, rsh) == -q29_fal_q24(INT32_MAX, dq, mant, rsh)


@settings(max_examples=300)
@given(st.integers(DELTA_MIN_Q24, DELTA_MAX_Q24), I32)
def test_fal_any_delta_any_e_in_int32_and_one_lsb(dq: int, e: int) -> None:
    mant, rsh = _dinv(dq)
    r = q29_fal_q24(e, dq, mant, rsh)
    assert _in32(r) and r != INT32_MIN
    assert abs(r - _fal_ref_lsb(max(e, INT32_MIN + 1), dq)) <= 1.0 + 1e-9


@settings(max_examples=300)
@given(st.integers(DELTA_MIN_Q24, DELTA_MAX_Q24), st.sampled_from([1, -1]))
def test_fal_is_monotonic_across_the_threshold(dq: int, sign: int) -> None:
    """No step down where the linear branch hands over to the root (a controller would see
    a sign-inverted gain there)."""
    mant, rsh = _dinv(dq)
    vals = [q29_fal_q24(e, dq, mant, rsh) for e in range(sign * dq - 3, sign * dq + 4)]
    assert vals == sorted(vals)


# --- qtrig: angles far outside uint32 --------------------------------------------------------

@pytest.mark.parametrize(
    "a",
    [INT32_MIN - 1, INT32_MIN, INT32_MIN + 1, -1, INT32_MAX, INT32_MAX + 1, (1 << 32) - 1, 1 << 32,
     (1 << 32) + 1, INT64_MIN, INT64_MAX, -(1 << 30) - 1, (1 << 30) - 1, 3 * (1 << 30) + 1],
)
def test_trig_of_any_int_is_its_uint32_angle_and_bounded(a: int) -> None:
    assert q30_sin(a) == q30_sin(a & 0xFFFFFFFF)
    assert q30_cos(a) == q30_cos(a & 0xFFFFFFFF)
    assert -ONE_Q30 <= q30_sin(a) <= ONE_Q30 and -ONE_Q30 <= q30_cos(a) <= ONE_Q30


@given(st.integers(-(1 << 80), 1 << 80))
def test_trig_wide_ints_hypothesis(a: int) -> None:
    s, c = q30_sin(a), q30_cos(a)
    assert -ONE_Q30 <= s <= ONE_Q30 and -ONE_Q30 <= c <= ONE_Q30
    assert (s, c) == (q30_sin(a % (1 << 32)), q30_cos(a % (1 << 32)))


# --- the controller step at the extremes ---------------------------------------------------


def _structs(fm: FmController) -> dict[str, object]:
    return {"": fm, "eso_v": fm.eso_v, "eso_w": fm.eso_w, "smc_v": fm.smc_v, "smc_w": fm.smc_w,
            "pll_r": fm.pll_r, "pll_l": fm.pll_l}


def assert_state_in_range(fm: FmController) -> None:
    """Every signal inside its C word, plus the words SIGNALS does not list."""
    s = _structs(fm)
    for name, _unit, word, _frac, struct, slot in SIGNALS:
        v = getattr(s[struct], slot)
        lo, hi = -(1 << (word - 1)), (1 << (word - 1)) - 1
        assert lo <= v <= hi, (name, v)
    lim = fm.cfg.supply_q21
    assert -lim <= fm.u_r <= lim and -lim <= fm.u_l <= lim
    assert -fm.cfg.ilim_q27 <= fm.smc_v.integ <= fm.cfg.ilim_q27
    assert -fm.cfg.ilim_q27 <= fm.smc_w.integ <= fm.cfg.ilim_q27
    assert 0 <= fm.th_frac <= qf.MASK48
    assert 0 <= fm.th_bam <= qf.MASK32 and 0 <= fm.th_r_bam <= qf.MASK32
    assert 0 <= fm.prev_r <= qf.MASK24 and 0 <= fm.prev_l <= qf.MASK24
    for v in (fm.x_r, fm.y_r, fm.v_r, fm.w_r, fm.e_th):
        assert _in32(v)


ENC_EDGES = [0, 1, (1 << 23) - 1, 1 << 23, (1 << 23) + 1, (1 << 24) - 1]
ENC_BAD = [1 << 24, -1, INT32_MIN, INT32_MAX, 1 << 64, -(1 << 64)]


def _fm(estimator: str = "pll", **reset: int) -> FmController:
    fm = FmController(quantize_config(dataclasses.replace(PAPER, estimator=estimator)))
    kw = {"x0_q20": 0, "y0_q20": 0, "th0_frac48": 0, "th0_turns": 0, "enc_r0": 0, "enc_l0": 0}
    kw.update(reset)
    fm.reset(**kw)
    return fm


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from(ENC_EDGES + ENC_BAD) | st.integers(0, (1 << 24) - 1),
                  st.sampled_from(ENC_EDGES + ENC_BAD) | st.integers(0, (1 << 24) - 1)),
        min_size=2, max_size=40,
    ),
    st.tuples(st.sampled_from(EDGES32), st.sampled_from(EDGES32), st.integers(0, qf.MASK32),
              st.sampled_from(EDGES32), st.sampled_from(EDGES32)),
    st.tuples(st.sampled_from(EDGES32), st.sampled_from(EDGES32), st.sampled_from([0, 1, qf.MASK48]),
              st.sampled_from(EDGES32)),
)
def test_step_with_extreme_words_keeps_every_word_in_range(
    encs: list[tuple[int, int]], ref: tuple[int, int, int, int, int], start: tuple[int, int, int, int]
) -> None:
    x0, y0, frac, turns = start
    fm = _fm(x0_q20=x0, y0_q20=y0, th0_frac48=frac, th0_turns=turns)
    assert_state_in_range(fm)
    for r, l in encs:
        if fm.outer_due():
            fm.set_reference(*ref)
        status = fm.step(r, l)
        assert isinstance(status, Status)
        if (r >> 24) or (l >> 24):
            assert status == Status.BAD_INPUT
        assert_state_in_range(fm)


def test_full_scale_half_wrap_counts_saturate_v_and_w_and_report_overflow() -> None:
    """Count-difference estimator: dc = +(2^23 - 1) on the right, -(2^23 - 1) on the left
    every tick: the largest velocity words an encoder pair can produce; both leave Q7.24
    and are saturated."""
    from firmware_model.signals import SIG_V, SIG_W

    fm = _fm("count-difference")
    fm.step(0, 0)
    r = l = 0
    statuses = []
    for _ in range(30):
        step = (1 << 23) - 1
        r = (r + step) & qf.MASK24
        l = (l - step) & qf.MASK24
        statuses.append(fm.step(r, l))
        assert (fm.dc_r, fm.dc_l) == (step, -step)
        assert fm.w_meas == INT32_MAX and fm.v_meas == 0
        assert_state_in_range(fm)
    assert fm.diag.counts[SIG_W] == 30 and fm.diag.counts[SIG_V] == 0
    assert set(statuses) == {Status.OVERFLOW}
    # the same drive straight ahead saturates v instead
    fm = _fm("count-difference")
    fm.step(0, 0)
    fm.step((1 << 23) - 1, (1 << 23) - 1)
    assert (fm.v_meas, fm.w_meas) == (INT32_MAX, 0) and fm.diag.counts[SIG_V] == 1
    fm.step(0, 0)  # the same distance backwards
    assert fm.v_meas == INT32_MIN and fm.diag.counts[SIG_V] == 2


def test_full_scale_half_wrap_counts_saturate_the_pll_and_report_overflow() -> None:
    """PLL estimator under the same full-scale differences: the seed (first difference)
    leaves Q15.16 as a speed and every later tick as an angle offset; both are saturated
    and counted, every word stays in its C type, and w_meas ends saturated positive with
    v_meas near 0."""
    from firmware_model.signals import SIG_PLL_OM, SIG_PLL_Q

    fm = _fm("pll")
    fm.step(0, 0)
    r = l = 0
    statuses = []
    for _ in range(30):
        step = (1 << 23) - 1
        r = (r + step) & qf.MASK24
        l = (l - step) & qf.MASK24
        statuses.append(fm.step(r, l))
        assert_state_in_range(fm)
    assert fm.diag.counts[SIG_PLL_OM] >= 1 and fm.diag.counts[SIG_PLL_OM + 1] >= 1
    assert fm.diag.counts[SIG_PLL_Q] >= 29 and fm.diag.counts[SIG_PLL_Q + 1] >= 29
    assert set(statuses) == {Status.OVERFLOW}
    assert fm.pll_r.om > 0 > fm.pll_l.om
    assert fm.w_meas == INT32_MAX and abs(fm.v_meas) < 1 << 20


@pytest.mark.parametrize("direction", [1, -1])
def test_turn_counter_saturates_at_int32_instead_of_wrapping(direction: int) -> None:
    """A heading already at +/- 2^31 turns that keeps spinning the same way: `turns`
    (C int32_t) saturates and is counted, never wraps to the other end."""
    from firmware_model.signals import SIGNALS as SIGS

    sig_turns = [s[0] for s in SIGS].index("turns")
    start = INT32_MAX if direction > 0 else INT32_MIN
    fm = _fm(th0_turns=start, th0_frac48=qf.MASK48 if direction > 0 else 0)
    fm.step(0, 0)
    r = l = 0
    statuses = []
    for _ in range(50):
        r = (r + direction * 30000) & qf.MASK24
        l = (l - direction * 30000) & qf.MASK24
        statuses.append(fm.step(r, l))
        assert fm.turns == start, fm.turns
        assert_state_in_range(fm)
    assert fm.diag.counts[sig_turns] >= 1
    assert Status.OVERFLOW in statuses


def test_com_position_saturates_at_the_edge_of_q11_20() -> None:
    """Started 1 LSB below +2048 m and driven forward, x_com stays at INT32_MAX (counted)."""
    from firmware_model.signals import SIG_X_COM

    fm = _fm(x0_q20=INT32_MAX - 1)
    fm.step(0, 0)
    for k in range(1, 21):
        fm.step(5000 * k, 5000 * k)  # 5000 counts/tick forward on both wheels
        fm.update_com_pose()
        assert fm.x_com <= INT32_MAX
        assert_state_in_range(fm)
    assert fm.x_com == INT32_MAX and fm.diag.counts[SIG_X_COM] >= 1


@pytest.mark.parametrize("v_r", [INT32_MIN, INT32_MAX])
@pytest.mark.parametrize("x_r", [INT32_MIN, INT32_MAX])
def test_extreme_reference_saturates_without_wrapping(x_r: int, v_r: int) -> None:
    """Reference 2048 m away at +/-128 m/s and rad/s: every intermediate saturates with the
    sign of its true value, the output sits at the supply, the status says OVERFLOW."""
    fm = _fm(x0_q20=-x_r if x_r != INT32_MIN else INT32_MAX)
    fm.set_reference(x_r, x_r, 0x80000000, v_r, v_r)
    statuses = [fm.step(0, 0)]
    for _ in range(25):
        if fm.outer_due():
            fm.set_reference(x_r, x_r, 0x80000000, v_r, v_r)
        statuses.append(fm.step(0, 0))
        assert_state_in_range(fm)
    assert Status.OVERFLOW in statuses
    assert (fm.dx_ref > 0) == (x_r > 0)  # saturated, not wrapped to the other sign
    assert abs(fm.dx_ref) >= INT32_MAX
    assert (fm.k2_vr > 0) == (v_r > 0) and abs(fm.k2_vr) >= INT32_MAX
