"""Scenario [[events]]: the bits without them, each kind's physics, batch == scalar, errors, metrics."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from sim.batch import CaseParams, LoadCases, numba_available, run_batch
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.events import segments
from sim.metrics import event_metrics, result_event_metrics
from sim.params import LoadOffset, RobotParams
from sim.plant import Plant
from sim.scenario import SCENARIO_DIR, Event, InitialState, load_scenario

PAPER_A = (SCENARIO_DIR / "paper-a.toml").read_text(encoding="utf-8")
ENGINES = ("numpy", "numba") if numba_available() else ("numpy",)


def _file(tmp_path: Path, events: str, *, base: str = PAPER_A, edit: tuple[str, str] | None = None) -> Path:
    text = base + "\n" + events
    if edit is not None:
        text = text.replace(*edit)
    p = tmp_path / "ev.toml"
    p.write_text(text, encoding="utf-8")
    return p


def _event(**kw: object) -> str:
    lines = ["[[events]]"]
    for k, v in kw.items():
        lines.append(f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {v!r}")
    return "\n".join(lines) + "\n"


def _run(path: Path, dur: float, ctl: str = "eso-smc"):  # type: ignore[no-untyped-def]
    sc = load_scenario(path)
    return simulate(sc, make_controller(ctl, sc), duration_s=dur)


SERIES = ("x_m", "y_m", "theta_rad", "v_mps", "w_radps", "u_r_v", "u_l_v", "f0_true_v_mps2", "f0_true_w_radps2")


# --- events off: the original arithmetic ----------------------------------------------


def test_events_that_change_nothing_leave_every_bit(tmp_path: Path) -> None:
    """A level 'slope' and a friction event with the robot's own mu run the event path
    (segments, external force of 0) and give the run without events bit for bit."""
    plain = _run(_file(tmp_path, ""), 0.6)
    neutral = _event(t_s=0.1, kind="slope", angle_deg=0.0, direction_deg=45.0) + _event(
        t_s=0.2, kind="friction", mu=RobotParams().mu)
    ev = _run(_file(tmp_path, neutral), 0.6)
    for name in SERIES:
        np.testing.assert_array_equal(getattr(ev, name), getattr(plain, name), err_msg=name)


def test_a_run_is_unchanged_up_to_its_first_event(tmp_path: Path) -> None:
    plain = _run(_file(tmp_path, ""), 0.6, "baseline")
    pushed = _run(_file(tmp_path, _event(t_s=0.3, kind="push", force_n=30.0, direction_deg=0.0, duration_s=0.1)),
                  0.6, "baseline")
    k = 300  # the tick at 0.3 s: its state was integrated before the push
    for name in ("x_m", "y_m", "u_r_v", "u_l_v"):
        np.testing.assert_array_equal(getattr(pushed, name)[: k + 1], getattr(plain, name)[: k + 1], err_msg=name)
    assert np.abs(pushed.x_m[k + 5:] - plain.x_m[k + 5:]).max() > 1e-6


# --- physics: each kind on a free robot (no motor damping, no rolling friction) --------


def _free(tmp_path: Path, events: str, *, load: tuple[float, float, float] = (0.0, 0.0, 0.0),
          mu: float = 0.0, theta0_deg: float = 0.0) -> Plant:
    robot = f"[robot]\nM2_nms_per_rad = 0.0\nmu = {mu}\n\n"
    text = PAPER_A.replace("[load]\nd_m = 0.05\nalpha_deg = 30.0\nml_kg = 2.0",
                           f"{robot}[load]\nd_m = {load[0]}\nalpha_deg = {load[1]}\nml_kg = {load[2]}")
    sc = load_scenario(_file(tmp_path, events, base=text))
    sc = dataclasses.replace(sc, initial=InitialState(x_m=0.0, y_m=0.0, theta_rad=math.radians(theta0_deg),
                                                      v_mps=0.0, w_radps=0.0))
    return Plant(sc)


def _coast(p: Plant, seconds: float) -> None:
    for _ in range(round(seconds * 1000)):
        p.advance(0.0, 0.0, 1e-3)


def test_a_push_accelerates_a_free_robot_by_f_over_m(tmp_path: Path) -> None:
    p = _free(tmp_path, _event(t_s=0.0, kind="push", force_n=12.0, direction_deg=0.0, duration_s=0.2))
    rb = p.scenario.robot
    m = rb.m1_kg + 2.0 * rb.mw_kg
    _coast(p, 0.1)
    assert p.v == pytest.approx(12.0 / m * 0.1, rel=1e-9)
    assert p.w == 0.0
    _coast(p, 0.2)  # the push ended at 0.2 s: the robot coasts at F/m x 0.2 s
    assert p.v == pytest.approx(12.0 / m * 0.2, rel=1e-9)


def test_a_sideways_push_turns_a_robot_only_through_an_offset_com(tmp_path: Path) -> None:
    side = _event(t_s=0.0, kind="push", force_n=20.0, direction_deg=90.0, duration_s=1.0)
    p = _free(tmp_path, side)  # unloaded: the COM on the axle, the wheels take a sideways force
    _coast(p, 0.1)
    assert abs(p.v) < 1e-12 and p.w == 0.0  # F cos(90 deg) ~ 1e-15 N along the heading
    d, ml = 0.1, 4.0
    p = _free(tmp_path, side, load=(d, 180.0, ml))  # COM 0.1 m behind the axle
    rb = p.scenario.robot
    j = 2.0 * rb.mw_kg * rb.b_m**2 + (rb.m1_kg + ml) * d * d + rb.I1_kgm2 + rb.I2_kgm2
    _coast(p, 0.05)
    # M_w = d (cos a F_lat - sin a F_long) = -0.1 x 20 N m: pushed left behind the axle, it turns right
    assert p.w == pytest.approx(-d * 20.0 / j * 0.05, rel=1e-9)
    assert abs(p.v) < 1e-12


@pytest.mark.parametrize("heading_deg", [0.0, 60.0])
def test_a_slope_gives_g_sin_angle_along_it(tmp_path: Path, heading_deg: float) -> None:
    """Downhill towards +x: a free robot heading at h accelerates by g sin(a) cos(h)."""
    p = _free(tmp_path, _event(t_s=0.0, kind="slope", angle_deg=4.0, direction_deg=0.0), theta0_deg=heading_deg)
    _coast(p, 0.1)
    g = p.scenario.robot.g_mps2
    assert p.v == pytest.approx(g * math.sin(math.radians(4.0)) * math.cos(math.radians(heading_deg)) * 0.1,
                                rel=1e-9)
    assert p.w == 0.0  # unloaded: the sideways component is the wheels'


def test_a_slope_scales_the_normal_loads_by_its_cosine(tmp_path: Path) -> None:
    p = _free(tmp_path, _event(t_s=0.05, kind="slope", angle_deg=20.0, direction_deg=0.0), mu=0.02)
    f0 = p.f_r + p.f_l
    _coast(p, 0.1)
    assert p.f_r + p.f_l == pytest.approx(f0 * math.cos(math.radians(20.0)), rel=1e-12)


def test_a_friction_event_changes_the_rolling_resistance(tmp_path: Path) -> None:
    """A coasting robot decelerates by (f_r + f_l) / m = mu g (unloaded, far from the tanh's zero)."""
    p = _free(tmp_path, _event(t_s=0.2, kind="friction", mu=0.06), mu=0.02)
    p.v = 0.5
    g = p.scenario.robot.g_mps2
    v0 = p.v
    _coast(p, 0.1)
    assert (v0 - p.v) / 0.1 == pytest.approx(0.02 * g, rel=1e-9)
    _coast(p, 0.1)
    v1 = p.v
    _coast(p, 0.1)
    assert (v1 - p.v) / 0.1 == pytest.approx(0.06 * g, rel=1e-9)


def test_a_load_event_changes_the_mass(tmp_path: Path) -> None:
    events = _event(t_s=0.0, kind="push", force_n=10.0, direction_deg=0.0, duration_s=1.0) + _event(
        t_s=0.1, kind="load", ml_kg=6.0, d_m=0.0, alpha_deg=0.0)
    p = _free(tmp_path, events)
    rb = p.scenario.robot
    m0 = rb.m1_kg + 2.0 * rb.mw_kg
    _coast(p, 0.1)
    v1 = p.v
    assert v1 == pytest.approx(10.0 / m0 * 0.1, rel=1e-9)
    _coast(p, 0.1)
    assert (p.v - v1) / 0.1 == pytest.approx(10.0 / (m0 + 6.0), rel=1e-9)
    assert p.m == pytest.approx(m0 + 6.0, rel=1e-15)


def test_a_load_event_moves_the_com_not_the_tracked_point(tmp_path: Path) -> None:
    sc = load_scenario(_file(tmp_path, _event(t_s=0.0, kind="load", ml_kg=5.0, d_m=0.2, alpha_deg=90.0)))
    p = Plant(sc)
    p.advance(0.0, 0.0, 1e-3)
    assert p.dsa == pytest.approx(0.2) and p.dsa_geo == pytest.approx(0.05 * math.sin(math.radians(30.0)))


def test_segments_end_a_push_and_keep_the_other_overrides() -> None:
    evs = (Event(t_s=1.0, kind="friction", mu=0.1, traction_mu=0.5), Event(t_s=2.0, kind="push", force_n=5.0,
                                                                         duration_s=1.0),
           Event(t_s=3.0, kind="push", force_n=7.0, duration_s=0.5), Event(t_s=3.0, kind="friction", mu=0.2))
    segs = segments(evs)
    assert [s.t_s for s in segs] == [0.0, 1.0, 2.0, 3.0, 3.0, 3.0, 3.5]
    assert [s.push_n for s in segs] == [0.0, 0.0, 5.0, 0.0, 7.0, 7.0, 0.0]  # the first push ends before the next
    assert segs[-1].mu == 0.2 and segs[-1].traction_mu == 0.5  # a friction event without traction_mu keeps it


# --- batch == scalar with events --------------------------------------------------------

ALL_KINDS = (_event(t_s=0.1, kind="push", force_n=40.0, direction_deg=120.0, duration_s=0.15)
             + _event(t_s=0.15, kind="slope", angle_deg=6.0, direction_deg=-60.0)
             + _event(t_s=0.25, kind="load", ml_kg=5.0, d_m=0.1, alpha_deg=-150.0)
             + _event(t_s=0.3, kind="friction", mu=0.04))
SLIPPING = (_event(t_s=0.05, kind="friction", mu=0.02, traction_mu=0.15)
            + _event(t_s=0.1, kind="push", force_n=60.0, direction_deg=0.0, duration_s=0.1))


@pytest.mark.parametrize(("events", "controller"), [(ALL_KINDS, "eso-smc"), (SLIPPING, "baseline")],
                         ids=["all-kinds", "traction"])
def test_batch_equals_scalar_with_events(tmp_path: Path, events: str, controller: str) -> None:
    path = _file(tmp_path, events, edit=("[load]", "[rates]\nplant_substeps = 6\n\n[load]"))
    sc = load_scenario(path)
    rows = [(0.05, math.radians(30.0), 2.0), (0.12, math.radians(-70.0), 4.0)]
    scalar = []
    for d, a, ml in rows:
        s2 = dataclasses.replace(sc, load=LoadOffset(d_m=d, alpha_rad=a, ml_kg=ml))
        scalar.append(simulate(s2, make_controller(controller, s2), duration_s=0.4))
    if events is SLIPPING:
        assert any(r.time_slipping_s != (0.0, 0.0) for r in scalar)  # the slip model acts
    cases = LoadCases.from_lists(*[list(c) for c in zip(*rows, strict=True)])
    for engine in ENGINES:
        br = run_batch(sc, cases, controller=controller, duration_s=0.4, record=True, engine=engine)
        tr = br.trace
        assert tr is not None
        for i, r in enumerate(scalar):
            np.testing.assert_array_equal(tr.enc_r[:, i], r.enc_r)
            np.testing.assert_array_equal(tr.enc_l[:, i], r.enc_l)
            for name in ("x_m", "y_m", "u_r_v", "u_l_v"):
                if engine == "numba":
                    np.testing.assert_array_equal(getattr(tr, name)[:, i], getattr(r, name), err_msg=name)
                np.testing.assert_allclose(getattr(tr, name)[:, i], getattr(r, name), rtol=0, atol=1e-9)
            np.testing.assert_allclose(br.time_slipping_s[i], r.time_slipping_s, rtol=0, atol=1e-12)


def test_batch_refuses_per_case_load_steps_with_load_events(tmp_path: Path) -> None:
    sc = load_scenario(_file(tmp_path, _event(t_s=0.1, kind="load", ml_kg=1.0, d_m=0.0, alpha_deg=0.0)))
    with pytest.raises(ConfigError, match="load_step_s"):
        run_batch(sc, LoadCases.from_lists([0.0], [0.0], [0.0]), duration_s=0.01, engine="numpy",
                  params=CaseParams(load_step_s=np.array([0.5])))


# --- config errors ------------------------------------------------------------------------


@pytest.mark.parametrize(("events", "field", "allowed"), [
    (_event(t_s=1.0, kind="shove"), "ev.toml:events[0].kind", "one of load, push, slope, friction"),
    (_event(t_s=1.0, kind="slope", angle_deg=2.0, direction_deg=0.0, force_n=3.0), "ev.toml:events[0].force_n",
     "no such key"),
    (_event(t_s=21.0, kind="friction", mu=0.1), "ev.toml:events[0].t_s", "[0.0, 20.0]"),
    (_event(t_s=5.0, kind="friction", mu=0.1) + _event(t_s=4.0, kind="friction", mu=0.2),
     "ev.toml:events[1].t_s", "events in time order"),
    (_event(t_s=5.0, kind="push", force_n=1.0, direction_deg=0.0, duration_s=2.0)
     + _event(t_s=6.0, kind="push", force_n=1.0, direction_deg=0.0, duration_s=1.0),
     "ev.toml:events[1].t_s", "pushes do not overlap"),
    (_event(t_s=1.0, kind="slope", angle_deg=31.0, direction_deg=0.0), "ev.toml:events[0].angle_deg", "[0.0, 30.0]"),
    (_event(t_s=1.0, kind="push", force_n=1.0, direction_deg=0.0), "ev.toml:events[0].duration_s", "required"),
    (_event(t_s=1.0, kind="friction", mu=0.1, traction_mu=0.0), "ev.toml:events[0].traction_mu", "(0.0, 5.0]"),
    ("[events]\nt_s = 1.0\n", "ev.toml:events", "an array of tables"),
    (_event(t_s=1.0, kind="friction", mu=0.1, traction_mu=0.4), "ev.toml:rates.plant_substeps", "events[0]"),
])
def test_bad_events_name_the_key_and_the_range(tmp_path: Path, events: str, field: str, allowed: str) -> None:
    with pytest.raises(ConfigError) as ei:
        load_scenario(_file(tmp_path, events))
    assert ei.value.field == field
    assert allowed in str(ei.value)


def test_a_load_event_with_a_load_step_is_refused(tmp_path: Path) -> None:
    text = (SCENARIO_DIR / "load-step.toml").read_text(encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        load_scenario(_file(tmp_path, _event(t_s=12.0, kind="load", ml_kg=0.0, d_m=0.0, alpha_deg=0.0), base=text))
    assert ei.value.field == "ev.toml:events[0].kind" and "[load_step]" in str(ei.value)


# --- metrics ------------------------------------------------------------------------------


def test_event_metrics_on_a_constructed_error() -> None:
    dt = 0.01
    t = np.arange(1200) * dt  # 0 .. 11.99 s
    err = np.full(t.size, 0.0005)
    err[(t >= 2.0 - 1e-9) & (t < 2.5 - 1e-9)] = 0.02
    err[(t >= 2.5 - 1e-9) & (t < 3.0 - 1e-9)] = 0.005
    err[t >= 8.0 - 1e-9] = 0.002  # after the second event: never back within 1 mm
    evs = (Event(t_s=2.0, kind="push", force_n=1.0, duration_s=0.1), Event(t_s=8.0, kind="slope"),
           Event(t_s=15.0, kind="friction"))
    a, b, c = event_metrics(t, err, evs, dt)
    assert a.peak_position_error_m == 0.02
    assert a.recovery_1cm_s == pytest.approx(0.5) and a.recovery_1mm_s == pytest.approx(1.0)
    assert a.integral_position_error_2s_m_s == pytest.approx(0.02 * 0.5 + 0.005 * 0.5 + 0.0005 * 1.0)
    assert a.window_end_s == pytest.approx(6.99)  # 5 s at most
    assert b.peak_position_error_m == 0.002 and b.recovery_1cm_s == 0.0 and b.recovery_1mm_s is None
    assert b.window_end_s == pytest.approx(11.99)
    assert c.peak_position_error_m is None and c.recovery_1cm_s is None  # after the run's end


def test_shipped_push_scenario_figures_are_reported(tmp_path: Path) -> None:
    sc = load_scenario("warehouse-push")
    sc = dataclasses.replace(sc, events=tuple(dataclasses.replace(e, t_s=e.t_s - 2.5) for e in sc.events))
    r = simulate(sc, make_controller("eso-smc", sc), duration_s=1.5)
    first = result_event_metrics(r)[0]
    assert first.kind == "push" and first.t_s == 0.5
    assert first.peak_position_error_m is not None and first.peak_position_error_m > 0.0


def test_batch_equals_scalar_held_back_at_the_supply() -> None:
    """warehouse-blocked over its push (3-4.5 s of a 5 s run, both wheels at the supply):
    each batch engine's voltages and counts are the scalar run's, the saturation freeze of
    the SMC integral included."""
    sc = load_scenario("warehouse-blocked")
    scalar = simulate(sc, make_controller("eso-smc", sc), duration_s=5.0)
    assert int(scalar.saturated.sum()) > 1000
    cases = LoadCases.from_lists([sc.load.d_m], [sc.load.alpha_rad], [sc.load.ml_kg])
    for engine in ENGINES:
        tr = run_batch(sc, cases, controller="eso-smc", duration_s=5.0, record=True, engine=engine).trace
        assert tr is not None
        np.testing.assert_array_equal(tr.enc_r[:, 0], scalar.enc_r)
        np.testing.assert_array_equal(tr.enc_l[:, 0], scalar.enc_l)
        for name in ("u_r_v", "u_l_v"):
            if engine == "numba":
                np.testing.assert_array_equal(getattr(tr, name)[:, 0], getattr(scalar, name), err_msg=name)
            np.testing.assert_allclose(getattr(tr, name)[:, 0], getattr(scalar, name), rtol=0, atol=1e-9)
