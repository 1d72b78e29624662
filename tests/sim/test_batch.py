"""sim.batch against the scalar simulator (sim.closed_loop.simulate) case by case.

Tolerance: position 1e-9 m, voltages 1e-9 V, encoder counts exactly equal, metrics to a
relative 1e-9. Why it is not zero: sim.batch does every operation in the scalar code's
order, but np.power (fal's |e|^sigma) and np.tanh (plant friction) differ from libm's
pow/tanh by one ulp on a few percent of arguments (np.sin/np.cos matched math.sin/cos on
all 200,000 arguments tried). Measured on this project's machine over the full duration of
all 7 shipped scenarios x 4 load cases x 2 controllers: largest position difference
1.4e-13 m, voltage 1.4e-13 V, no encoder count ever different (floor() never flipped), so
1e-9 leaves four orders of magnitude for other numpy/libm builds while still failing on any
real difference in the model (one flipped count moves the voltages by ~1e-3 V).

Both engines run against the same scalar runs: numpy with the tolerances above, numba
(sim.batch_numba, libm's tanh and pow as the scalar code) bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError, SimulationDiverged
from sim.batch import LoadCases, numba_available, run_batch
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.metrics import compute_metrics
from sim.params import LoadOffset
from sim.scenario import SCENARIO_DIR, load_scenario

STALLED = Path(__file__).resolve().parents[1] / "data" / "stalled-drive.toml"
POS_TOL_M = 1e-9
U_TOL_V = 1e-9
REL_TOL = 1e-9

ENGINES = ("numpy", "numba") if numba_available() else ("numpy",)
CASES = [(0.05, math.radians(30.0), 2.0), (0.0, 0.0, 0.0), (0.12, math.radians(-70.0), 5.0)]


def _cases(rows: list[tuple[float, float, float]]) -> LoadCases:
    d, a, m = zip(*rows, strict=True)
    return LoadCases.from_lists(list(d), list(a), list(m))


def _scalar(name: str | Path, ctl: str, case: tuple[float, float, float], dur: float):  # type: ignore[no-untyped-def]
    sc0 = load_scenario(name)
    d, a, ml = case
    sc = dataclasses.replace(sc0, load=LoadOffset(d_m=d, alpha_rad=a, ml_kg=ml))
    return simulate(sc, make_controller(ctl, sc), duration_s=dur)


def _scenario_file(tmp_path: Path, name: str, edit: tuple[str, str] | None) -> Path:
    """A shipped scenario, optionally with one line edited (to bring an event early)."""
    text = (SCENARIO_DIR / f"{name}.toml").read_text(encoding="utf-8")
    if edit is not None:
        assert edit[0] in text
        text = text.replace(edit[0], edit[1])
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


# paper-a runs past the 5 s metrics window start; load-step's load is placed at 1.0 s
# (10 s in the file) and disturbance's torque starts at 0.5 s (8 s in the file), so short
# runs cover both events; figure8 has time-varying v_r, w_r. The default estimator is the
# PLL; the last two rows run the count difference and a 4096-count encoder.
@pytest.mark.parametrize("controller", ["eso-smc", "baseline"])
@pytest.mark.parametrize(
    ("scenario", "duration_s", "edit"),
    [
        ("paper-a", 5.5, None),
        ("load-step", 1.6, ("t_s = 10.0", "t_s = 1.0")),
        ("figure8", 1.0, None),
        ("disturbance", 1.2, ("start_s = 8.0", "start_s = 0.5")),
        # the count-difference estimator, and the PLL on a coarse encoder
        ("paper-a", 1.5, ("[load]", '[estimator]\nkind = "count-difference"\n\n[load]')),
        ("paper-a", 1.5, ("[load]", "[drive]\nencoder_cpr = 4096\n\n[load]")),
        # the switching term with a boundary layer (sat(s / phi) in place of sgn(s)); phi
        # 2 mm/s so that s crosses its edges in the run
        ("paper-a", 1.5, ("[load]", "[gains.smc]\nboundary_layer = 0.002\n\n[load]")),
    ],
)
def test_batch_matches_scalar(
    tmp_path: Path, scenario: str, duration_s: float, edit: tuple[str, str] | None, controller: str
) -> None:
    path = _scenario_file(tmp_path, scenario, edit)
    sc = load_scenario(path)
    scalar = [_scalar(path, controller, case, duration_s) for case in CASES]
    for engine in ENGINES:
        br = run_batch(sc, _cases(CASES), controller=controller, duration_s=duration_s, record=True, engine=engine)
        assert br.engine == engine
        _check_against_scalar(br, scalar, exact=engine == "numba")
    if scenario == "paper-a" and controller == "eso-smc" and edit is None:
        # paper-a settles (< 1 cm) at ~3.4 s; RMS is taken over t >= 5 s
        assert br.window_start_s == 5.0
        assert 2.0 < br.settling_time_s[0] < 5.0
        assert br.rms_position_error_m[0] < 0.01


def _check_against_scalar(br, scalar, *, exact: bool) -> None:  # type: ignore[no-untyped-def]
    tr = br.trace
    assert tr is not None
    for i, r in enumerate(scalar):
        m = compute_metrics(r)
        if exact:
            for name in ("x_m", "y_m", "theta_rad", "x_ref_m", "y_ref_m", "u_r_v", "u_l_v"):
                np.testing.assert_array_equal(getattr(tr, name)[:, i], getattr(r, name), err_msg=name)
        assert tr.x_m.shape[0] == r.t_s.size == br.n_ticks
        np.testing.assert_array_equal(tr.enc_r[:, i], r.enc_r)
        np.testing.assert_array_equal(tr.enc_l[:, i], r.enc_l)
        np.testing.assert_array_equal(tr.saturated[:, i], r.saturated)
        np.testing.assert_allclose(tr.x_m[:, i], r.x_m, rtol=0, atol=POS_TOL_M)
        np.testing.assert_allclose(tr.y_m[:, i], r.y_m, rtol=0, atol=POS_TOL_M)
        np.testing.assert_allclose(tr.theta_rad[:, i], r.theta_rad, rtol=0, atol=POS_TOL_M)
        np.testing.assert_allclose(tr.x_ref_m[:, i], r.x_ref_m, rtol=0, atol=POS_TOL_M)
        np.testing.assert_allclose(tr.y_ref_m[:, i], r.y_ref_m, rtol=0, atol=POS_TOL_M)
        np.testing.assert_allclose(tr.u_r_v[:, i], r.u_r_v, rtol=0, atol=U_TOL_V)
        np.testing.assert_allclose(tr.u_l_v[:, i], r.u_l_v, rtol=0, atol=U_TOL_V)
        assert br.rms_position_error_m[i] == pytest.approx(m.rms_position_error_m, rel=REL_TOL)
        assert br.max_position_error_m[i] == pytest.approx(m.max_position_error_m, rel=REL_TOL)
        assert br.max_abs_voltage_v[i] == pytest.approx(m.max_abs_voltage_v, rel=REL_TOL)
        assert br.mean_abs_du_v[i] == pytest.approx(m.mean_abs_du_v, rel=REL_TOL)
        assert br.du_rms_v[i] == pytest.approx(m.du_rms_v, rel=REL_TOL)
        assert br.time_saturated_s[i] == pytest.approx(m.time_saturated_s, rel=REL_TOL)
        if m.settling_time_s is None:
            assert math.isnan(br.settling_time_s[i])
        else:
            assert br.settling_time_s[i] == pytest.approx(m.settling_time_s, rel=REL_TOL)
        assert br.window_start_s == pytest.approx(m.window_start_s)
    assert not br.diverged.any()


@pytest.mark.parametrize("w_sign", [1.0, -1.0])
def test_batch_matches_scalar_with_the_smc_integrals_at_their_clamp(w_sign: float) -> None:
    """tests/data/stalled-drive.toml (the plant's motor at 1 % torque) drives both SMC
    integrals into their anti-windup clamp, which no shipped scenario reaches: I_v to
    +limit, I_w to +limit on its left-turning circle and to -limit turning right. Without
    the clamp in an engine, its voltages leave the scalar run's (numba without I_v's
    clamp: 391 of 1000 ticks off, by up to 4.9 mV, against the 1e-9 V tolerance)."""
    sc0 = load_scenario(STALLED)
    sc0 = dataclasses.replace(sc0, trajectory=dataclasses.replace(
        sc0.trajectory, w_radps=w_sign * sc0.trajectory.w_radps))
    scalar = []
    for d, a, ml in CASES:
        sc = dataclasses.replace(sc0, load=LoadOffset(d_m=d, alpha_rad=a, ml_kg=ml))
        ctl = make_controller("eso-smc", sc)
        scalar.append(simulate(sc, ctl))
        lim = sc.gains.smc.integral_limit
        assert (ctl.smc_v.integral, ctl.smc_w.integral) == (lim, w_sign * lim)  # type: ignore[attr-defined]
    for engine in ENGINES:
        br = run_batch(sc0, _cases(CASES), record=True, engine=engine)
        assert br.engine == engine
        _check_against_scalar(br, scalar, exact=engine == "numba")


def test_repeated_pairs_share_the_reference_without_changing_results() -> None:
    """Cases that differ only in m_l share one reference integration; every lane is unchanged."""
    sc = load_scenario("paper-a")
    a = run_batch(sc, _cases(CASES), duration_s=0.3, record=True)
    extra = [*CASES, (CASES[0][0], CASES[0][1], 7.0), (CASES[2][0], CASES[2][1], 0.5)]
    b = run_batch(sc, _cases(extra), duration_s=0.3, record=True)
    assert a.trace is not None and b.trace is not None
    np.testing.assert_array_equal(a.trace.x_m, b.trace.x_m[:, :3])
    np.testing.assert_array_equal(a.trace.u_r_v, b.trace.u_r_v[:, :3])
    np.testing.assert_array_equal(b.trace.x_ref_m[:, 0], b.trace.x_ref_m[:, 3])
    assert not np.array_equal(b.trace.x_m[:, 0], b.trace.x_m[:, 3])  # the mass does matter


def test_divergence_is_flagged_at_the_scalar_time(tmp_path: Path) -> None:
    """A forward-Euler ESO with beta1 T = 100 blows up: the scalar run raises, the batch marks
    every lane diverged at the same tick and reports NaN metrics instead of numbers."""
    text = (SCENARIO_DIR / "paper-a.toml").read_text(encoding="utf-8")
    path = tmp_path / "unstable.toml"
    path.write_text(text + "\n[gains.eso]\nbeta1_per_s = 100000.0\nbeta2_per_s2 = 1000.0\n", encoding="utf-8")
    sc = load_scenario(path)
    with pytest.raises(SimulationDiverged) as exc:
        simulate(sc, make_controller("eso-smc", sc), duration_s=1.0)
    for engine in ENGINES:
        br = run_batch(sc, _cases(CASES[:2]), duration_s=1.0, engine=engine)
        assert br.diverged.all()
        assert np.isnan(br.rms_position_error_m).all()
        assert br.diverged_at_s[0] == pytest.approx(exc.value.t_s)


@pytest.mark.parametrize(
    ("rows", "field"),
    [
        ([(1.5, 0.0, 1.0)], "cases.d_m[0]"),
        ([(0.1, 0.0, 1.0), (0.1, 4.0, 1.0)], "cases.alpha_rad[1]"),
        ([(0.1, 0.0, -1.0)], "cases.ml_kg[0]"),
        ([(0.1, 0.0, float("nan"))], "cases.ml_kg[0]"),
    ],
)
def test_bad_cases_name_the_field(rows: list[tuple[float, float, float]], field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        run_batch(load_scenario("paper-a"), _cases(rows), duration_s=0.01)
    assert exc.value.field == field


def test_bad_controller_and_lengths() -> None:
    sc = load_scenario("paper-a")
    with pytest.raises(ConfigError, match="controller"):
        run_batch(sc, _cases(CASES), controller="pid", duration_s=0.01)
    bad = LoadCases(d_m=np.zeros(2), alpha_rad=np.zeros(3), ml_kg=np.zeros(2))
    with pytest.raises(ConfigError, match="equal lengths"):
        run_batch(sc, bad, duration_s=0.01)


def test_throughput_figures_are_positive() -> None:
    """No timing assertion: only that the figures exist and mean what they say."""
    sc = load_scenario("paper-a")
    rng = np.random.default_rng(0)
    n = 50
    br = run_batch(sc, LoadCases(d_m=rng.uniform(0, 0.1, n), alpha_rad=rng.uniform(-1, 1, n),
                                 ml_kg=rng.uniform(0, 3, n)), duration_s=0.05)
    assert br.trace is None
    assert br.robot_steps == n * 50
    assert math.isfinite(br.robot_steps_per_s) and br.robot_steps_per_s > 0
    progress: list[float] = []
    run_batch(sc, _cases(CASES[:1]), duration_s=0.05, progress=progress.append)
    assert progress[0] == 0.0 and progress[-1] == 1.0


def test_engine_auto_falls_back_to_numpy_without_numba(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where the optional extra is not installed: auto runs numpy, numba is a named error."""
    import sim.batch_numba

    monkeypatch.setattr(sim.batch_numba, "AVAILABLE", False)
    sc = load_scenario("paper-a")
    assert run_batch(sc, _cases(CASES[:1]), duration_s=0.01).engine == "numpy"
    with pytest.raises(ConfigError) as exc:
        run_batch(sc, _cases(CASES[:1]), duration_s=0.01, engine="numba")
    assert exc.value.field == "engine" and "fast" in str(exc.value)
