"""The plant's limits (sim.plant): the drive's current limit and wheel-ground traction.

Off (keys left out) the plant runs its original code path. The limited path
(Plant._advance_limited, sim.rk4.plant_substep_wheels) is checked against it by running a
limit that never acts (10^3 A, traction_mu 5 on a run that never needs more than 0.3):
every series must be bit-identical, which holds because the limited path repeats every
operation of the original one for a rolling wheel and an unclamped torque (a clamp at +/-
tau_max that is not reached returns its argument unchanged).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from sim.batch import LoadCases, numba_available, run_batch
from sim.closed_loop import SimResult, simulate
from sim.controllers import make_controller
from sim.feasibility import analyse, run_warnings
from sim.metrics import compute_metrics
from sim.params import LoadOffset, MotorDatasheet, motor_torque_limit_nm, wheel_normal_loads_n
from sim.plant import Plant
from sim.scenario import Scenario, load_scenario

# the paper's motor as a datasheet gives it: M1 = 0.64 N m/V, M2 = 0.96 N m s/rad, 1.5 N m/A at the wheel
PAPER_MOTOR = MotorDatasheet(torque_constant_nm_per_a=0.05, back_emf_v_per_radps=0.05,
                             winding_resistance_ohm=2.34375, gear_ratio=30.0)
ENGINES = ("numpy", "numba") if numba_available() else ("numpy",)


def _limited(sc: Scenario, *, current_limit_a: float | None = None, traction_mu: float | None = None) -> Scenario:
    return dataclasses.replace(
        sc, motor=PAPER_MOTOR, drive=dataclasses.replace(sc.drive, current_limit_a=current_limit_a),
        robot=dataclasses.replace(sc.robot, traction_mu=traction_mu))


def _run(sc: Scenario, controller: str, duration_s: float) -> tuple[SimResult, Plant]:
    """simulate() and the plant it ran (the same Plant construction: a second one replays it)."""
    res = simulate(sc, make_controller(controller, sc), duration_s=duration_s)
    return res, Plant(sc)


def _odometry_drift_m(res: SimResult) -> np.ndarray:
    """|odometry's COM pose - the true one| per tick: what the encoders got wrong."""
    return np.hypot(res.x_odo_m - res.x_m, res.y_odo_m - res.y_m)


@pytest.mark.parametrize("controller", ["eso-smc", "baseline"])
def test_limits_that_never_act_give_the_original_bits(controller: str) -> None:
    sc = _limited(load_scenario("paper-a"))
    off = simulate(sc, make_controller(controller, sc), duration_s=2.0)
    for limits in ({"current_limit_a": 1e3}, {"traction_mu": 5.0}, {"current_limit_a": 1e3, "traction_mu": 5.0}):
        on_sc = _limited(load_scenario("paper-a"), **limits)
        assert Plant(on_sc).limits and not Plant(sc).limits  # the limited code path ran
        on = simulate(on_sc, make_controller(controller, on_sc), duration_s=2.0)
        assert on.time_current_limited_s == (0.0, 0.0) and on.time_slipping_s == (0.0, 0.0)
        a, b = off.arrays(), on.arrays()
        assert a.keys() == b.keys()
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=f"{limits}: {name}")


def test_current_limit_clamps_the_torque_and_slows_the_run_up() -> None:
    """Open loop, full supply from rest: the wheel torque never exceeds eta N Kt I_max."""
    ilim = 1.0
    sc = _limited(load_scenario("unloaded"), current_limit_a=ilim)
    free = Plant(_limited(load_scenario("unloaded")))
    lim = Plant(sc)
    tq_max = motor_torque_limit_nm(PAPER_MOTOR, ilim)
    assert tq_max == pytest.approx(1.5)
    dt = sc.rates.inner_dt_s
    for p in (free, lim):
        p.v = p.w = 0.0
    peak_force_n = 0.0
    for _ in range(50):
        for p in (free, lim):
            p.advance(24.0, 24.0, dt)
        vdot, _ = lim.f0_true()
        vdot += lim.b01 * 48.0  # f0_true is vdot - b0 u
        peak_force_n = max(peak_force_n, vdot * lim.m)
    # two wheels at the clamp, less the rolling friction: m vdot <= 2 tau_max / r
    assert peak_force_n <= 2.0 * tq_max / lim.r * (1.0 + 1e-12)
    assert peak_force_n > 0.9 * 2.0 * tq_max / lim.r
    assert lim.v < 0.3 * free.v  # the clamped robot accelerates slower
    assert lim.time_current_limited_r_s == lim.time_current_limited_l_s == pytest.approx(0.05)
    assert free.time_current_limited_r_s == 0.0


@pytest.mark.parametrize(("controller", "ilim"), [("eso-smc", 1.0), ("baseline", 0.5)])
def test_controller_recovers_from_the_current_limit(controller: str, ilim: float) -> None:
    """paper-a's start (0.2 m off the reference) needs more than the limit; after it both
    controllers track as without it (eso-smc at 0.5 A does not: docs/ALGORITHM.md)."""
    base = _limited(load_scenario("paper-a"))
    sc = _limited(load_scenario("paper-a"), current_limit_a=ilim)
    free = simulate(base, make_controller(controller, base), duration_s=6.0)
    lim = simulate(sc, make_controller(controller, sc), duration_s=6.0)
    assert min(lim.time_current_limited_s) > 0.02
    m_free, m_lim = compute_metrics(free), compute_metrics(lim)
    assert m_lim.max_position_error_m < 0.01  # over t >= 5 s
    assert m_lim.rms_position_error_m < 2.0 * m_free.rms_position_error_m + 1e-3
    warnings = run_warnings(sc, t_s=lim.t_s, saturated=lim.saturated, window_start_s=m_lim.window_start_s,
                            time_current_limited_s=lim.time_current_limited_s, time_slipping_s=lim.time_slipping_s)
    assert any(f"current limit (+/-{ilim:g} A)" in w for w in warnings)


def test_a_wheel_slips_on_a_low_mu_floor_and_its_encoder_measures_the_wheel() -> None:
    """Open loop, full supply from rest on mu_t = 0.05: the ground takes at most mu_t N per
    wheel, the wheels spin up on their own, and the wheel angles run ahead of the ground."""
    sc = _limited(load_scenario("unloaded"), traction_mu=0.05)
    p = Plant(sc)
    p.v = p.w = 0.0
    x0, y0 = p.x, p.y
    dt = sc.rates.inner_dt_s
    n_r, n_l = wheel_normal_loads_n(sc.robot, sc.load.ml_kg, sc.load.d_m, sc.load.alpha_rad)
    for _ in range(300):
        p.advance(24.0, 24.0, dt)
    assert p.slip_r and p.slip_l
    assert p.time_slipping_r_s == p.time_slipping_l_s == pytest.approx(0.3)
    # the body accelerated at the traction's limit, (F_r + F_l) / m, less nothing (F is the ground's)
    assert p.v == pytest.approx(0.3 * 0.05 * (n_r + n_l) / p.m, rel=1e-9)
    travelled = math.hypot(p.x - x0, p.y - y0)
    rim_r = p.phi_r * p.r  # what the right encoder says the wheel rolled
    assert rim_r > 5.0 * travelled


def test_slipping_drifts_odometry_on_low_mu_and_not_on_high_mu() -> None:
    # Table 1's gains (their 27 Hz limit cycle keeps both wheels slipping > 0.5 s at mu 0.05)
    lo = _limited(load_scenario("paper-a", gains_preset="paper"), traction_mu=0.05)
    hi = _limited(load_scenario("paper-a", gains_preset="paper"), traction_mu=3.0)
    r_lo = simulate(lo, make_controller("eso-smc", lo), duration_s=3.0)
    r_hi = simulate(hi, make_controller("eso-smc", hi), duration_s=3.0)
    assert min(r_lo.time_slipping_s) > 0.5
    assert r_hi.time_slipping_s == (0.0, 0.0)
    assert _odometry_drift_m(r_lo)[-1] > 0.03
    assert _odometry_drift_m(r_hi).max() < 1e-4  # the encoders' resolution and the midpoint rule
    warnings = run_warnings(lo, t_s=r_lo.t_s, saturated=r_lo.saturated, window_start_s=0.0,
                            time_current_limited_s=r_lo.time_current_limited_s, time_slipping_s=r_lo.time_slipping_s)
    assert any("slipping (traction_mu 0.05)" in w for w in warnings)


def test_batch_equals_scalar_with_the_limits_on() -> None:
    """Both limits acting on three load cases, the load placed at 0.3 s (the normal loads
    switch with it): numba bit for bit, numpy within tests/sim/test_batch.py's 1e-9."""
    sc0 = _limited(load_scenario("paper-a"), current_limit_a=1.0, traction_mu=0.3)
    sc0 = dataclasses.replace(sc0, load_step_s=0.3)
    rows = [(0.05, math.radians(30.0), 2.0), (0.0, 0.0, 0.0), (0.12, math.radians(-70.0), 5.0)]
    dur = 0.8
    scalar = []
    for d, a, ml in rows:
        sc = dataclasses.replace(sc0, load=LoadOffset(d_m=d, alpha_rad=a, ml_kg=ml))
        scalar.append(simulate(sc, make_controller("eso-smc", sc), duration_s=dur))
    assert all(min(r.time_slipping_s) > 0 and min(r.time_current_limited_s) > 0 for r in scalar[:2])
    cases = LoadCases.from_lists(*[list(c) for c in zip(*rows, strict=True)])
    for engine in ENGINES:
        br = run_batch(sc0, cases, controller="eso-smc", duration_s=dur, record=True, engine=engine)
        tr = br.trace
        assert tr is not None and br.time_slipping_s is not None and br.time_current_limited_s is not None
        for i, r in enumerate(scalar):
            np.testing.assert_array_equal(tr.enc_r[:, i], r.enc_r)
            np.testing.assert_array_equal(tr.enc_l[:, i], r.enc_l)
            for name in ("x_m", "y_m", "theta_rad", "u_r_v", "u_l_v"):
                got, want = getattr(tr, name)[:, i], getattr(r, name)
                if engine == "numba":
                    np.testing.assert_array_equal(got, want, err_msg=name)
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, err_msg=name)
            np.testing.assert_allclose(br.time_slipping_s[i], r.time_slipping_s, rtol=1e-9)
            np.testing.assert_allclose(br.time_current_limited_s[i], r.time_current_limited_s, rtol=1e-9)


FIG8 = """name = "limits"
description = "a fast figure-eight (6 s) from rest"
duration_s = 6.0
[load]
d_m = 0.05
alpha_deg = 30.0
ml_kg = 2.0
[initial]
x_m = 0.0
y_m = 0.0
theta0_deg = 45.0
v_mps = 0.0
w_radps = 0.0
[trajectory]
kind = "figure8"
x0_m = 0.0
y0_m = 0.0
theta0_deg = 0.0
amplitude_m = 1.0
period_s = 6.0
"""


def _write(tmp_path: Path, extra: str, *, motor: bool = True) -> Path:
    text = FIG8
    if motor:
        text += ("\n[motor]\ntorque_constant_nm_per_a = 0.05\nback_emf_v_per_radps = 0.05\n"
                 "winding_resistance_ohm = 2.34375\ngear_ratio = 30.0\n")
    path = tmp_path / "limits.toml"
    path.write_text(text + "\n" + extra, encoding="utf-8")
    return path


def test_current_limit_needs_the_motor_datasheet(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as ei:
        load_scenario(_write(tmp_path, "[drive]\ncurrent_limit_a = 3\n", motor=False))
    msg = str(ei.value)
    assert "limits.toml:drive.current_limit_a" in msg and "[motor]" in msg
    assert load_scenario(_write(tmp_path, "[drive]\ncurrent_limit_a = 3\n")).drive.current_limit_a == 3.0


@pytest.mark.parametrize(("extra", "field", "allowed"), [
    ("[drive]\ncurrent_limit_a = 0.0\n", "limits.toml:drive.current_limit_a", "(0.0, 1000.0]"),
    ("[drive]\ncurrent_limit_a = -2\n", "limits.toml:drive.current_limit_a", "(0.0, 1000.0]"),
    ('[drive]\ncurrent_limit_a = "3"\n', "limits.toml:drive.current_limit_a", "(0.0, 1000.0]"),
    ("[robot]\ntraction_mu = 0.0\n", "limits.toml:robot.traction_mu", "(0.0, 5.0]"),
    ("[robot]\ntraction_mu = 7.5\n", "limits.toml:robot.traction_mu", "(0.0, 5.0]"),
    ("[robot]\ntraction_mu = nan\n", "limits.toml:robot.traction_mu", "(0.0, 5.0]"),
])
def test_bad_limit_values_name_the_key_and_the_range(tmp_path: Path, extra: str, field: str, allowed: str) -> None:
    with pytest.raises(ConfigError) as ei:
        load_scenario(_write(tmp_path, extra))
    assert ei.value.field == field
    assert allowed in str(ei.value)


def test_too_few_substeps_for_a_slipping_wheel_is_refused(tmp_path: Path) -> None:
    """A light wheel (I_w = mw r^2 / 2 small) makes the slipping wheel's speed stiff."""
    with pytest.raises(ConfigError) as ei:
        load_scenario(_write(tmp_path, "[robot]\nmw_kg = 0.05\ntraction_mu = 0.5\n"))
    assert ei.value.field == "limits.toml:rates.plant_substeps" and "traction_mu" in str(ei.value)
    need = int(str(ei.value).split(">= ")[1].split()[0])
    ok = load_scenario(_write(tmp_path, f"[robot]\nmw_kg = 0.05\ntraction_mu = 0.5\n[rates]\nplant_substeps = {need}\n"))
    assert ok.rates.plant_substeps == need > 4
    assert load_scenario(_write(tmp_path, "[robot]\nmw_kg = 0.05\n")).robot.traction_mu is None  # no traction: no bound


def test_scenario_check_names_the_wheel_and_the_time(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, "[robot]\ntraction_mu = 0.05\n[drive]\ncurrent_limit_a = 0.2\n"))
    f = analyse(sc)
    cur = [w for w in f.warnings if w.startswith("over the current limit")]
    trac = [w for w in f.warnings if w.startswith("over traction")]
    assert cur and trac
    assert any("right wheel" in w for w in cur + trac) and any("left wheel" in w for w in cur + trac)
    assert all("first at t = " in w for w in cur + trac)
    assert f.demanded_current_a is not None and f.demanded_current_a > 0.2
    assert f.demanded_traction_mu > 0.05
    roomy = analyse(load_scenario(_write(tmp_path, "[robot]\ntraction_mu = 1.0\n[drive]\ncurrent_limit_a = 20\n")))
    assert not [w for w in roomy.warnings if w.startswith(("over the current limit", "over traction"))]
